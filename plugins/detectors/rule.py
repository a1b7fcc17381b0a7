"""``probability-rule``: fw's first online rule as a detector — an anomaly class is detected once the identifier
gives it the highest probability, at least ``threshold``, on ``persistence`` consecutive ticks.

Reads the identifier's class probabilities (every modality the identifier reads). The score of a tick is the lowest
probability of the current most probable class over the last ``persistence`` ticks when that class is the same
anomaly class on all of them, else 0; an alarm is a score at or above ``threshold``."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, hookimpl


class RuleConfig(Config):
    threshold: float = Field(0.8, gt=0, le=1, description="probability the most probable anomaly class needs")
    persistence: int = Field(3, ge=1, le=1000, description="consecutive ticks it needs it")


class _RuleStepper:
    def __init__(self, safe: int | None, persistence: int):
        self.safe = safe
        self.last: deque[tuple[int, float]] = deque(maxlen=persistence)

    def push(self, probs: Any) -> float:
        if probs is None:  # nothing from the identifier yet: the run so far stands
            return float("nan")
        p = np.asarray(probs, dtype=np.float64)
        self.last.append((int(np.argmax(p)), float(p.max())))
        classes = {c for c, _ in self.last}
        if len(self.last) < (self.last.maxlen or 1) or len(classes) > 1 or classes == {self.safe}:
            return 0.0
        return min(v for _, v in self.last)


class ProbabilityRule:
    """An anomaly class once the identifier gives it the highest probability, at least threshold, on persistence ticks."""

    def __init__(self, config: RuleConfig):
        self.config = config
        self.safe: int | None = None

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.safe = classes.index(safe_class) if safe_class in classes else None

    def fit(self, X: list[np.ndarray], y: np.ndarray, onsets: list[int | None]) -> None:
        """A rule: nothing to learn."""

    def online(self) -> _RuleStepper:
        return _RuleStepper(self.safe, self.config.persistence)

    def threshold(self) -> float:
        return self.config.threshold

    def state(self) -> dict[str, Any]:
        return {"safe": self.safe}

    def load_state(self, state: dict[str, Any]) -> None:
        self.safe = state.get("safe")


@hookimpl
def fw_register(registry):
    registry.add(
        "detector",
        "probability-rule",
        ProbabilityRule,
        config=RuleConfig,
        tags={"input": "probabilities", "fit_on": "all"},
    )
