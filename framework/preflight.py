"""What `fw run` would refuse, checked before any work: the components' own preflight (missing weights, say) and
the data against the plan (classes, modalities, the splits the protocol asks for). `fw validate` runs exactly this;
it imports no model library, so a study file is checked at once."""

from __future__ import annotations

from .compose import Plan
from .contract import optional
from .draws import dataset_steps
from .episodes import DataPreview, kind_of
from .errors import DataError
from .protocol import check_protocol


def preflight(plan: Plan) -> None:
    """Components that can tell up front that they will fail (missing weights, say) do so before any work."""
    for stream in plan.streams.values():
        for step in (*stream.fit, *stream.neural):
            optional(step.make(), "preflight")()


def check_data(plan: Plan, preview: DataPreview) -> list[str]:
    """What `fw run` refuses about the data, for `fw validate` (from a preview) and `fw run` (from the episodes):
    no episodes, fewer than two classes, a modality a stream reads that the data lacks, splits it cannot give."""
    study = plan.study
    if not preview.labels:
        raise DataError(f"{preview.where} holds no episodes")
    present = sorted(set(preview.labels))
    if len(present) < 2:
        raise DataError(
            f"{preview.where} has episodes of one class only ({present[0]}); telling anomalies apart "
            "needs at least two classes"
        )
    for name, stream in plan.streams.items():
        if stream.modality not in preview.modalities:
            kind = kind_of(stream.modality)
            second = (
                f" (a second {kind} sensor is a stream {kind}.QUALIFIER that the data set must record)"
                if kind != stream.modality
                else ""
            )
            raise DataError(
                f"stream '{name}' reads '{stream.modality}', which the episodes of {preview.where} do not "
                f"all have (they have: {', '.join(sorted(preview.modalities)) or 'nothing'}); remove the "
                f"stream or choose another modality{second}"
            )
    for name, stream in plan.detect.streams.items() if plan.detect is not None else ():
        if stream.modality not in preview.modalities:
            raise DataError(
                f"detect.streams.{name} reads '{stream.modality}', which the episodes of {preview.where} "
                f"do not all have (they have: {', '.join(sorted(preview.modalities)) or 'nothing'})"
            )
    return check_protocol(
        study.protocol,
        preview.labels,
        preview.groups,
        study.train.val_fraction if plan.neural else None,
        preview.where,
        preview.safe_class,
    )


def check_before_work(plan: Plan) -> tuple[DataPreview | None, list[str]]:
    """Everything `fw run` would refuse, without training: the components' own preflight, then the data (when its
    source can preview it: a simulator that has not simulated yet previews its plan)."""
    preflight(plan)
    found = optional(dataset_steps(plan)[0][1].make(), "preview")(plan.study.base_dir)  # the first draw's
    if found is None:
        return None, []
    return found, check_data(plan, found)
