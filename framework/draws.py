"""Independent draws of a simulated data set (``protocol.draws``): the study's data source once per draw seed, its
``seed`` parameter replaced by the draw's, the draws' episodes joined into one set in which every episode knows its
draw. ``protocol.splits`` then splits each draw on its own, and ``metrics.between_draws`` gives the spread between
the draws' scores: how much a figure depends on the one set of scenes it was measured on."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from typing import TYPE_CHECKING

from .episodes import EpisodeSet
from .errors import StudyError

if TYPE_CHECKING:
    from .compose import Plan, Step

DRAW_KEY = "draw"  # an episode's draw, in its meta


def draw_name(draw: int) -> str:
    """How a draw prefixes its episodes and splits: ``draw101``."""
    return f"draw{draw}"


def dataset_steps(plan: "Plan") -> list[tuple[int | None, "Step"]]:
    """(draw, the data source of that draw) for every draw of the protocol; ``[(None, the source)]`` without draws.
    A source without a ``seed`` parameter has one set only: refused."""
    draws = plan.study.protocol.draws
    if not draws:
        return [(None, plan.dataset)]
    step = plan.dataset
    if "seed" not in type(step.config).model_fields:
        raise StudyError(
            plan.study.file,
            "protocol.draws",
            f"the data source '{step.name}' has no seed parameter, so "
            "it has no independent draws (a simulated source such as sim-tabletop has); leave "
            "protocol.draws out",
        )
    return [(d, replace(step, config=step.config.model_copy(update={"seed": d}))) for d in draws]


def joined(sets: list[tuple[int, EpisodeSet]], source: str) -> EpisodeSet:
    """The draws' episodes as one set: ids and groups prefixed with the draw (``draw101-ep00003``, so that no two
    draws share a feature-cache entry or a recording group), the draw in every episode's meta, the fingerprint that
    of the draws' fingerprints together."""
    first = sets[0][1]
    episodes, problems = [], []
    for draw, data in sets:
        prefix = draw_name(draw) + "-"
        for ep in data.episodes:
            ep.id = prefix + ep.id
            ep.group = prefix + ep.group if ep.group is not None else None
            ep.meta = {**ep.meta, DRAW_KEY: draw}
            episodes.append(ep)
        problems += [(prefix + ep, why) for ep, why in data.problems]
    classes = list(dict.fromkeys(c for _, data in sets for c in data.classes))
    fingerprint = hashlib.sha256("+".join(data.fingerprint for _, data in sets).encode()).hexdigest()[:16]
    names = ", ".join(draw_name(d) for d, _ in sets)
    return EpisodeSet(f"{source} ({names})", classes, first.safe_class, episodes, fingerprint, problems, None)


def open_draws(plan: "Plan") -> EpisodeSet:
    """The study's data: its one set, or its draws joined (``joined``)."""
    steps = dataset_steps(plan)
    if steps[0][0] is None:
        return steps[0][1].make().open(plan.study.base_dir)
    return joined([(d, step.make().open(plan.study.base_dir)) for d, step in steps], plan.dataset.name)  # type: ignore[misc]


def draws_of(data: EpisodeSet) -> list[int] | None:
    """The draw of every episode, or None for a set of one draw."""
    found = [ep.meta.get(DRAW_KEY) if isinstance(ep.meta, dict) else None for ep in data.episodes]
    return None if not found or any(d is None for d in found) else found  # type: ignore[return-value]
