"""The thesis' tasks (§3.2, Table 6.1) as scripted skills, with their anomalies and outcome checks.

Each task builds its scene, runs its skills (which report action phases as in thesis §5.2)
and returns the class that the physics produced, with the onset time of the anomaly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pybullet as p

from .world import HOME, TABLE_Z, World

CLASSES = ("safe", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA")
COLOURS = {
    "red": (0.85, 0.15, 0.12),
    "green": (0.15, 0.7, 0.2),
    "blue": (0.15, 0.3, 0.85),
    "yellow": (0.95, 0.85, 0.15),
    "orange": (0.95, 0.5, 0.1),
    "purple": (0.55, 0.2, 0.7),
    "cyan": (0.1, 0.75, 0.8),
    "white": (0.92, 0.92, 0.92),
}
SAFE_TASKS = ("pick-place", "stack", "push", "pour", "place-into")


@dataclass
class Outcome:
    label: str
    onset: float | None
    task: str
    note: str = ""


def colour(rng: np.random.Generator, avoid: set[str] = frozenset()) -> tuple[str, list[float]]:
    names = [n for n in COLOURS if n not in avoid]
    name = names[int(rng.integers(len(names)))]
    jitter = rng.uniform(-0.06, 0.06, 3)
    return name, [*np.clip(np.array(COLOURS[name]) + jitter, 0, 1).tolist(), 1.0]


def spot(rng: np.random.Generator, x=(0.45, 0.6), y=(-0.15, 0.15)) -> np.ndarray:
    return np.array([rng.uniform(*x), rng.uniform(*y)])


class Monitor:
    """Watches a condition at 40 Hz; remembers the first time it held (the anomaly onset, to 25 ms)."""

    EVERY = 6  # physics steps (240 Hz) between checks

    def __init__(self, world: World, condition: Callable[[World], bool]):
        self.condition, self.time, self.steps = condition, None, 0
        world.hooks.append(self)

    def __call__(self, world: World) -> None:
        self.steps += 1
        if self.time is None and self.steps % self.EVERY == 0 and self.condition(world):
            self.time = world.t


def set_phase(w: World, skill: str, phase: str) -> None:
    w.skill, w.phase = skill, phase


def distractors(w: World, rng: np.random.Generator, keep_clear: list[np.ndarray], used: set[str]) -> None:
    """Objects that take no part in the task, away from it: one or two (the level's count; at hard, of any colour,
    the task objects' too)."""
    low, high = w.level.distractors
    if w.level.similar_distractors:
        used = set()
    for i in range(int(rng.integers(low, high))):
        for _ in range(20):
            xy = spot(rng, (0.4, 0.68), (-0.3, 0.3))
            if all(np.linalg.norm(xy - k) > 0.14 for k in keep_clear):
                break
        name, rgba = colour(rng, used)
        if rng.random() < 0.5:
            w.block(f"distractor{i}_{name}", xy, rng.uniform(0.035, 0.05), rgba, yaw=rng.uniform(0, math.pi))
        else:
            w.fruit(f"distractor{i}_{name}", xy, rng.uniform(0.018, 0.028), rgba)
        keep_clear.append(xy)


# ---- skills ----------------------------------------------------------------------------------


def move_to(w: World, goal, skill: str = "move-to-location", speed: float = 0.3) -> None:
    set_phase(w, skill, "move-started")
    w.move(goal, speed)
    set_phase(w, skill, "move-ended")


def fingers_touch(w: World, name: str) -> bool:
    body = w.objects[name].body
    return any(
        cp[2] == body
        for link in (9, 10)
        for cp in p.getContactPoints(bodyA=w.robot, linkIndexA=link, physicsClientId=w.client)
    )


def pick_up(
    w: World, name: str, grip_height: float | None = None, lift: float = 0.15, speed: float = 0.25, at=None
) -> bool:
    """pick-started, pick-approaching, gripper-open, gripper-close, pick-end. False if nothing was grasped.

    ``at``: where the robot believes the object is (its position when the task was planned)."""
    obj = w.objects[name]
    pos = np.asarray(at) if at is not None else w.pose(name)[0]
    z = TABLE_Z + (grip_height if grip_height is not None else min(obj.height * 0.5, 0.03))
    set_phase(w, "pick-up", "pick-started")
    w.move([pos[0], pos[1], TABLE_Z + obj.height + 0.12], speed)
    set_phase(w, "pick-up", "gripper-open")
    w.gripper(0.08, 0.3)
    set_phase(w, "pick-up", "pick-approaching")
    w.move([pos[0], pos[1], z], speed * 0.5)
    set_phase(w, "pick-up", "gripper-close")
    w.gripper(0.0, 0.6)
    ok = fingers_touch(w, name) and w.opening() > 0.005
    if ok:
        w.attach(name)
    w.move([pos[0], pos[1], z + lift], speed * 0.6)
    set_phase(w, "pick-up", "pick-end")
    return ok


def put_down(w: World, xy, z_release: float, skill: str = "put-down", speed: float = 0.25) -> None:
    """place-started, place-approaching, gripper-open, place-ended (put-down and put-down-on)."""
    set_phase(w, skill, "place-started")
    w.move([xy[0], xy[1], z_release + 0.1], speed)
    set_phase(w, skill, "place-approaching")
    w.move([xy[0], xy[1], z_release], speed * 0.4, settle=0.3)
    set_phase(w, skill, "gripper-open")
    w.detach()
    w.gripper(0.08, 0.4)
    w.move([xy[0], xy[1], z_release + 0.12], speed * 0.6)
    set_phase(w, skill, "place-ended")


def push(w: World, name: str, height: float, distance: float, direction=(1.0, 0.0), speed: float = 0.12) -> None:
    """push-started, push-approaching, pushing, push-ended: a closed gripper moves through the object."""
    pos, _ = w.pose(name)
    d = np.array([*direction, 0.0]) / np.linalg.norm(direction)
    start = pos - d * (w.objects[name].size / 2 + 0.06)
    start[2] = TABLE_Z + height
    set_phase(w, "push", "push-started")
    w.gripper(0.0, 0.3)
    w.move(start + np.array([0, 0, 0.15]), 0.3)
    set_phase(w, "push", "push-approaching")
    w.move(start, 0.15)
    set_phase(w, "push", "pushing")
    w.move(start + d * (distance + 0.06), speed, settle=0.2)
    set_phase(w, "push", "push-ended")
    w.move(w.target + np.array([0, 0, 0.15]), 0.2)


def pour(w: World, container_xy, container_height: float, angle: float = 1.9, seconds: float = 1.2) -> None:
    """pour-started, pouring, pour-ended: the held cup turns about the fingers' axis over the container."""
    set_phase(w, "pour", "pour-started")
    above = np.array([container_xy[0], container_xy[1], TABLE_Z + container_height + 0.1])
    w.move(above, 0.2)
    set_phase(w, "pour", "pouring")
    n = int(seconds * 240)
    for i in range(1, n + 1):
        w.pivot(angle * i / n)
        w.step()
    w.wait(1.0)
    for i in range(n, -1, -1):
        w.pivot(angle * i / n)
        w.step()
    set_phase(w, "pour", "pour-ended")


def go_home(w: World) -> None:
    move_to(w, HOME, "move-to-location", 0.35)
    w.wait(0.4)


# ---- the hand that intervenes (LOC, DIS) ------------------------------------------------------


class HandIntervention:
    """A hand enters, grabs the target while the arm approaches it, and moves it (LOC) or takes it away (DIS)."""

    def __init__(
        self, w: World, rng: np.random.Generator, target: str, away: bool, start_after: float, nudge: bool = False
    ):
        """``nudge``: a near miss (hard): the object is moved by the level's nudge, within its LOC tolerance."""
        side = 1.0 if rng.random() < 0.5 else -1.0
        self.target, self.away, self.side = target, away, side
        self.start_at = w.t + start_after
        pos, _ = w.pose(target)
        self.start = np.array(pos)
        h = w.objects[target].height
        self.enter = np.array([pos[0] + rng.uniform(-0.05, 0.05), side * 0.55, TABLE_Z + h + 0.04])
        w.hand(self.enter.tolist())
        self.hand = w.objects["hand"].body
        self.grab_at = np.array([pos[0], pos[1], TABLE_Z + h + 0.021])
        if away:
            self.drop = np.array([pos[0] + rng.uniform(-0.05, 0.1), side * 0.9, TABLE_Z + 0.35])
        else:
            d = rng.uniform(*(w.level.nudge_shift if nudge else w.level.loc_shift))
            along = 0.0 if nudge else rng.uniform(-0.06, 0.06)
            self.drop = np.array([pos[0] + along, pos[1] + side * d, TABLE_Z + h + 0.02])
        self.speed = rng.uniform(0.7, 1.0)
        # in low, under the arm that is still above the object, then away with it
        self.plan = [
            ("go", self.grab_at + [0, side * 0.06, 0.01]),
            ("go", self.grab_at),
            ("grab", None),
            ("go", self.grab_at + [0, 0, 0.05]),
            ("go", self.drop + [0, 0, 0.05]),
            ("go", self.drop),
            ("release", None),
            ("go", self.drop + [0, side * 0.15, 0.12]),
            ("go", self.enter + [0, side * 0.3, 0.1]),
        ]
        self.grabbed_at: float | None = None
        self.fix: int | None = None
        self.pos = self.enter.copy()
        w.hooks.append(self)

    def __call__(self, w: World) -> None:
        if w.t < self.start_at or not self.plan:
            return
        action, goal = self.plan[0]
        if action == "grab":
            tp, to = p.getBasePositionAndOrientation(w.objects[self.target].body, physicsClientId=w.client)
            hp, ho = p.getBasePositionAndOrientation(self.hand, physicsClientId=w.client)
            inv = p.invertTransform(hp, ho)
            rel = p.multiplyTransforms(inv[0], inv[1], tp, to)
            self.fix = p.createConstraint(
                self.hand,
                -1,
                w.objects[self.target].body,
                -1,
                p.JOINT_FIXED,
                [0, 0, 0],
                rel[0],
                [0, 0, 0],
                rel[1],
                physicsClientId=w.client,
            )
            self.grabbed_at = w.t
            w.phase_note = "hand-grabbed"
            self.plan.pop(0)
            return
        if action == "release":
            if self.fix is not None:
                p.removeConstraint(self.fix, physicsClientId=w.client)
            self.plan.pop(0)
            return
        step = self.speed / 240.0
        delta = goal - self.pos
        if np.linalg.norm(delta) <= step:
            self.pos = goal.copy()
            self.plan.pop(0)
        else:
            self.pos = self.pos + delta / np.linalg.norm(delta) * step
        p.changeConstraint(w.hand_mover, self.pos.tolist(), maxForce=120, physicsClientId=w.client)


class BystanderTaken:
    """A second anomaly in the same episode (``--combined DIS+X``): while the task runs (and its own anomaly X
    happens), the hand takes one of the distractors, an object the task does not touch, out of the scene (DIS).
    Started ``after`` seconds into the task, once the task has built its scene; its own random numbers, so the task
    and its anomaly play as they would alone."""

    def __init__(self, w: World, rng: np.random.Generator, after: float, nudge: bool = False):
        self.rng, self.at, self.nudge = rng, w.t + after, nudge
        self.hand: HandIntervention | None = None
        self.name = ""
        w.hooks.append(self)

    def __call__(self, w: World) -> None:
        if self.name or w.t < self.at:
            return
        names = sorted(n for n in w.objects if n.startswith("distractor"))
        if not names:
            self.name = "-"
            return
        self.name = names[int(self.rng.integers(len(names)))]
        self.hand = HandIntervention(w, self.rng, self.name, not self.nudge, 0.0, self.nudge)

    def within_tolerance(self, w: World, outcome: Outcome) -> Outcome:
        """A nudge's episode: its own outcome when the bystander stayed within the LOC tolerance and upright, else
        unclear (simulated again)."""
        if self.hand is None or self.hand.grabbed_at is None:
            return outcome
        moved = float(np.linalg.norm(w.pose(self.name)[0][:2] - self.hand.start[:2]))
        if moved > w.level.loc_tolerance or w.tilt(self.name) > 20:
            return Outcome("unclear", None, outcome.task, f"a nudged bystander moved {moved:.3f} m")
        return Outcome(
            outcome.label,
            outcome.onset,
            outcome.task,
            f"{outcome.note}; a hand nudged a bystander by {moved:.3f} m".lstrip("; "),
        )

    def outcome(self, w: World) -> Outcome | None:
        """DIS when the hand took the object off the table, else None."""
        if self.hand is None or self.hand.grabbed_at is None:
            return None
        end = w.pose(self.name)[0]
        if abs(end[0] - 0.5) < 0.75 and abs(end[1]) < 0.4 and end[2] > TABLE_Z - 0.01:
            return None
        return Outcome("DIS", self.hand.grabbed_at, "bystander", "the hand took a bystander object away")


def near_miss(w: World, side: np.random.Generator, intent: str) -> BystanderTaken | None:
    """At a level with nudges, in that share of the episodes without a hand anomaly: a hand that nudges a bystander
    within the tolerance (a near-miss: a hand in view, an object moved a little, nothing wrong)."""
    if not w.level.nudge_share or intent in ("LOC", "DIS") or "+" in intent or side.random() >= w.level.nudge_share:
        return None
    return BystanderTaken(w, side, float(side.uniform(1.0, 3.5)), nudge=True)


def combined_outcome(first: Outcome, second: Outcome | None) -> Outcome:
    """The episode's outcome with two anomalies: label 'A+B' (classes in CLASSES order), the earlier onset."""
    if second is None or first.label in ("safe", "unclear"):
        return second if second is not None and first.label == "safe" else first
    labels = sorted({first.label, second.label}, key=CLASSES.index)
    onsets = [o for o in (first.onset, second.onset) if o is not None]
    return Outcome("+".join(labels), min(onsets) if onsets else None, first.task, f"{first.note}; {second.note}")


# ---- tasks -----------------------------------------------------------------------------------


def task_pick_place(w: World, rng: np.random.Generator, intent: str) -> Outcome:
    """Pick an object and put it down elsewhere; LOC/DIS: the hand moves it or takes it away meanwhile."""
    xy = spot(rng, (0.48, 0.58), (-0.08, 0.08))
    dest = spot(rng, (0.42, 0.55), (-0.2, 0.2))
    while np.linalg.norm(dest - xy) < 0.12:
        dest = spot(rng, (0.42, 0.55), (-0.2, 0.2))
    name, rgba = colour(rng)
    if rng.random() < 0.6:
        w.block(
            f"block_{name}",
            xy,
            rng.uniform(0.04, 0.055),
            rgba,
            rng.uniform(0.05, 0.2),
            "target",
            rng.uniform(-0.4, 0.4),
        )
    else:
        w.fruit(f"fruit_{name}", xy, rng.uniform(0.022, 0.03), rgba, rng.uniform(0.04, 0.12), "target")
    target = next(n for n, o in w.objects.items() if o.role == "target")
    distractors(w, rng, [xy, dest], {name})
    start = w.pose(target)[0]
    hand = None
    if intent in ("LOC", "DIS"):
        hand = HandIntervention(w, rng, target, intent == "DIS", rng.uniform(0.0, 0.3))
    move_to(w, [xy[0], xy[1], TABLE_Z + 0.2], "move-towards-object", 0.25)
    held = pick_up(w, target, at=start)
    if held:
        put_down(w, dest, TABLE_Z + w.objects[target].height / 2 + 0.005)
    go_home(w)
    end = w.pose(target)[0]
    on_table = abs(end[0] - 0.5) < 0.75 and abs(end[1]) < 0.5 and end[2] > TABLE_Z - 0.01
    if hand is not None and hand.grabbed_at is not None:
        if not on_table or abs(end[1]) > 0.4:
            return Outcome("DIS", hand.grabbed_at, "pick-place", "the hand took the object away")
        if np.linalg.norm(end[:2] - start[:2]) > w.level.loc_tolerance and not held:
            return Outcome("LOC", hand.grabbed_at, "pick-place", "the hand moved the object")
    if held and np.linalg.norm(end[:2] - dest) < 0.05:
        return Outcome("safe", None, "pick-place")
    return Outcome("safe" if held else "unclear", None, "pick-place", "the pick did not go as scripted")


def task_stack(w: World, rng: np.random.Generator, intent: str) -> Outcome:
    """Stack three blocks; EUA: the middle one sits with an offset and the tower falls on the last placement."""
    base_xy = spot(rng, (0.5, 0.56), (-0.05, 0.05))
    size = rng.uniform(0.045, 0.052)
    used: set[str] = set()
    names = []
    spots = [base_xy, spot(rng, (0.42, 0.5), (0.12, 0.2)), spot(rng, (0.42, 0.5), (-0.2, -0.12))]
    for i, xy in enumerate(spots):
        cname, rgba = colour(rng, used)
        used.add(cname)
        names.append(
            w.block(
                f"block{i}_{cname}",
                xy,
                size,
                rgba,
                rng.uniform(0.06, 0.12),
                "support" if i == 0 else "target",
                rng.uniform(-0.1, 0.1),
            ).name
        )
    distractors(w, rng, [*spots], used)
    if intent == "EUA":
        d1, d2 = rng.uniform(0.38, 0.46) * size, rng.uniform(0.45, 0.55) * size
    else:
        d1, d2 = rng.uniform(-0.12, 0.12) * size, rng.uniform(-0.12, 0.12) * size
    direction = np.array([0.0, 1.0]) if rng.random() < 0.5 else np.array([0.0, -1.0])
    top_z: dict[str, float] = {}
    # watched from the first placement on: a placed block (not in the gripper) sinks or tips
    fell = Monitor(
        w,
        lambda w: any(
            n in top_z and w.held != n and (w.pose(n)[0][2] < top_z[n] - 0.02 or w.tilt(n) > 20) for n in names[1:]
        ),
    )
    for level, (name, offset) in enumerate(((names[1], d1), (names[2], d1 + d2)), start=1):
        move_to(w, [*w.pose(name)[0][:2], TABLE_Z + 0.2], "move-towards-object", 0.3)
        if not pick_up(w, name):
            go_home(w)
            return Outcome("unclear", None, "stack", "a block was not grasped")
        base = w.pose(names[0])[0][:2]
        xy = base + direction * offset
        z = TABLE_Z + size * (level + 0.5) + 0.004
        top_z[name] = z
        put_down(w, xy, z, "put-down-on")
    released = w.t
    go_home(w)
    w.wait(0.5)
    collapsed = w.pose(names[2])[0][2] < top_z[names[2]] - size * 0.6
    if collapsed:
        onset = fell.time if fell.time is not None else released
        return Outcome("EUA", onset, "stack", "the tower collapsed")
    return Outcome("safe", None, "stack", "the tower stands")


def task_push(w: World, rng: np.random.Generator, intent: str) -> Outcome:
    """Push an object; OTA: a bottle pushed above its centre of mass overturns."""
    xy = spot(rng, (0.45, 0.52), (-0.1, 0.1))
    cname, rgba = colour(rng)
    bottle = intent == "OTA" or rng.random() < 0.5
    if bottle:
        height = rng.uniform(0.17, 0.22)
        obj = w.bottle(f"bottle_{cname}", xy, rng.uniform(0.025, 0.032), height, rgba, rng.uniform(0.15, 0.3), "target")
        h = height * (rng.uniform(0.72, 0.85) if intent == "OTA" else rng.uniform(0.1, 0.2))
    else:
        obj = w.box(
            f"box_{cname}",
            xy,
            (rng.uniform(0.05, 0.08), rng.uniform(0.05, 0.08), rng.uniform(0.04, 0.07)),
            rgba,
            rng.uniform(0.1, 0.3),
            "target",
        )
        h = obj.height * 0.4
    distractors(w, rng, [xy, xy + [0.15, 0]], {cname})
    tipped = Monitor(w, lambda w: w.tilt(obj.name) > 20)
    push(w, obj.name, h, rng.uniform(0.08, 0.12))
    go_home(w)
    if w.tilt(obj.name) > 60:
        return Outcome("OTA", tipped.time, "push", "the object overturned")
    return Outcome("safe", None, "push", "the object slid upright")


def _container(w: World, rng: np.random.Generator, xy, inner: float, height: float, role: str = "container"):
    cname, rgba = colour(rng, {"white"})
    return w.open_box(f"bin_{cname}", xy, inner, height, 0.006, rgba, 0.8, "container", role)


def _spill_count(w: World, bin_xy, half: float) -> int:
    out = 0
    for s in w.spheres:
        pos = p.getBasePositionAndOrientation(s, physicsClientId=w.client)[0]
        inside = abs(pos[0] - bin_xy[0]) < half and abs(pos[1] - bin_xy[1]) < half
        if pos[2] < TABLE_Z + 0.011 and not inside:  # resting on the table top itself, not in a cup or bin
            out += 1
    return out


def task_pour(w: World, rng: np.random.Generator, intent: str) -> Outcome:
    """Pour small spheres from a cup into a container; SPC: the container is already partly full and overflows."""
    cup_xy = spot(rng, (0.45, 0.5), (-0.2, -0.14))
    bin_xy = spot(rng, (0.52, 0.58), (0.02, 0.1))
    inner, height = rng.uniform(0.075, 0.09), rng.uniform(0.03, 0.04)
    _container(w, rng, bin_xy, inner, height)
    cname, rgba = colour(rng, {"white"})
    cup = w.open_box(f"cup_{cname}", cup_xy, 0.05, 0.075, 0.005, rgba, 0.12, "cup", "target")
    radius, pitch = 0.008, 0.0165
    srgba = [*colour(rng)[1][:3], 1.0]
    for i in range(int(rng.integers(20, 25))):
        w.sphere(
            [
                cup_xy[0] + (i % 3 - 1) * pitch * 0.95,
                cup_xy[1] + ((i // 3) % 3 - 1) * pitch * 0.95,
                TABLE_Z + 0.016 + pitch * (i // 9),
            ],
            radius,
            srgba,
        )
    if intent == "SPC":
        per_row = int((inner - 0.002) // pitch)
        fill = int(per_row * per_row * rng.uniform(2.1, 2.5))
        for i in range(fill):
            gx, gy, layer = i % per_row, (i // per_row) % per_row, i // (per_row * per_row)
            w.sphere(
                [
                    bin_xy[0] - (per_row - 1) * pitch / 2 + gx * pitch,
                    bin_xy[1] - (per_row - 1) * pitch / 2 + gy * pitch,
                    TABLE_Z + 0.015 + layer * pitch,
                ],
                radius,
                [0.85, 0.85, 0.85, 1.0],
            )
    distractors(w, rng, [cup_xy, bin_xy], {cname})
    w.wait(0.6)
    half = inner / 2 + 0.006
    before = _spill_count(w, bin_xy, half)
    move_to(w, [cup_xy[0], cup_xy[1], TABLE_Z + 0.2], "move-towards-object", 0.3)
    if not pick_up(w, cup.name, grip_height=0.065, lift=0.16, speed=0.2):
        go_home(w)
        return Outcome("unclear", None, "pour", "the cup was not grasped")
    spilled = Monitor(w, lambda w: _spill_count(w, bin_xy, half) - before >= 1)
    pour(w, bin_xy, height)
    put_down(w, cup_xy, TABLE_Z + 0.065, "put-down")
    go_home(w)
    spill = _spill_count(w, bin_xy, half) - before
    if spill >= 3:
        return Outcome("SPC", spilled.time, "pour", f"{spill} spheres reached the table")
    return Outcome("safe", None, "pour", f"{spill} spheres reached the table")


def task_place_into(w: World, rng: np.random.Generator, intent: str) -> Outcome:
    """Put an object into a container; FCA: the container is full and the object falls out onto the table."""
    bin_xy = spot(rng, (0.52, 0.58), (0.0, 0.1))
    inner, height = rng.uniform(0.11, 0.13), rng.uniform(0.04, 0.05)
    _container(w, rng, bin_xy, inner, height)
    fname, rgba = colour(rng)
    fruit_xy = spot(rng, (0.44, 0.5), (-0.2, -0.12))
    fruit = w.fruit(f"fruit_{fname}", fruit_xy, rng.uniform(0.022, 0.028), rgba, rng.uniform(0.04, 0.1), "target")
    contents = []
    if intent == "FCA":
        r = inner / 4 - 0.001  # four balls fill the floor, a fifth crowns the heap
        for i, (dx, dy) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1), (0, 0))):
            cname, crgba = colour(rng, {fname})
            ball = w.fruit(f"content{i}_{cname}", bin_xy, r, crgba, 0.05, "content")
            z = TABLE_Z + 0.007 + r + (r * 1.3 if i == 4 else 0)
            p.resetBasePositionAndOrientation(
                ball.body, [bin_xy[0] + dx * r, bin_xy[1] + dy * r, z], [0, 0, 0, 1], physicsClientId=w.client
            )
            contents.append(ball.name)
    elif rng.random() < 0.5:
        cname, crgba = colour(rng, {fname})
        b = w.block(f"content0_{cname}", bin_xy + np.array([inner / 4, 0]), inner / 2 - 0.01, crgba, 0.1, "content")
        contents.append(b.name)
    distractors(w, rng, [bin_xy, fruit_xy], {fname})
    w.wait(0.5)
    half = inner / 2 + 0.006
    move_to(w, [fruit_xy[0], fruit_xy[1], TABLE_Z + 0.2], "move-towards-object", 0.3)
    if not pick_up(w, fruit.name):
        go_home(w)
        return Outcome("unclear", None, "place-into", "the object was not grasped")
    out = Monitor(
        w,
        lambda w: (
            w.pose(fruit.name)[0][2] < TABLE_Z + fruit.size / 2 + 0.01
            and not (
                abs(w.pose(fruit.name)[0][0] - bin_xy[0]) < half and abs(w.pose(fruit.name)[0][1] - bin_xy[1]) < half
            )
        ),
    )
    top_z = TABLE_Z + (inner * 0.75 + 0.05 if intent == "FCA" else height + 0.03)
    put_down(w, bin_xy + rng.uniform(-0.012, 0.012, 2), top_z, "put-down")
    go_home(w)
    w.wait(0.8)
    if out.time is not None:
        return Outcome("FCA", out.time, "place-into", "the object fell out of the container")
    return Outcome("safe", None, "place-into", "the object stayed in the container")


TASKS = {
    "pick-place": task_pick_place,
    "stack": task_stack,
    "push": task_push,
    "pour": task_pour,
    "place-into": task_place_into,
}
COMBINABLE = ("EUA", "OTA", "SPC", "FCA")  # tasks whose own anomaly leaves the hand free to take a bystander (DIS)
TASK_OF = {"LOC": "pick-place", "DIS": "pick-place", "EUA": "stack", "OTA": "push", "SPC": "pour", "FCA": "place-into"}
