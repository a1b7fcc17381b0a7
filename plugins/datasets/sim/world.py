"""The PyBullet tabletop: a table, a Franka Panda with IK skills, objects, containers and a "hand".

Everything runs in DIRECT mode (no display). Skills are plain functions that step the world
until they are done; every step goes through :meth:`World.step`, where the sensors sample
on their own clocks.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np
import pybullet as p
import pybullet_data

from .difficulty import STANDARD, Level

DT = 1.0 / 240.0
TABLE_Z = 0.625
ARM_JOINTS = list(range(7))
FINGERS = (9, 10)
EE_LINK = 11
DOWN = p.getQuaternionFromEuler([math.pi, 0.0, 0.0])
PANDA_WHITE, PANDA_DARK = [0.93, 0.93, 0.93, 1.0], [0.25, 0.25, 0.27, 1.0]
REST = [0.0, -0.6, 0.0, -2.4, 0.0, 1.9, 0.785]
HOME = (0.35, 0.0, TABLE_Z + 0.35)
IK_EVERY = 4  # physics steps between IK solutions (240 / 4 = 60 Hz)
REST_CHECK = 30  # physics steps between looks for objects at rest (which then sleep)


def _sleeps(role: str) -> bool:
    """What the gripper grasps or pushes (a task's target, a tower's base) stays a multibody, whose contact
    with the fingers is the one the grasps were tuned on; the rest (beads, bins, contents, distractors) sleep."""
    return role not in ("target", "support", "hand")


@lru_cache(maxsize=1)
def panda_urdf() -> str:
    """pybullet_data's Panda with its collision meshes as visuals too: the visual meshes hold ~100,000
    triangles (the CPU renderer's cost at 64 px, 7x that of the whole rest of the scene); the collision
    meshes (~3,500) give the same silhouette. Written once per machine, atomically."""
    folder = os.path.join(pybullet_data.getDataPath(), "franka_panda")
    with open(os.path.join(folder, "panda.urdf")) as fh:
        text = fh.read()
    text = text.replace("package://meshes/visual/", "package://meshes/collision/")
    text = text.replace("package://meshes/", os.path.join(folder, "meshes", ""))
    path = os.path.join(
        tempfile.gettempdir(), f"fw-panda-lowpoly-{hashlib.sha256(text.encode()).hexdigest()[:12]}.urdf"
    )
    if not os.path.isfile(path):
        fd, tmp = tempfile.mkstemp(dir=tempfile.gettempdir(), suffix=".urdf")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    return path


@dataclass
class Obj:
    """A scene object: its body id, name, kind (block, fruit, bottle, box, cup, container, sphere) and size (m)."""

    body: int
    name: str
    kind: str
    size: float
    role: str = "other"
    height: float = 0.0


@dataclass
class World:
    client: int
    rng: np.random.Generator
    robot: int = -1
    table: int = -1
    objects: dict[str, Obj] = field(default_factory=dict)
    spheres: list[int] = field(default_factory=list)
    t: float = 0.0
    steps: int = 0  # physics steps taken
    phase: str = "idle"
    skill: str = "idle"
    hooks: list[Callable[["World"], None]] = field(default_factory=list)
    grasp: int | None = None
    held: str | None = None
    target: np.ndarray = field(default_factory=lambda: np.array(HOME))
    orientation: tuple = DOWN
    level: Level = STANDARD  # the difficulty level of the scenes the tasks build (difficulty.py)

    # ---- setup ----------------------------------------------------------------------------
    @staticmethod
    def create(rng: np.random.Generator, level: Level = STANDARD) -> "World":
        client = p.connect(p.DIRECT)
        w = World(client, rng, level=level)
        w.reset()
        return w

    def reset(self) -> None:
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(DT, physicsClientId=c)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        p.loadURDF("plane.urdf", physicsClientId=c)
        self.table = p.loadURDF("table/table.urdf", [0.5, 0, 0], useFixedBase=True, physicsClientId=c)
        self.robot = p.loadURDF(
            panda_urdf(),
            [0, 0, TABLE_Z],
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
            physicsClientId=c,
        )
        for link, rgba in (
            (-1, PANDA_WHITE),
            *((j, PANDA_WHITE) for j in range(7)),
            (7, PANDA_DARK),
            (8, PANDA_DARK),
            (9, PANDA_DARK),
            (10, PANDA_DARK),
        ):
            p.changeVisualShape(self.robot, link, rgbaColor=rgba, physicsClientId=c)
        for j, q in zip(ARM_JOINTS, REST):
            p.resetJointState(self.robot, j, q, physicsClientId=c)
        for j in FINGERS:
            p.resetJointState(self.robot, j, 0.04, physicsClientId=c)
            p.changeDynamics(self.robot, j, lateralFriction=1.5, physicsClientId=c)
        self.objects, self.spheres, self.t, self.hooks, self.steps = {}, [], 0.0, [], 0
        self._ik_step, self._finger_set = -IK_EVERY, None
        self.sleepers: list[int] = []  # plain rigid bodies (spheres, their containers) that may sleep at rest
        self.resting: dict[int, int] = {}
        self.grasp, self.held = None, None
        self.finger_target = 0.04
        self.target = np.array(self.ee_pos())
        self.orientation = DOWN

    def close(self) -> None:
        p.disconnect(self.client)

    # ---- bodies ---------------------------------------------------------------------------
    def _body(
        self,
        shapes: list[tuple[list[float], list[float]]],
        mass: float,
        pos,
        rgba,
        orn=(0, 0, 0, 1),
        friction: float = 0.8,
        sleeper: bool = True,
    ) -> int:
        """A rigid body from boxes: [(half extents, offset)]; a ``sleeper`` sleeps while it rests."""
        c = self.client
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * len(shapes),
            halfExtents=[s[0] for s in shapes],
            collisionFramePositions=[s[1] for s in shapes],
            physicsClientId=c,
        )
        vis = p.createVisualShapeArray(
            [p.GEOM_BOX] * len(shapes),
            halfExtents=[s[0] for s in shapes],
            visualFramePositions=[s[1] for s in shapes],
            rgbaColors=[rgba] * len(shapes),
            physicsClientId=c,
        )
        body = self._create(mass, col, vis, pos, orn, sleeper)
        p.changeDynamics(
            body, -1, lateralFriction=friction, rollingFriction=0.0005, spinningFriction=0.001, physicsClientId=c
        )
        return body

    def _create(self, mass: float, col: int, vis: int, pos, orn=(0, 0, 0, 1), sleeper: bool = True) -> int:
        """A sleeper is a plain rigid body (maximal coordinates), which Bullet can put to sleep, and is put to
        sleep while it rests (see :meth:`_rest`); the others are one-link multibodies, which never sleep."""
        body = p.createMultiBody(mass, col, vis, pos, orn, useMaximalCoordinates=sleeper, physicsClientId=self.client)
        if sleeper:
            self.sleepers.append(body)
        return body

    def add(self, obj: Obj) -> Obj:
        self.objects[obj.name] = obj
        return obj

    def block(self, name: str, pos, size: float, rgba, mass: float = 0.1, role: str = "other", yaw: float = 0.0) -> Obj:
        h = size / 2
        body = self._body(
            [([h, h, h], [0, 0, 0])],
            mass,
            [pos[0], pos[1], TABLE_Z + h + 0.0005],
            rgba,
            p.getQuaternionFromEuler([0, 0, yaw]),
            sleeper=_sleeps(role),
        )
        return self.add(Obj(body, name, "block", size, role, size))

    def box(
        self, name: str, pos, size: tuple[float, float, float], rgba, mass: float = 0.3, role: str = "other"
    ) -> Obj:
        body = self._body(
            [([s / 2 for s in size], [0, 0, 0])],
            mass,
            [pos[0], pos[1], TABLE_Z + size[2] / 2 + 0.0005],
            rgba,
            sleeper=_sleeps(role),
        )
        return self.add(Obj(body, name, "box", max(size), role, size[2]))

    def fruit(self, name: str, pos, radius: float, rgba, mass: float = 0.08, role: str = "other") -> Obj:
        c = self.client
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba, physicsClientId=c)
        body = self._create(mass, col, vis, [pos[0], pos[1], TABLE_Z + radius + 0.0005], sleeper=_sleeps(role))
        p.changeDynamics(
            body, -1, lateralFriction=0.9, rollingFriction=0.002, spinningFriction=0.002, physicsClientId=c
        )
        return self.add(Obj(body, name, "fruit", 2 * radius, role, 2 * radius))

    def bottle(
        self, name: str, pos, radius: float, height: float, rgba, mass: float = 0.25, role: str = "other"
    ) -> Obj:
        c = self.client
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=rgba, physicsClientId=c)
        body = self._create(mass, col, vis, [pos[0], pos[1], TABLE_Z + height / 2 + 0.0005], sleeper=_sleeps(role))
        p.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=c)
        return self.add(Obj(body, name, "bottle", 2 * radius, role, height))

    def open_box(
        self,
        name: str,
        pos,
        inner: float,
        height: float,
        wall: float,
        rgba,
        mass: float,
        kind: str,
        role: str = "other",
    ) -> Obj:
        """A container open at the top (cup or bin): a floor and four walls in one rigid body."""
        hi, hw, hh = inner / 2, wall / 2, height / 2
        shapes = [
            ([hi + wall, hi + wall, hw], [0, 0, -hh + hw]),
            ([hw, hi + wall, hh], [hi + hw, 0, 0]),
            ([hw, hi + wall, hh], [-hi - hw, 0, 0]),
            ([hi, hw, hh], [0, hi + hw, 0]),
            ([hi, hw, hh], [0, -hi - hw, 0]),
        ]
        body = self._body(
            shapes, mass, [pos[0], pos[1], TABLE_Z + hh + 0.0005], rgba, friction=0.9, sleeper=_sleeps(role)
        )
        return self.add(Obj(body, name, kind, inner + 2 * wall, role, height))

    def sphere(self, pos, radius: float, rgba) -> int:
        c = self.client
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba, physicsClientId=c)
        body = self._create(0.004, col, vis, pos)
        # beads roll a little and stop (rolling friction), as on a real table top, instead of rolling on forever
        p.changeDynamics(
            body,
            -1,
            lateralFriction=0.4,
            restitution=0.2,
            rollingFriction=0.001,
            spinningFriction=0.001,
            physicsClientId=c,
        )
        self.spheres.append(body)
        return body

    def _rest(self) -> None:
        """Objects at rest for two looks in a row go to sleep, as Bullet's own
        deactivation would do (which pybullet leaves off): a sleeping body costs the solver nothing, and
        Bullet wakes its whole island the moment anything awake touches it (a pile sleeps only when all of
        it rests). The object in the gripper never sleeps."""
        c = self.client
        held = self.objects[self.held].body if self.held else None
        for body in self.sleepers:
            if body == held:
                self.resting[body] = 0
                continue
            lin, ang = p.getBaseVelocity(body, physicsClientId=c)
            if lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2 < 0.02**2 and ang[0] ** 2 + ang[1] ** 2 + ang[2] ** 2 < 1.0:
                self.resting[body] = self.resting.get(body, 0) + 1
                if self.resting[body] >= 2:
                    p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=c)
            else:
                self.resting[body] = 0

    def hand(self, pos) -> Obj:
        """The body that stands for a human hand: skin coloured, moved by a force-limited constraint."""
        # a multibody that never sleeps: its constraint moves it
        body = self._body(
            [([0.045, 0.03, 0.02], [0, 0, 0])], 0.6, pos, [0.87, 0.67, 0.53, 1.0], friction=1.2, sleeper=False
        )
        obj = self.add(Obj(body, "hand", "hand", 0.09, "hand", 0.04))
        self.hand_mover = p.createConstraint(
            body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos, physicsClientId=self.client
        )
        return obj

    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(self.objects[name].body, physicsClientId=self.client)
        return np.array(pos), np.array(orn)

    def tilt(self, name: str) -> float:
        """Angle (degrees) between the object's up axis and the world's."""
        _, orn = self.pose(name)
        m = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return float(np.degrees(np.arccos(np.clip(m[2, 2], -1, 1))))

    # ---- robot ----------------------------------------------------------------------------
    def ee_pos(self) -> np.ndarray:
        return np.array(p.getLinkState(self.robot, EE_LINK, physicsClientId=self.client)[4])

    def opening(self) -> float:
        return float(sum(p.getJointState(self.robot, j, physicsClientId=self.client)[0] for j in FINGERS))

    def joint_speed(self) -> float:
        return float(
            np.linalg.norm([p.getJointState(self.robot, j, physicsClientId=self.client)[1] for j in ARM_JOINTS])
        )

    def step(self) -> None:
        c = self.client
        # the arm's controller solves IK at 60 Hz (every IK_EVERY steps); the motors hold the last targets
        if self.steps - self._ik_step >= IK_EVERY:
            q = p.calculateInverseKinematics(
                self.robot,
                EE_LINK,
                self.target.tolist(),
                self.orientation,
                restPoses=REST + [0, 0, 0.04, 0.04, 0],
                maxNumIterations=30,
                residualThreshold=1e-4,
                physicsClientId=c,
            )
            p.setJointMotorControlArray(
                self.robot,
                ARM_JOINTS,
                p.POSITION_CONTROL,
                targetPositions=q[:7],
                forces=[240] * 7,
                positionGains=[0.05] * 7,
                physicsClientId=c,
            )
            self._ik_step = self.steps
        if self.finger_target != self._finger_set:
            p.setJointMotorControlArray(
                self.robot,
                list(FINGERS),
                p.POSITION_CONTROL,
                targetPositions=[self.finger_target] * 2,
                forces=[40, 40],
                physicsClientId=c,
            )
            self._finger_set = self.finger_target
        p.stepSimulation(physicsClientId=c)
        self.t += DT
        self.steps += 1
        if self.sleepers and self.steps % REST_CHECK == 0:
            self._rest()
        for hook in self.hooks:
            hook(self)

    def wait(self, seconds: float) -> None:
        for _ in range(int(round(seconds / DT))):
            self.step()

    def move(self, goal, speed: float = 0.25, orientation=None, settle: float = 0.15, timeout: float = 6.0) -> None:
        """Move the gripper target in a straight line at ``speed`` m/s, then let the arm settle."""
        goal = np.asarray(goal, dtype=float)
        start = self.target.copy()
        start_orn = np.array(self.orientation)
        end_orn = np.array(orientation if orientation is not None else self.orientation)
        n = max(1, int(np.linalg.norm(goal - start) / speed / DT))
        for i in range(1, n + 1):
            a = i / n
            self.target = start + (goal - start) * a
            if orientation is not None:
                self.orientation = tuple(p.getQuaternionSlerp(start_orn.tolist(), end_orn.tolist(), a))
            self.step()
        deadline = self.t + timeout
        settled = self.t + settle
        while self.t < settled or (np.linalg.norm(self.ee_pos() - goal) > 0.01 and self.t < deadline):
            self.step()

    def gripper(self, opening: float, seconds: float = 0.5) -> None:
        self.finger_target = opening / 2
        self.wait(seconds)

    def attach(self, name: str) -> None:
        """Hold the object rigidly in the closed fingers (contact stays physical; the constraint keeps it steady)."""
        body = self.objects[name].body
        c = self.client
        ee = p.getLinkState(self.robot, EE_LINK, physicsClientId=c)
        obj_pos, obj_orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        # the constraint holds the grasp point (between the fingertips) fixed in the object's frame;
        # turning the object's frame about the fingers' axis pivots it between them (pouring)
        inv_pos, inv_orn = p.invertTransform(obj_pos, obj_orn)
        self.pivot_pos, self.pivot_orn = p.multiplyTransforms(inv_pos, inv_orn, ee[4], ee[5])
        self.grasp = p.createConstraint(
            self.robot,
            EE_LINK,
            body,
            -1,
            p.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            self.pivot_pos,
            [0, 0, 0, 1],
            self.pivot_orn,
            physicsClientId=c,
        )
        p.changeConstraint(self.grasp, maxForce=60, physicsClientId=c)
        self.held = name

    def pivot(self, angle: float) -> None:
        """Turn the held object by ``angle`` (rad) about the fingers' closing axis."""
        turn = p.getQuaternionFromEuler([0, -angle, 0])
        orn = p.multiplyTransforms([0, 0, 0], self.pivot_orn, [0, 0, 0], turn)[1]
        p.changeConstraint(
            self.grasp,
            jointChildPivot=self.pivot_pos,
            jointChildFrameOrientation=orn,
            maxForce=60,
            physicsClientId=self.client,
        )

    def detach(self) -> None:
        if self.grasp is not None:
            p.removeConstraint(self.grasp, physicsClientId=self.client)
        self.grasp, self.held = None, None

    def finger_force(self) -> float:
        """Sum of the normal forces of the fingers' contacts (N)."""
        total = 0.0
        for link in FINGERS:
            for cp in p.getContactPoints(bodyA=self.robot, linkIndexA=link, physicsClientId=self.client):
                total += cp[9]
        return float(total)

    def laser(self) -> float:
        """Distance (m) from the gripper down to whatever is below it (0.5 m when nothing)."""
        start = self.ee_pos() - np.array([0, 0, 0.01])
        end = start - np.array([0, 0, 0.5])
        hit = p.rayTest(start.tolist(), end.tolist(), physicsClientId=self.client)[0]
        return 0.5 if hit[0] < 0 else float(hit[2] * 0.5)

    def move_hand(self, goal, speed: float = 0.35) -> None:
        """Move the hand body along a straight line (it pushes and carries what it holds)."""
        hand = self.objects["hand"].body
        c = self.client
        start = np.array(p.getBasePositionAndOrientation(hand, physicsClientId=c)[0])
        goal = np.asarray(goal, dtype=float)
        n = max(1, int(np.linalg.norm(goal - start) / speed / DT))
        for i in range(1, n + 1):
            p.changeConstraint(
                self.hand_mover, (start + (goal - start) * i / n).tolist(), maxForce=80, physicsClientId=c
            )
            self.step()
