"""The robot's sensors, each on its own clock with jitter: a head camera (RGB + segmentation), a scene
interpreter's symbols, the gripper (opening, force, laser), and 16 kHz audio synthesised from the
simulation (impacts from contact events, ego-noise from joint velocities, background noise)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any

import numpy as np
import pybullet as p

from scipy.signal import fftconvolve

from .interpreter import InterpreterNoise, depth_noise
from .world import DT, TABLE_Z, World

# What the audio is made of, with where each figure comes from. "measured" figures are taken from the
# sources named; "assumed" ones are this simulator's choices (no measurement of this set-up exists), set so
# that the orders of magnitude between the sources agree with the robot-audition literature cited.
ACOUSTICS = {
    # the room: a quiet lab. Assumed: 40 dB SPL, the background level of a quiet office or laboratory (room
    # noise criteria NC-35..40, ANSI/ASA S12.2), pink (-3 dB/octave) as ventilation noise roughly is
    "room_db": 40.0,
    "hum_db": 25.0,
    "self_noise_db": 28.0,  # assumed: an electret capsule's self-noise, 25-30 dB(A) in data sheets
    # ego-noise: the joints' motors and gears. Its level and spectrum follow the joint velocities, the
    # motor-state dependence ego-noise suppression builds on (Ince, Nakadai et al., "Ego noise suppression of a
    # robot using template subtraction", IROS 2009: noise templates indexed by joint state; McMahan &
    # Kuchenbecker, "Spectral subtraction of robot motion noise ...", 2014: ego-vibration spectra by joint
    # velocity on a PR2), and it is louder at the robot's own microphone than the sounds of interest (Schmidt,
    # Brendel, Haubner & Kellermann, EURASIP J. Audio Speech Music Process. 2020:11). Assumed: 58 dB SPL at the
    # torso microphone at 1 rad/s joint-speed norm, +20 dB per decade of speed; 30 % of it a gear whine
    # whose pitch rises with speed, the rest broadband gear/motor noise below 3 kHz
    "ego_db": 58.0,
    "ego_ref_speed": 1.0,
    "ego_min_speed": 0.02,
    "whine_hz": (150.0, 250.0),
    "whine_share": 0.3,
    "grip_db": 50.0,
    "grip_hz": 1300.0,
    "grip_min_speed": 0.01,  # assumed: the gripper motor while fingers move
    # impacts: modal synthesis (van den Doel & Pai, "The sounds of physical shapes", Presence 1998; material
    # heard from the decay, Klatzky, Pai & Krotkov, Presence 9(4) 2000). Assumed: 75 dB SPL peak at 1 m for
    # an impulse of 0.1 N s (a 100 g block landing at 1 m/s), +20 dB per decade of impulse, 1/r to the mic
    "impact_db": 75.0,
    "impact_ref_ns": 0.1,
    "click_share": 0.5,
    "drop_audible_db": 55.0,  # an annotator marks a drop 15 dB above the room (assumed)
    # scraping and rolling: friction noise driven by the contact's speed and force through a band of the
    # object's response (van den Doel, Kry & Pai, "FoleyAutomatic", SIGGRAPH 2001). Assumed: 48 dB SPL at
    # 0.1 m/s and 1 N, +20 dB per decade of speed, +10 per decade of force; rolling beads 10 dB below
    "scrape_db": 48.0,
    "rolling_below_db": 10.0,
    # the room's reverberation on impact sounds: an exponentially decaying noise tail. Assumed: reverberation
    # times of 0.3-0.6 s, usual for offices and labs (ISO 3382-2 measures them; DIN 18041 asks for about
    # 0.5 s in rooms of this size), the tail 6 dB below the direct sound (the microphone is ~0.7 m away)
    "rt60_s": (0.3, 0.6),
    "reverb_db": -6.0,
    # rooms, robots and days differ: per episode, the room noise and the ego-noise vary by this many dB (assumed)
    "room_spread_db": 5.0,
    "ego_spread_db": 3.0,
}
# modes per material: (lowest mode in Hz for a 5 cm object, loss factor eta, partial ratios). A mode at f rings
# as exp(-pi f eta t). Loss factors (measured): glass 0.006, ceramic 0.04, wood 0.1, rubber 1.0 as collected
# for modal synthesis from the vibration-engineering literature (D. James, "Modal sound explorer",
# dougjam.github.io/demos/modal-sound-explorer, refs. [8, 9] there); plastics 0.03, within 0.02-0.04 reported
# for acrylic glass (Cremer, Heckl & Petersson, "Structure-Borne Sound", loss-factor table); cardboard taken as
# wood. The frequencies are assumed (small hollow and solid objects of this size ring at 0.4-3 kHz).
MATERIALS = {
    "block": (1400.0, 0.03, (1.0, 2.32, 4.1)),  # plastic toy block
    "box": (650.0, 0.1, (1.0, 1.9, 3.3)),  # cardboard box
    "fruit": (420.0, 0.03, (1.0, 2.7)),  # plastic fruit (the thesis' grapes)
    "bottle": (900.0, 0.03, (1.0, 2.1, 3.9, 5.2)),  # plastic bottle
    "sphere": (3200.0, 0.006, (1.0, 2.6)),  # glass beads
    "container": (520.0, 0.03, (1.0, 1.6, 2.9)),  # plastic bin
    "cup": (1100.0, 0.04, (1.0, 2.2, 3.6)),  # ceramic cup
    "hand": (180.0, 1.0, (1.0,)),  # a hand: rubber-like
    "table": (260.0, 0.1, (1.0, 2.4)),  # wooden table top
}
MIC_AT = np.array([0.0, 0.0, TABLE_Z + 0.15])  # on the robot's torso, above its base
SCRAPE_EVERY = 4  # physics steps between looks for sliding objects (60 Hz)
SCRAPE_DT = SCRAPE_EVERY / 240.0
PINK_B = (0.049922035, -0.095993537, 0.050612699, -0.004408786)  # J. O. Smith's pinking filter (-3 dB/octave)
PINK_A = (1.0, -2.494956002, 2.017265875, -0.522189400)


def _noise_gain(b, a) -> float:
    """RMS of a filter's output for unit white noise (from its impulse response)."""
    from scipy.signal import lfilter

    impulse = np.zeros(8192)
    impulse[0] = 1.0
    return float(np.sqrt(np.sum(lfilter(b, a, impulse) ** 2)))


SETTLE_S = 0.6  # no impact sounds while the task lays out its scene
_PAIR_FORCE = itemgetter(1, 2, 9)  # of a contact point: body A, body B, normal force (N)


@dataclass
class Clock:
    """Samples at a nominal rate with per-sample jitter and a start offset, like a real sensor driver."""

    rate: float
    rng: np.random.Generator
    jitter: float = 0.08
    next: float = 0.0

    def __post_init__(self) -> None:
        self.next = float(self.rng.uniform(0, 1.0 / self.rate))

    def due(self, t: float) -> bool:
        if t + 1e-9 < self.next:
            return False
        self.next += (1.0 / self.rate) * (1.0 + self.rng.uniform(-self.jitter, self.jitter))
        return True


# Where the camera stands (eye and the point it looks at, m, each jittered per episode by +-3 / +-2 cm) and what
# is added to its field of view (drawn from 50-56 deg). "head": sim v7's, off to the robot's left (y = +0.2 m):
# it frames y from about -0.3 to +0.3 m at the table's centre line, so an object slid 15-24 cm sideways (LOC) to
# |y| > 0.3 m leaves the 128 px view or ends at its side. "workspace": centred and higher, framing the table's
# surface the tasks use (x 0.36-0.70 m, y +-0.34 m) for every draw of the jitter (12 cm above its near corners
# can leave the frame by a few pixels) — objects are ~20 % smaller in it (a 4.4 cm fruit at the centre: 6.3 px
# instead of 7.7 at 128 px), the price of the wider view.
CAMERAS = {
    "head": {"eye": (0.98, 0.2, 1.08), "look": (0.47, 0.0, TABLE_Z + 0.04), "fov": 0.0},
    "workspace": {"eye": (0.98, 0.0, 1.5), "look": (0.53, 0.0, TABLE_Z), "fov": -6.0},
}


def _pose(placement: str, r: np.random.Generator, jitter: float = 1.0) -> tuple[np.ndarray, Any, Any]:
    """A camera at ``placement`` (CAMERAS), as mounted: its eye, view and projection, with the mount's jitter
    (``jitter`` times +-3 cm of the eye, +-2 cm of the aim)."""
    if placement not in CAMERAS:
        raise ValueError(f"unknown camera {placement!r}; choose from {', '.join(CAMERAS)}")
    place = CAMERAS[placement]
    eye = np.array(place["eye"]) + r.uniform(-0.03, 0.03, 3) * jitter
    look = np.array(place["look"]) + r.uniform(-0.02, 0.02, 3) * jitter
    view = p.computeViewMatrix(eye.tolist(), look.tolist(), [0, 0, 1])
    return eye, view, p.computeProjectionMatrixFOV(float(r.uniform(50, 56)) + place["fov"], 1.0, 0.1, 3.0)


@dataclass
class Recorder:
    world: World
    rng: np.random.Generator
    image_size: int = 224
    camera_hz: float = 10.0
    symbol_hz: float = 10.0
    gripper_hz: float = 50.0
    miss_rate: float = 0.03
    position_noise: float = 0.004
    interpreter: InterpreterNoise | None = None  # None: the interpreter of sim version <= 5 ("perfect")
    placement: str = "head"  # where the camera stands (CAMERAS)
    camera_jitter: float = 1.0  # the mount's jitter, a multiple of standard's (the difficulty level's)
    # the perfect interpreter's misses and pose noise; None: the run's own rng, as in sim v7, so that what the
    # camera sees (how many objects are detected) shifts the draws of the rest of the run (the tasks', the audio's)
    perception_rng: np.random.Generator | None = None
    noise_rng: np.random.Generator | None = None  # the interpreter's own draws (the other streams stay the same)
    # further cameras, (placement, image size), that take frames at this camera's instants (a synchronised rig) and
    # detect nothing; their poses draw from extra_rng, so the run (physics, symbols, audio, gripper) is the same
    # with or without them
    extra_cameras: tuple[tuple[str, int], ...] = ()
    extra_rng: np.random.Generator | None = None
    extra_frames: dict[str, list[np.ndarray]] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)
    frame_times: list[float] = field(default_factory=list)
    symbols: list[dict] = field(default_factory=list)
    symbol_times: list[float] = field(default_factory=list)
    gripper: list[list[float]] = field(default_factory=list)
    gripper_times: list[float] = field(default_factory=list)
    speed: list[tuple[float, float]] = field(default_factory=list)
    impacts: list[tuple[float, float, str, float, bool]] = field(default_factory=list)
    impact_at: list[list[float]] = field(default_factory=list)  # where each impact happened (m)
    scrapes: list[tuple[float, float, float, bool]] = field(default_factory=list)  # t, speed, force, rolling

    def __post_init__(self) -> None:
        r = self.rng
        self.camera = Clock(self.camera_hz, r, 0.05)
        self.symbol_clock = Clock(self.symbol_hz, r, 0.1)
        self.gripper_clock = Clock(self.gripper_hz, r, 0.05)
        self.speed_clock = Clock(200.0, r, 0.0)
        # a camera facing the robot across the table, above it, as a head camera sees its workspace; every
        # placement takes the same draws here (what it then sees, see perception_rng: the same scenes, not runs)
        self.eye, self.view, self.proj = _pose(self.placement, r, self.camera_jitter)
        self.light = {
            "lightDirection": (r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(1.5, 3.0)),
            "lightColor": r.uniform(0.85, 1.0, 3).tolist(),
            "lightAmbientCoeff": float(r.uniform(0.4, 0.7)),
            "lightDiffuseCoeff": float(r.uniform(0.4, 0.7)),
            "lightSpecularCoeff": float(r.uniform(0.1, 0.4)),
        }
        self.extra: list[tuple[str, int, Any, Any]] = []
        if self.extra_cameras and self.extra_rng is None:
            raise ValueError("further cameras need their own extra_rng")
        for placement, size in self.extra_cameras:
            if placement == self.placement or placement in self.extra_frames:
                raise ValueError(f"camera {placement!r} is placed twice")
            _, view, proj = _pose(placement, self.extra_rng)
            self.extra.append((placement, int(size), view, proj))
            self.extra_frames[placement] = []
        self.seg: np.ndarray | None = None
        self.first_pos: dict[str, np.ndarray] = {}
        self.last_pos: dict[str, np.ndarray] = {}
        self.contacts: dict[tuple[int, int], float] = {}
        self.names = {}
        self.t0 = self.world.t
        self.pending: list[tuple[float, dict, list]] = []  # detections made, not yet delivered (latency)
        self.delivered: tuple[dict, list] = ({}, [])
        self.seen_first: dict[str, np.ndarray] = {}
        self.seen_last: dict[str, np.ndarray] = {}
        if self.interpreter is not None and self.noise_rng is None:
            raise ValueError("a noisy interpreter needs its own noise_rng")

    def __call__(self, w: World) -> None:
        t = w.t - self.t0
        if self.speed_clock.due(t):
            self.speed.append((t, w.joint_speed()))
        self._impacts(w, t)
        if w.steps % SCRAPE_EVERY == 0 and t >= SETTLE_S:
            self._scrapes(w, t)
        if self.gripper_clock.due(t):
            self.gripper_times.append(t)
            self.gripper.append([w.opening(), w.finger_force(), w.laser()])
        if self.camera.due(t):
            self._render(w, t)
        if self.symbol_clock.due(t):
            self._symbols(w, t)

    # ---- camera ---------------------------------------------------------------------------
    def _shot(self, w: World, size: int, view: Any, proj: Any) -> tuple[np.ndarray, np.ndarray]:
        """One frame (size x size RGB) of the camera at ``view``, ``proj`` in this scene's light, and its segmentation."""
        _, _, rgb, _, seg = p.getCameraImage(
            size, size, view, proj, renderer=p.ER_TINY_RENDERER, shadow=1, physicsClientId=w.client, **self.light
        )
        return np.asarray(rgb, dtype=np.uint8).reshape(size, size, 4)[:, :, :3].copy(), np.asarray(seg).reshape(
            size, size
        )

    def _render(self, w: World, t: float) -> None:
        frame, self.seg = self._shot(w, self.image_size, self.view, self.proj)
        self.frames.append(frame)
        self.frame_times.append(t)
        for placement, size, view, proj in self.extra:
            self.extra_frames[placement].append(self._shot(w, size, view, proj)[0])

    # ---- scene interpreter ----------------------------------------------------------------
    def _pixel(self, pos: np.ndarray) -> tuple[int, int] | None:
        """Where a world point appears in the camera image (None when behind the camera)."""
        view = np.array(self.view).reshape(4, 4).T
        proj = np.array(self.proj).reshape(4, 4).T
        clip = proj @ view @ np.array([*pos, 1.0])
        if clip[3] <= 0:
            return None
        ndc = clip[:3] / clip[3]
        s = self.image_size
        return int((1 - ndc[1]) / 2 * s), int((ndc[0] + 1) / 2 * s)

    def _symbols(self, w: World, t: float) -> None:
        seg = self.seg
        seen_rng = self.rng if self.perception_rng is None else self.perception_rng
        # an object counts as seen with enough pixels for this image size
        enough = max(1, int(round(6 * (self.image_size / 224) ** 2)))
        background = {-1, 0, w.table}
        poses = {name: w.pose(name)[0] for name in w.objects}  # once per update: the on-relations reuse them
        objects = {}
        for name, obj in w.objects.items():
            if obj.kind == "hand":
                continue
            pos = poses[name]
            in_scene = abs(pos[1]) < 0.45 and 0.1 < pos[0] < 0.95 and pos[2] > TABLE_Z - 0.05
            visible = int(np.sum(seg == obj.body)) if seg is not None else 0
            exists = "no"
            if in_scene and visible >= enough:
                exists = "yes"
            elif in_scene and seg is not None:
                px = self._pixel(pos)
                if px is not None:
                    r, c = px
                    patch = seg[max(0, r - 1) : r + 2, max(0, c - 1) : c + 2]
                    if patch.size and any(int(v) not in background for v in np.unique(patch)):
                        exists = "unknown"  # something (the arm, the hand, another object) hides it
            if exists == "yes" and seen_rng.random() < self.miss_rate:
                exists = "no" if seen_rng.random() < 0.5 else "unknown"  # a missed detection
            record = {"kind": obj.kind, "role": obj.role, "exists": exists}
            if exists == "yes":
                seen = pos + seen_rng.normal(0, self.position_noise, 3)
                self.first_pos.setdefault(name, seen)
                moved = bool(np.linalg.norm((seen - self.last_pos.get(name, seen))[:2]) > 0.03)
                self.last_pos[name] = seen
                tilt = w.tilt(name) + seen_rng.normal(0, 2.0)
                record.update(
                    pos=[round(float(v), 4) for v in seen],
                    moved=moved,
                    tilt=round(float(abs(tilt)), 1),
                    displacement=round(float(np.linalg.norm((seen - self.first_pos[name])[:2])), 4),
                )
            objects[name] = record
        on = self._on(w, objects, poses)
        if self.interpreter is not None:  # the draws above happen in both modes: the audio stays the same
            objects, on = self._interpreted(w, t, poses)
        self.symbol_times.append(t)
        self.symbols.append({"phase": w.phase, "skill": w.skill, "objects": objects, "on": on})

    def _on(self, w: World, objects: dict, poses: dict) -> list:
        """The on-relations among the objects whose existence is ``yes``, from the poses the interpreter holds."""
        on = []
        for a, oa in w.objects.items():
            if objects.get(a, {}).get("exists") != "yes":
                continue
            pa = poses[a]
            for b, ob in w.objects.items():
                if a == b or objects.get(b, {}).get("exists") != "yes" or ob.kind in ("hand",):
                    continue
                pb = poses[b]
                gap = (pa[2] - oa.height / 2) - (pb[2] + ob.height / 2)
                if ob.kind in ("container", "cup"):
                    gap = (pa[2] - oa.height / 2) - (pb[2] - ob.height / 2)
                offset = float(np.linalg.norm(pa[:2] - pb[:2]))
                if -0.01 < gap < 0.02 and offset < ob.size / 2 + 0.01:
                    on.append([a, b, round(offset, 4)])
        return on

    def _footprint(self, pos: np.ndarray, size: float) -> tuple[np.ndarray, float] | None:
        """Pixels of the disc an object of this size covers in the image, and its distance from the camera."""
        view = np.array(self.view).reshape(4, 4).T
        proj = np.array(self.proj).reshape(4, 4).T
        clip = proj @ view @ np.array([*pos, 1.0])
        if clip[3] <= 0:
            return None
        s = self.image_size
        r, c = (1 - clip[1] / clip[3]) / 2 * s, (clip[0] / clip[3] + 1) / 2 * s
        radius = max(1.0, proj[1, 1] * (size / 2) / clip[3] * s / 2)
        rows, cols = np.ogrid[:s, :s]
        disc = (rows - r) ** 2 + (cols - c) ** 2 <= radius**2
        return disc, float(np.linalg.norm(pos - self.eye))

    def _interpreted(self, w: World, t: float, poses: dict) -> tuple[dict, list]:
        """The realistic interpreter: detections of this update (misses, arm occlusion, pose noise, spurious
        unknowns), delivered ``latency`` later; what is delivered now is the newest detection that is due."""
        noise, rng, seg = self.interpreter, self.noise_rng, self.seg
        arm = {w.robot}
        objects: dict[str, dict] = {}
        seen_poses: dict[str, np.ndarray] = {}
        for name, obj in w.objects.items():
            if obj.kind == "hand":
                continue
            pos = poses[name]
            in_scene = abs(pos[1]) < 0.45 and 0.1 < pos[0] < 0.95 and pos[2] > TABLE_Z - 0.05
            exists = "no"
            foot = self._footprint(pos, obj.size) if (in_scene and seg is not None) else None
            if foot is not None:
                disc, dist = foot
                inside = seg[disc]
                own = int(np.sum(inside == obj.body))
                by_arm = int(np.sum(np.isin(inside, list(arm))))
                others = int(np.sum(~np.isin(inside, [-1, 0, w.table, obj.body, *arm])))
                visible = own / max(1, own + by_arm + others)
                if visible < noise.min_visible:
                    exists = "unknown" if by_arm >= others and by_arm > 0 else "no"
                elif rng.random() < noise.miss_rate:
                    exists = "no"
                elif rng.random() < noise.spurious_unknown:
                    exists = "unknown"
                else:
                    exists = "yes"
            record: dict = {"kind": obj.kind, "role": obj.role, "exists": exists}
            if exists == "yes":
                sz = depth_noise(dist)
                seen = pos + rng.normal(0, [noise.xy_noise, noise.xy_noise, sz])
                self.seen_first.setdefault(name, seen)
                moved = bool(np.linalg.norm((seen - self.seen_last.get(name, seen))[:2]) > 0.03)
                self.seen_last[name] = seen
                tilt = w.tilt(name) + rng.normal(0, noise.tilt_noise)
                record.update(
                    pos=[round(float(v), 4) for v in seen],
                    moved=moved,
                    tilt=round(float(abs(tilt)), 1),
                    displacement=round(float(np.linalg.norm((seen - self.seen_first[name])[:2])), 4),
                )
                seen_poses[name] = seen
            objects[name] = record
        on = self._on(w, objects, {**poses, **seen_poses})
        due = t + max(0.0, noise.latency + rng.uniform(-noise.latency_jitter, noise.latency_jitter))
        self.pending.append((due, objects, on))
        ready = [i for i, (d, _, _) in enumerate(self.pending) if d <= t + 1e-9]
        if ready:
            last = ready[-1]
            self.delivered = self.pending[last][1:]
            del self.pending[: last + 1]
        objects, on = self.delivered
        if not objects:  # nothing delivered yet: the interpreter has not reported the scene
            objects = {
                n: {"kind": o.kind, "role": o.role, "exists": "unknown"}
                for n, o in w.objects.items()
                if o.kind != "hand"
            }
        return objects, on

    # ---- contacts -> impacts --------------------------------------------------------------
    def _kind(self, w: World, body: int) -> str:
        if body == w.table:
            return "table"
        if body in w.spheres:
            return "sphere"
        if body == w.robot:
            return "robot"
        if body not in self.names:
            self.names[body] = next((o.kind for o in w.objects.values() if o.body == body), "table")
        return self.names[body]

    def _impact(self, w: World, key: tuple[int, int], force: float, t: float) -> tuple:
        """One impact of the pair ``key``: (time, impulse over a 240 Hz step, material, size, robot involved)."""
        kinds = [self._kind(w, b) for b in key]
        material = next((k for k in kinds if k not in ("table", "robot")), "table")
        size = 0.05
        for o in w.objects.values():
            if o.body in key:
                size = o.size
        if material == "sphere":
            size = 0.013
        return (t, force * (1.0 / 240.0), material, size, "robot" in kinds)

    def _impacts(self, w: World, t: float) -> None:
        if t < SETTLE_S - 1.5 * DT:  # no impact is heard before SETTLE_S: only the step before it is the baseline
            return
        now: dict[tuple[int, int], float] = {}
        for a, b, force in map(_PAIR_FORCE, p.getContactPoints(physicsClientId=w.client)):
            if a < b:
                key = (a, b)
            elif b < a:
                key = (b, a)
            else:  # the arm touching itself
                continue
            now[key] = now.get(key, 0.0) + force
        for key, force in now.items():
            before = self.contacts.get(key)
            # an impact: a new contact, or a sudden jump of an existing one (a bottle tipping onto the table)
            if force < 0.5 or (before is not None and force - before < max(2.0, 2.0 * before)):
                continue
            if t < SETTLE_S:  # the scene is being laid out: objects settle onto the table unheard
                continue
            self.impacts.append(self._impact(w, key, force, t))
            where = p.getContactPoints(bodyA=key[0], bodyB=key[1], physicsClientId=w.client)
            self.impact_at.append(list(where[0][5]) if where else list(MIC_AT + [0.5, 0.0, -0.15]))
        self.contacts = now

    def _scrapes(self, w: World, t: float) -> None:
        """Objects and beads moving while they touch the table: they scrape (or roll) and are heard."""
        for body, rolling in [
            *((o.body, o.kind == "fruit") for o in w.objects.values() if o.kind != "hand"),
            *((b, True) for b in w.spheres),
        ]:
            force = self.contacts.get((min(body, w.table), max(body, w.table)), 0.0)
            if force < 0.05:
                continue
            lin = p.getBaseVelocity(body, physicsClientId=w.client)[0]
            speed = math.hypot(lin[0], lin[1])
            if speed > 0.02:
                self.scrapes.append((t, speed, force, rolling))


class Microphone:
    """The robot's microphone (on its torso, as the thesis' Baxter's, §5.1.1), rendered chunk by chunk from what
    the simulation did so far: ``chunk(rec, until)`` gives the samples up to ``until`` (s). ``synthesise_audio``
    renders a whole episode in one chunk; the live source renders it in small ones (impact tails carried over).

    Sources, levels and spectra (the figures and where they come from are in :data:`ACOUSTICS`):
    room noise (pink, mains hum, the microphone's self-noise); ego-noise of the arm's joints (broadband gear and
    motor noise plus a whine whose pitch follows the joint speed, level rising 20 dB per decade of speed) and of
    the gripper's motor while the fingers move; impacts as modal sounds (a broadband contact click, then modes
    that decay at the material's loss factor, loudness from the impulse, 1/r from the microphone); scraping and
    rolling (band-passed friction noise while an object slides or a bead rolls on the table, its level from the
    sliding speed and the normal force); a spill is the beads' own impacts and rolling.
    """

    def __init__(self, rate: int, rng: np.random.Generator):
        from scipy.signal import butter

        self.rate, self.rng = rate, rng
        self.done = 0  # samples emitted
        self.ahead = np.zeros(0)  # impact sound from sample `done` on
        self.impacts = 0
        self.hum = 50 + rng.uniform(-0.5, 0.5)
        self.whine = rng.uniform(0.8, 1.25)  # this robot's gear whine, relative to the nominal pitch
        self.phase = 0.0
        self.grip_phase = 0.0
        nyq = rate / 2
        self.pink = (np.array(PINK_B), np.array(PINK_A), np.zeros(3))
        self.gear = (*butter(1, min(3000.0, nyq * 0.9) / nyq), np.zeros(1))
        self.scrape = (*butter(2, [400.0 / nyq, min(4000.0, nyq * 0.9) / nyq], btype="band"), np.zeros(4))
        self.gains = {name: _noise_gain(*getattr(self, name)[:2]) for name in ("pink", "gear", "scrape")}
        a = ACOUSTICS
        self.room_db = a["room_db"] + rng.uniform(-a["room_spread_db"], a["room_spread_db"])
        self.ego_db = a["ego_db"] + rng.uniform(-a["ego_spread_db"], a["ego_spread_db"])
        rt60 = rng.uniform(*a["rt60_s"])
        tail = np.arange(int(rt60 * rate)) / rate
        self.reverb = rng.normal(0, 1, len(tail)) * np.exp(-6.91 * tail / rt60)  # -60 dB at rt60
        self.reverb *= 10 ** (a["reverb_db"] / 20) / math.sqrt(np.sum(self.reverb**2))

    def _filtered(self, name: str, x: np.ndarray) -> np.ndarray:
        """``x`` through one of the microphone's filters, its state carried to the next chunk."""
        from scipy.signal import lfilter

        b, a, zi = getattr(self, name)
        y, zi = lfilter(b, a, x, zi=zi)
        setattr(self, name, (b, a, zi))
        return y

    def chunk(self, rec: "Recorder", until: float) -> tuple[np.ndarray, float] | None:
        rate, rng = self.rate, self.rng
        end = int(until * rate)
        m = end - self.done
        if m <= 0:
            return None
        t = (self.done + np.arange(m)) / rate
        a = ACOUSTICS
        # the room: pink noise, mains hum, the microphone's own noise
        audio = self._filtered("pink", rng.normal(0, 1, m)) * (rms(self.room_db) / self.gains["pink"])
        audio += rms(a["hum_db"]) * math.sqrt(2) * np.sin(2 * np.pi * self.hum * t)
        audio += rng.normal(0, rms(a["self_noise_db"]), m)
        # ego-noise of the arm: level and whine pitch follow the joint speed
        if rec.speed:
            st, sv = np.array(rec.speed).T
            speed = np.clip(np.interp(t, st, sv), 0, None)
            gain = rms(self.ego_db) * np.clip(speed / a["ego_ref_speed"], 0, 3.0)  # +20 dB per decade of speed
            gain[speed < a["ego_min_speed"]] = 0.0
            broadband = self._filtered("gear", rng.normal(0, 1, m)) / self.gains["gear"]
            f0 = self.whine * (a["whine_hz"][0] + a["whine_hz"][1] * speed)
            phase = self.phase + 2 * np.pi * np.cumsum(f0) / rate
            self.phase = float(phase[-1] % (2 * np.pi))
            whine = sum(np.sin(k * phase) / k for k in (1, 2, 3)) / 1.2
            share = a["whine_share"]
            audio += gain * (math.sqrt(1 - share) * broadband + math.sqrt(share) * math.sqrt(2) * whine)
        # the gripper's motor while the fingers move
        if len(rec.gripper_times) > 1:
            gt = np.array(rec.gripper_times)
            opening = np.array(rec.gripper)[:, 0]
            finger_speed = np.abs(np.gradient(opening, gt))
            moving = np.interp(t, gt, (finger_speed > a["grip_min_speed"]).astype(float)) > 0.5
            if moving.any():
                phase = self.grip_phase + 2 * np.pi * np.cumsum(np.full(m, a["grip_hz"] * self.whine)) / rate
                self.grip_phase = float(phase[-1] % (2 * np.pi))
                tone = math.sqrt(2) * (0.8 * np.sin(phase) + 0.4 * np.sin(2 * phase)) / math.hypot(0.8, 0.4)
                audio += moving * rms(a["grip_db"]) * (0.6 * tone + 0.8 * rng.normal(0, 1, m))
        # scraping and rolling: friction noise while something slides on the table
        if rec.scrapes:
            env = np.zeros(m)
            for when, speed, force, rolling in rec.scrapes:
                i0, i1 = int(when * rate) - self.done, int((when + SCRAPE_DT) * rate) - self.done
                if i1 <= 0 or i0 >= m:
                    continue
                db = a["scrape_db"] + 20 * math.log10(max(speed, 1e-4) / 0.1) + 10 * math.log10(max(force, 1e-3))
                env[max(0, i0) : min(m, i1)] += rms(db - (a["rolling_below_db"] if rolling else 0.0))
            audio += self._filtered("scrape", rng.normal(0, 1, m)) * env / self.gains["scrape"]
        # impacts: a contact click and the object's modes
        for k in range(self.impacts, len(rec.impacts)):
            when, impulse, material, size, robot = rec.impacts[k]
            at = rec.impact_at[k] if k < len(rec.impact_at) else None
            sound, _ = impact_sound(impulse, material, size, at, rate, rng)
            if sound is None:
                continue
            sound = np.concatenate([sound, np.zeros(len(self.reverb) - 1)]) + fftconvolve(sound, self.reverb)
            i = max(0, int(when * rate) - self.done)
            if len(self.ahead) < i + len(sound):
                self.ahead = np.pad(self.ahead, (0, i + len(sound) - len(self.ahead)))
            self.ahead[i : i + len(sound)] += sound
        self.impacts = len(rec.impacts)
        if len(self.ahead):
            k = min(m, len(self.ahead))
            audio[:k] += self.ahead[:k]
            self.ahead = self.ahead[k:]
        start = self.done / rate
        self.done = end
        return np.clip(audio, -0.98, 0.98).astype(np.float32), start


def rms(db_spl: float) -> float:
    """The sample RMS of a sound of ``db_spl`` dB SPL at the microphone (94 dB SPL, 1 Pa, reads -6 dBFS)."""
    return 0.5 * 10 ** ((db_spl - 94.0) / 20)


def impact_level(impulse: float, at) -> float:
    """Peak level (dB SPL) at the microphone of an impact with this impulse (N s) at ``at`` (m, or None)."""
    a = ACOUSTICS
    distance = float(np.linalg.norm(np.asarray(at) - MIC_AT)) if at is not None else 1.0
    return (
        a["impact_db"] + 20 * math.log10(max(impulse, 1e-6) / a["impact_ref_ns"]) - 20 * math.log10(max(distance, 0.1))
    )


def impact_sound(
    impulse: float, material: str, size: float, at, rate: int, rng: np.random.Generator
) -> tuple[np.ndarray | None, float]:
    """A click and damped modes: mode k at f_k rings as exp(-pi f_k eta t) with the material's loss factor eta."""
    level = impact_level(impulse, at)
    if level < ACOUSTICS["room_db"] - 6:  # below the room's noise: nothing to hear
        return None, level
    base, eta, ratios = MATERIALS.get(material, MATERIALS["block"])
    f = base * (0.05 / max(size, 0.005)) ** 0.5 * rng.uniform(0.93, 1.07)
    amp = rms(level) * math.sqrt(2)
    slowest = 1.0 / (math.pi * f * eta)  # the lowest mode's decay time constant (s)
    n = int(min(0.6, 6 * slowest + 0.004) * rate)
    tt = np.arange(n) / rate
    nyq = rate / 2
    modes = [(f * r, 1.0 / r) for r in ratios if f * r < nyq * 0.95]
    sound = np.zeros(n)
    for fk, weight in modes:
        sound += weight * np.sin(2 * np.pi * fk * tt + rng.uniform(0, 2 * np.pi)) * np.exp(-math.pi * fk * eta * tt)
    click = np.zeros(n)
    k = min(n, int(0.002 * rate))
    click[:k] = rng.normal(0, 1, k) * np.exp(-tt[:k] / 0.0005)
    sound = sound / max(1.0, float(np.max(np.abs(sound)))) + ACOUSTICS["click_share"] * click
    return amp * sound, level


def synthesise_audio(
    rec: Recorder, duration: float, rate: int, rng: np.random.Generator
) -> tuple[np.ndarray, list[dict]]:
    """16 kHz mono audio and its ground-truth sound events (no-sound / drop / ego-noise), as an annotator who
    listens marks them: ego-noise while the arm or the gripper moves, drop where an object (not the gripper)
    hits something audibly, no-sound the rest (room noise, faint ticks and rolling included)."""
    mic = Microphone(rate, rng)
    out = mic.chunk(rec, duration)
    audio = out[0] if out is not None else np.zeros(0, np.float32)
    n = len(audio)
    events: list[dict] = []
    t = np.arange(n) / rate
    moving = np.zeros(n, bool)
    if rec.speed:
        st, sv = np.array(rec.speed).T
        moving |= np.interp(t, st, sv) > 0.15
    if len(rec.gripper_times) > 1:
        gt = np.array(rec.gripper_times)
        fingers = np.abs(np.gradient(np.array(rec.gripper)[:, 0], gt)) > ACOUSTICS["grip_min_speed"]
        moving |= np.interp(t, gt, fingers.astype(float)) > 0.5
    if n:
        edges = np.flatnonzero(np.diff(moving.astype(int)))
        bounds = [0, *edges + 1, n]
        for s, e in zip(bounds[:-1], bounds[1:]):
            if moving[s] and (e - s) / rate > 0.15:
                events.append({"start": round(s / rate, 4), "end": round(e / rate, 4), "class": "ego-noise"})
    for k, (when, impulse, material, size, robot) in enumerate(rec.impacts):
        at = rec.impact_at[k] if k < len(rec.impact_at) else None
        if robot or material == "table" or impact_level(impulse, at) < ACOUSTICS["drop_audible_db"]:
            continue
        base, eta, _ = MATERIALS.get(material, MATERIALS["block"])
        ring = min(0.3, max(0.06, 3.0 / (math.pi * base * eta)))
        events.append({"start": round(when, 4), "end": round(min(duration, when + ring), 4), "class": "drop"})
    events.sort(key=lambda e: (e["start"], e["class"]))
    # the rest of the time: no-sound
    quiet, covered = [], 0.0
    for e in events:
        if e["start"] - covered > 0.05:
            quiet.append({"start": round(covered, 4), "end": e["start"], "class": "no-sound"})
        covered = max(covered, e["end"])
    if duration - covered > 0.05:
        quiet.append({"start": round(covered, 4), "end": round(duration, 4), "class": "no-sound"})
    events = sorted(events + quiet, key=lambda e: (e["start"], e["class"]))
    return audio, events
