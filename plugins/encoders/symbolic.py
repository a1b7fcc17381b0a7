"""Symbolic encoders of the symbol-based framework (thesis ch. 5): scene-interpreter predicates and
gripper readings as fixed-length vectors.

``symbolic`` turns each record of a ``symbols`` stream (one per visual update) into one vector:

- the action phase and the skill, one-hot over the vocabularies seen in the train split (plus an
  ``other`` slot for anything new);
- per object **slot**: present in the record, existence yes / no / unknown (one-hot), location
  changed (``moved``), displacement (m), tilt (degrees / 90), on top of another object, the offset
  of that on-relation (m), and an object of this kind below it;
- the number of objects that exist and the number of on-relations.

Episodes may hold different objects. Objects are mapped to slots by **role** (e.g. target,
container, other — the roles seen in the train split, most frequent first), ``slots_per_role``
slots per role, objects of one role in name order; objects beyond the slots are left out, a
missing object leaves its slot at zero with ``present = 0``. So "the target" is always the same
features whatever it is called. Records without roles fall back to role ``other``.

``gripper-symbols`` (§5.2): from the gripper stream, closed/open (opening below ``threshold``
of a ``range`` wide gripper: 5 cm of 8 cm), the opening as a fraction of the range, the force as a
fraction of ``force_max`` (35 N) and the laser distance, at the gripper's rate.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.errors import DataError
from fw.framework.steppers import RowwiseEncoder, StatelessRowwise

EXISTS = ("yes", "no", "unknown")
SLOT_FEATURES = (
    "present",
    "exists_yes",
    "exists_no",
    "exists_unknown",
    "moved",
    "displacement",
    "tilt",
    "on_top",
    "on_offset",
    "below",
)


class SymbolicConfig(Config):
    slots_per_role: int = Field(2, ge=1, le=16, description="object slots per role")
    max_roles: int = Field(4, ge=1, le=16, description="roles with slots (the most frequent in the train split)")


class Symbolic:
    """Scene-interpreter predicates (existence, location change, on-relations, phase) as one vector per record."""

    def __init__(self, config: SymbolicConfig):
        self.config = config
        self.phases: list[str] = []
        self.skills: list[str] = []
        self.roles: list[str] = []

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        phases, skills, roles = Counter(), Counter(), Counter()
        for stream in inputs:
            for rec in stream.data:
                phases[str(rec.get("phase", "none"))] += 1
                skills[str(rec.get("skill", "none"))] += 1
                for obj in (rec.get("objects") or {}).values():
                    roles[str(obj.get("role", "other"))] += 1
        self.phases, self.skills = sorted(phases), sorted(skills)
        self.roles = [r for r, _ in sorted(roles.items(), key=lambda kv: (-kv[1], kv[0]))][: self.config.max_roles]

    def feature_names(self) -> list[str]:
        names = [f"phase={p}" for p in (*self.phases, "other")] + [f"skill={s}" for s in (*self.skills, "other")]
        for role in self.roles:
            for k in range(self.config.slots_per_role):
                names += [f"{role}{k}.{f}" for f in SLOT_FEATURES]
        return names + ["n_existing", "n_on"]

    def slots(self, objects: dict[str, Any]) -> dict[str, int]:
        """Object name -> slot index (see the module doc)."""
        out: dict[str, int] = {}
        for r, role in enumerate(self.roles):
            names = sorted(n for n, o in objects.items() if str(o.get("role", "other")) == role)
            for k, name in enumerate(names[: self.config.slots_per_role]):
                out[name] = r * self.config.slots_per_role + k
        return out

    def vector(self, rec: dict[str, Any]) -> np.ndarray:
        n_phase, n_skill = len(self.phases) + 1, len(self.skills) + 1
        per = len(SLOT_FEATURES)
        n_slots = len(self.roles) * self.config.slots_per_role
        v = np.zeros(n_phase + n_skill + n_slots * per + 2, dtype=np.float32)
        phase, skill = str(rec.get("phase", "none")), str(rec.get("skill", "none"))
        v[self.phases.index(phase) if phase in self.phases else n_phase - 1] = 1
        v[n_phase + (self.skills.index(skill) if skill in self.skills else n_skill - 1)] = 1
        objects = rec.get("objects") or {}
        slots = self.slots(objects)
        base = n_phase + n_skill
        on = [(str(rel[0]), str(rel[1]), float(rel[2]) if len(rel) > 2 else 0.0) for rel in rec.get("on") or []]
        for name, obj in objects.items():
            if name not in slots:
                continue
            o = base + slots[name] * per
            exists = str(obj.get("exists", "unknown"))
            v[o] = 1
            v[o + 1 + (EXISTS.index(exists) if exists in EXISTS else 2)] = 1
            v[o + 4] = float(bool(obj.get("moved", False)))
            v[o + 5] = float(obj.get("displacement", 0.0) or 0.0)
            v[o + 6] = float(obj.get("tilt", 0.0) or 0.0) / 90.0
            tops = [off for a, _, off in on if a == name]
            v[o + 7] = float(bool(tops))
            v[o + 8] = max((abs(x) for x in tops), default=0.0)
            v[o + 9] = float(any(b == name for _, b, _ in on))
        v[-2] = sum(str(o.get("exists")) == "yes" for o in objects.values())
        v[-1] = len(on)
        return v

    def transform(self, stream: Any) -> Features:
        if stream.modality != "symbols" and not isinstance(stream.data, list):
            raise DataError(f"symbolic reads a records stream (symbols), not '{stream.modality}'")
        rows = [self.vector(rec) for rec in stream.data]
        values = np.stack(rows) if rows else np.zeros((0, len(self.feature_names())), np.float32)
        return Features(values, np.asarray(stream.times, dtype=np.float64), "sequence")

    def online(self) -> RowwiseEncoder:
        """Row by row: each new observation once."""
        return RowwiseEncoder(self)

    def state(self) -> dict[str, Any]:
        return {"phases": self.phases, "skills": self.skills, "roles": self.roles}

    def load_state(self, state: dict[str, Any]) -> None:
        self.phases, self.skills, self.roles = list(state["phases"]), list(state["skills"]), list(state["roles"])


class GripperSymbolsConfig(Config):
    threshold: float = Field(0.05, gt=0, description="opening below this is 'closed' (m)")
    range: float = Field(0.08, gt=0, description="full opening of the gripper (m)")
    force_max: float = Field(35.0, gt=0, description="force of a full grip (N)")
    opening: str = Field("opening", description="the gripper stream's opening channel")
    force: str = Field("force", description="the gripper stream's force channel")
    laser: str | None = Field("laser", description="column of the laser distance (null: none)")


class GripperSymbols(StatelessRowwise):
    """Gripper closed/open (5 cm threshold over 8 cm), opening and force fractions and laser distance (§5.2)."""

    def __init__(self, config: GripperSymbolsConfig):
        self.config = config

    def transform(self, stream: Any) -> Features:
        c = self.config
        columns = list(stream.columns or [])
        wanted = [c.opening, c.force] + ([c.laser] if c.laser else [])
        missing = [n for n in wanted if n not in columns]
        if missing:
            raise DataError(
                f"gripper-symbols needs column {missing[0]!r} in the '{stream.modality}' stream "
                f"(it has {', '.join(columns) or 'no named columns'}); set opening/force/laser"
            )
        data = np.asarray(stream.data, dtype=np.float32).reshape(len(stream.times), -1)
        opening = data[:, columns.index(c.opening)]
        force = data[:, columns.index(c.force)]
        parts = [
            (opening < c.threshold).astype(np.float32),
            np.clip(opening / c.range, 0, 1.5),
            np.clip(force / c.force_max, 0, 2),
        ]
        if c.laser:
            parts.append(data[:, columns.index(c.laser)])
        return Features(np.stack(parts, axis=1).astype(np.float32), np.asarray(stream.times, np.float64), "sequence")


@hookimpl
def fw_register(registry):
    registry.add(
        "encoder",
        "symbolic",
        Symbolic,
        config=SymbolicConfig,
        tags={"modality": ("symbols",), "output": "sequence", "trainer": "fit"},
    )
    registry.add(
        "encoder",
        "gripper-symbols",
        GripperSymbols,
        config=GripperSymbolsConfig,
        tags={"modality": ("gripper",), "output": "sequence", "trainer": "fit"},
    )
