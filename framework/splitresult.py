"""What one split of a run gives: its scores at each level, the numbers that came with them (timing, model size,
robustness, online and unknown-anomaly evaluation, ...), its prediction rows and its learning curve.

One type from the split's task to the run's summary: the task makes it (in fw's process or a worker's, which
pickles it back), the runner logs it (``result.json`` is :meth:`SplitResult.to_dict`) and rebuilds it from MLflow
for ``--resume`` (:meth:`SplitResult.from_dict`), and ``metrics.aggregate`` / ``aggregate_extras`` read its fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

Scores = dict[str, Any]  # metrics.scores: weighted and per-class scores, confusion matrices
Rows = list[dict[str, Any]]  # prediction rows, as predictions.csv holds them

# the fields that result.json leaves out: the rows have files of their own, the curve is in the split run's metrics
NOT_IN_RESULT = ("predictions", "step_predictions", "history")


@dataclass
class SplitResult:
    """One split's result. A field left at None did not apply to the split (no per-step head, no held-out class,
    no online evaluation, ...) and is left out of ``result.json``; the fields are in ``result.json``'s order."""

    case: Scores  # one label per episode
    state: Scores | None = None  # every step, where the head labels steps
    draw: int | None = None  # the data set's draw (protocol.draws)
    unknown: dict[str, Any] | None = None  # held-out classes: held_out, chosen score, each score's metrics
    timing: dict[str, float] = field(default_factory=dict)  # seconds: features_s, train_s, test_s, ...
    parameters: dict[str, int] = field(default_factory=dict)  # the model's size: fixed and trained parameters
    detection: dict[str, Any] | None = None  # the detector's threshold and its calibration
    components: dict[str, float] | None = None  # the fitted components' own scores (e.g. the sound SVM's)
    noise: dict[str, dict[str, float]] | None = None  # per pixel-dropout share: the case-level headline scores
    multi_label: dict[str, Any] | None = None  # sets of classes: metrics.multilabel_scores (and its parts)
    online: dict[str, Any] | None = None  # online_eval.evaluate_online
    predictions: Rows = field(default_factory=list)  # one row per test episode
    step_predictions: Rows = field(default_factory=list)  # one row per test step (per-step heads)
    history: list[dict[str, float]] = field(default_factory=list)  # per-epoch losses and accuracies

    @property
    def levels(self) -> dict[str, Scores]:
        """The score levels the split has: case, and state where the head labels steps."""
        return {"case": self.case} | ({"state": self.state} if self.state is not None else {})

    def to_dict(self) -> dict[str, Any]:
        """The split's ``result.json`` (and its entry in the run's results.json): every field that applies but the
        rows and the curve."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name not in NOT_IN_RESULT and getattr(self, f.name) is not None
        }

    @classmethod
    def from_dict(
        cls,
        doc: dict[str, Any],
        predictions: Rows | None = None,
        step_predictions: Rows | None = None,
        history: list[dict[str, float]] | None = None,
    ) -> SplitResult:
        """A split's result as :meth:`to_dict` gave it (read back from its split run for ``--resume``)."""
        return cls(
            **{f.name: doc[f.name] for f in fields(cls) if f.name in doc and f.name not in NOT_IN_RESULT},
            predictions=predictions or [],
            step_predictions=step_predictions or [],
            history=history or [],
        )
