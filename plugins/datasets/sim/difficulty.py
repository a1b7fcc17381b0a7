"""The tabletop's difficulty levels (``difficulty: easy | standard | hard``): what changes in the scenes and in the
scene interpreter from one level to the next. ``standard`` is the tabletop of sim version 7 exactly (the same draws,
byte-identical sets, the same cache keys). (No PyBullet here: the data set's config imports it.)"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from .interpreter import InterpreterNoise

Difficulty = Literal["easy", "standard", "hard"]


@dataclass(frozen=True)
class Level:
    """What a level sets in the scenes (tasks.py, sensors.py) and in the realistic interpreter."""

    distractors: tuple[int, int]  # objects that take no part in the task: from lo to hi - 1 of them
    similar_distractors: bool  # distractors may take the colour of the task's own objects
    loc_shift: tuple[float, float]  # how far (m) the hand slides a LOC object sideways
    loc_tolerance: float  # a moved object is LOC beyond this (m); within it, the task just goes on
    nudge_share: float  # of the episodes without a hand anomaly, those where a hand nudges a bystander
    nudge_shift: tuple[float, float]  # how far (m) a nudge moves it (within the tolerance: the episode stays as it is)
    camera_jitter: float  # the camera mount's jitter, a multiple of standard's (+-3 cm eye, +-2 cm aim)
    interpreter_noise: float  # the realistic interpreter's miss, spurious-unknown and pose noise, x standard's
    min_visible: float | None  # the visible share below which an object is not matched (None: the noise model's)
    text: str  # the level in a sentence (the parameter's description, the docs)


LEVELS: dict[str, Level] = {
    "easy": Level(
        (0, 1),
        False,
        (0.15, 0.24),
        0.08,
        0.0,
        (0.0, 0.0),
        0.5,
        0.0,
        None,
        "no distractors, half the camera jitter, and a realistic interpreter without misses, spurious "
        "unknowns or lateral/tilt pose noise (depth noise and occlusion by the arm as at standard)",
    ),
    "standard": Level(
        (1, 3),
        False,
        (0.15, 0.24),
        0.08,
        0.0,
        (0.0, 0.0),
        1.0,
        1.0,
        None,
        "sim v7's scenes: one or two distractors of other colours, LOC slides of 15-24 cm, the "
        "interpreter's figures as given",
    ),
    "hard": Level(
        (3, 5),
        True,
        (0.05, 0.09),
        0.035,
        0.5,
        (0.01, 0.025),
        2.5,
        2.0,
        0.65,
        "clutter (three or four distractors, of any colour, the task objects' too), subtle LOC slides of "
        "5-9 cm (LOC beyond 3.5 cm), near-miss safe episodes (in half the episodes without a hand anomaly a "
        "hand nudges a bystander by 1-2.5 cm), 2.5 x the camera jitter, and twice the interpreter's misses, "
        "spurious unknowns and lateral/tilt pose noise, objects less than 65 % visible (clutter, the arm) not matched",
    ),
}
STANDARD = LEVELS["standard"]


def described() -> str:
    return "; ".join(f"{name}: {level.text}" for name, level in LEVELS.items())


def noise_at(noise: InterpreterNoise, level: Level) -> InterpreterNoise:
    """The realistic interpreter's figures at ``level`` (standard: ``noise`` itself)."""
    if level is STANDARD:
        return noise
    k = level.interpreter_noise
    return noise.model_copy(
        update={
            "miss_rate": min(noise.miss_rate * k, 0.5),
            "spurious_unknown": min(noise.spurious_unknown * k, 0.5),
            "xy_noise": noise.xy_noise * k,
            "tilt_noise": noise.tilt_noise * k,
            **({"min_visible": level.min_visible} if level.min_visible is not None else {}),
        }
    )
