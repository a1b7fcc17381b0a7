"""`sim` source: the PyBullet tabletop running live for `fw monitor` — the model watches the robot do a task.

The episode is generated as it goes: the simulation runs in a thread and every sensor reading becomes a
message the moment the sensor takes it (camera frames, scene-interpreter symbols, gripper rows, and
audio in chunks of ``audio_chunk_s`` synthesised from the contacts and joint speeds so far). The
physics, the camera and the symbols are those of `fw data simulate --seed SEED`'s episode ``episode``
had it been of that class; the audio is synthesised chunk by chunk (the same sources of sound, its own
noise draws). The true class and onset are known when the task ends: the physics decides them.

Attempts: like `fw data simulate`, which simulates an episode again with a fresh attempt seed when the
physics gives another class than intended, the live run acts out the first attempt whose physics gives
the class asked for. Finding it takes a rehearsal before the live run starts (the simulator's own
attempts, without messages: one simulation per attempt tried); ``attempt`` names one and skips it.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from pydantic import Field, ValidationError, field_validator

from fw.framework.contract import Config
from fw.framework.dataformat import MANIFEST, read_manifest
from fw.framework.errors import DataError
from fw.framework.messages import LiveEpisode, Message

from . import Camera, recorded

CLASSES = ("safe", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA")


class LiveSimConfig(Config):
    seed: int = Field(0, ge=0, description="the seed of `fw data simulate --seed SEED` whose scene to act out")
    label: str | None = Field(
        None, description="the class to act out (default: drawn by the seed from the model's classes)"
    )
    image_size: int | None = Field(None, ge=16, le=512, description="default: the model's training set's, else 64")
    camera_hz: float | None = Field(
        None, gt=0, le=60, description="camera frames per second (default: the model's training set's, else 10)"
    )
    symbol_hz: float | None = Field(
        None,
        gt=0,
        le=60,
        description="scene interpreter records per second (default: the model's training set's, else 10)",
    )
    gripper_hz: float | None = Field(
        None, gt=0, le=500, description="gripper readings per second (default: the model's training set's, else 50)"
    )
    audio_rate: int | None = Field(
        None,
        ge=8000,
        le=48000,
        description="microphone samples per second (default: the model's training set's, else 16000)",
    )
    camera: Camera | None = Field(
        None, description="where the camera stands (default: the model's training set's, else head)"
    )
    audio_chunk_s: float = Field(0.05, gt=0, le=1.0, description="audio arrives in chunks of this length (s)")
    episode: int = Field(0, ge=0, description="the episode of `fw data simulate --seed SEED` whose scene to act out")
    attempt: int | None = Field(
        None,
        ge=0,
        lt=20,
        description="the attempt seed (default: the first attempt whose "
        "physics gives the class asked for, found by a rehearsal before the live run)",
    )
    attempts: int = Field(6, ge=1, le=20, description="attempts the rehearsal may try (fw data simulate's attempts)")

    @field_validator("label")
    @classmethod
    def _known(cls, value: str | None) -> str | None:
        if value is not None and value not in CLASSES:
            raise ValueError(f"unknown class {value!r}; choose from {', '.join(CLASSES)}")
        return value


class _Stopped(Exception):
    """The monitor stopped listening: end the simulation."""


class _Halted(Exception):
    """The monitor detected an anomaly: the arm stops where it is."""


HOLD_S = 0.5  # simulated seconds the halted arm is watched (its joint speed at the end is reported)


def LiveAudio(rate: int, rng: np.random.Generator) -> Any:
    """The microphone of the data sets (sensors.Microphone), chunk by chunk: the same sources and levels, its
    own noise draws; impact tails are carried into the next chunks."""
    from .sensors import Microphone

    return Microphone(rate, rng)


def live_recorder(*args: Any, **kwargs: Any) -> Any:
    """A recorder of the data sets (sensors.Recorder) that also hands every new reading to a queue at once."""
    from .sensors import Recorder

    class LiveRecorder(Recorder):
        def attach(self, out: "queue.Queue[Any]", stop: threading.Event, audio: LiveAudio, chunk_s: float) -> None:
            self.out, self.stop, self.audio, self.chunk_s = out, stop, audio, chunk_s
            self.sent = {"frames": 0, "symbols": 0, "gripper": 0, **{f"frames.{c}": 0 for c in self.extra_frames}}
            self.next_audio = chunk_s
            self.last_t = 0.0  # the time of the newest message sent
            self.halted = False

        def _put(self, msg: Message) -> None:
            self.last_t = max(self.last_t, msg.t)
            while True:
                if self.stop.is_set():
                    raise _Stopped
                if self.halted:  # the monitor stopped listening at its detection
                    return
                try:
                    self.out.put(msg, timeout=0.2)
                    return
                except queue.Full:
                    continue

        def __call__(self, w: Any) -> None:
            super().__call__(w)
            t = w.t - self.t0
            if t >= self.next_audio:  # first: the chunk ends at or before the readings of this step
                self.flush_audio(t)
                self.next_audio = t + self.chunk_s
            for name, times, data in (
                ("frames", self.frame_times, self.frames),
                *((f"frames.{c}", self.frame_times, f) for c, f in self.extra_frames.items()),
                ("symbols", self.symbol_times, self.symbols),
                ("gripper", self.gripper_times, self.gripper),
            ):
                while self.sent[name] < len(times):
                    i = self.sent[name]
                    item = np.asarray(data[i], dtype=np.float64) if name == "gripper" else data[i]
                    self._put(
                        Message(
                            float(times[i]),
                            name,
                            item,
                            columns=["opening", "force", "laser"] if name == "gripper" else None,
                        )
                    )
                    self.sent[name] += 1

        def flush_audio(self, t: float) -> None:
            chunk = self.audio.chunk(self, t)
            if chunk is not None:
                samples, start = chunk
                # available once its last sample is in, and never before a reading already sent (the last chunk's
                # end is rounded down to a whole sample below the last readings' time)
                available = max(start + len(samples) / self.audio.rate, self.last_t)
                self._put(Message(available, "audio", samples, rate=float(self.audio.rate), start=start))

    return LiveRecorder(*args, **kwargs)


def _defaults(hints: dict[str, Any]) -> dict[str, Any]:
    """The simulator parameters of the set the model was trained on, where it is known."""
    data = hints.get("data") or {}
    params = dict(data.get("params") or {})
    if data.get("source") == "episodes" and params.get("path"):
        root = Path(params["path"]).expanduser()
        if (root / MANIFEST).is_file():
            params = dict(read_manifest(root).get("sim", {}).get("params") or {})
        else:
            params = {}
    elif data.get("source") != "sim-tabletop":
        params = {}
    return params


class LiveSim:
    """The PyBullet tabletop run live: a task with the given seed and class, its sensor readings as they happen."""

    def __init__(self, config: LiveSimConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"image_size": 16, "attempt": 0}  # small, and no rehearsal before the first message

    def sim_config(self, hints: dict[str, Any]) -> Any:
        """The simulator's parameters for this run: the options given, else those of the model's training set."""
        from . import SimConfig

        c = self.config
        trained = _defaults(hints)
        params = {
            k: v
            for k, v in trained.items()
            if k
            in (
                "image_size",
                "camera_hz",
                "symbol_hz",
                "gripper_hz",
                "audio_rate",
                "interpreter",
                "interpreter_noise",
                "camera",
                "extra_cameras",
                "difficulty",
            )
        }
        params.update(
            {
                k: getattr(c, k)
                for k in ("image_size", "camera_hz", "symbol_hz", "gripper_hz", "audio_rate", "camera")
                if getattr(c, k) is not None
            }
        )
        params.setdefault("image_size", 64)
        if c.camera is not None and c.camera in (params.get("extra_cameras") or {}):
            raise DataError(
                f"sim source: --camera {c.camera}: the model's training set has its second camera there "
                f"(extra_cameras); leave --camera out, or name the camera it had ({trained.get('camera', 'head')})"
            )
        classes = [k for k in hints.get("classes") or CLASSES if k in CLASSES] or list(CLASSES)
        try:
            sim = SimConfig.model_validate({**params, "seed": c.seed, "classes": classes, "attempts": c.attempts})
        except ValidationError as exc:
            from fw.framework.studyfile import first_problem

            raise DataError(
                f"sim source: the training set's simulator parameters do not fit: {first_problem(exc)}"
            ) from None
        sends = recorded(sim)
        lacking = [m for m in hints.get("modalities") or () if m not in sends]
        if lacking:
            raise DataError(
                f"sim source: the model reads {', '.join(lacking)}, which the simulator does not record "
                f"here (it sends {', '.join(sorted(sends))}); a second camera's frames come from a model "
                "trained on a simulated set with extra_cameras"
            )
        return sim

    def rehearse(self, config: Any, intent: str) -> tuple[int, list[str], tuple[str, float | None]]:
        """The attempt `fw data simulate` keeps for this episode and class, the outcomes of those it tried, and the kept
        attempt's class and onset (the live run acts out the same physics)."""
        from . import simulate_episode

        episode, info = simulate_episode(config, self.config.episode, intent)
        return info["attempts"] - 1, list(info["outcomes"]), (episode.label, episode.onset)

    def open(self, hints: dict[str, Any]) -> LiveEpisode:
        from . import LEVELS, recorder_options
        from .tasks import SAFE_TASKS, TASK_OF, TASKS, near_miss
        from .world import DT, World

        c = self.config
        sim = self.sim_config(hints)
        image_size, camera_hz, symbol_hz, gripper_hz = sim.image_size, sim.camera_hz, sim.symbol_hz, sim.gripper_hz
        rate = sim.audio_rate
        classes = sim.classes
        if c.label is not None and c.label not in classes:
            raise DataError(
                f"sim source: --label {c.label} is not a class of the model's training set ({', '.join(classes)}): "
                "the simulator plays the classes the model knows; choose one of them"
            )
        intent = c.label or classes[int(np.random.default_rng([c.seed, 7]).integers(len(classes)))]
        # a short queue: the simulation never runs more than a few readings ahead of the monitor, so a halt at a
        # detection takes effect within a tick or so of it
        out: queue.Queue[Any] = queue.Queue(maxsize=16)
        stop = threading.Event()
        halt_asked, halt_done = threading.Event(), threading.Event()
        halt_info: dict[str, Any] = {}
        name = f"sim-seed{c.seed}" + (f"-ep{c.episode}" if c.episode else "") + f"-{intent}"
        live = LiveEpisode(
            name, iter(()), meta={"source": "sim", "intended": intent, "seed": c.seed, "episode": c.episode}
        )

        if c.attempt is None:  # before the live run's clock starts
            attempt, tried, truth = self.rehearse(sim, intent)
            live.meta["rehearsed"] = tried  # the outcomes of the attempts simulated before the live run
            live.meta["rehearsed_truth"] = {"label": truth[0], "onset": truth[1]}
        else:
            attempt = c.attempt
        live.meta["attempt"] = attempt
        index = c.episode

        def produce() -> None:
            world = None
            try:
                rng = np.random.default_rng([c.seed, index, attempt])
                task = TASK_OF.get(intent) or SAFE_TASKS[int(rng.integers(len(SAFE_TASKS)))]
                world = World.create(rng, LEVELS[sim.difficulty])
                rec = live_recorder(
                    world, rng, image_size, camera_hz, symbol_hz, gripper_hz, **recorder_options(sim, index, attempt)
                )
                rec.attach(
                    out, stop, LiveAudio(rate, np.random.default_rng([c.seed, index, attempt, 1])), c.audio_chunk_s
                )
                world.hooks.append(rec)

                def halt_hook(w: Any) -> None:
                    if halt_asked.is_set():
                        raise _Halted

                world.hooks.append(halt_hook)
                try:
                    world.wait(0.3)
                    nudge = near_miss(world, np.random.default_rng([c.seed, index, attempt, 37]), intent)
                    outcome = TASKS[task](world, rng, intent)
                    if nudge is not None:
                        outcome = nudge.within_tolerance(world, outcome)
                    world.wait(0.3)
                except _Halted:  # the arm holds where its gripper is; the task is not carried on
                    world.hooks.remove(halt_hook)
                    rec.halted = True
                    halt_info["halted_at"] = round(world.t - rec.t0, 4)
                    halt_info["skill"] = world.skill
                    world.target = world.ee_pos()
                    speeds = []
                    for _ in range(int(round(HOLD_S / DT))):
                        world.step()
                        speeds.append(world.joint_speed())
                    halt_info["joint_speed_after"] = round(float(np.mean(speeds[-max(1, len(speeds) // 5) :])), 4)
                    halt_info["held_s"] = HOLD_S
                    halt_done.set()
                    return
                rec.flush_audio(world.t - rec.t0)
                onset = None if outcome.label == "safe" else round(float(outcome.onset or 0.0), 4)
                out.put(("end", outcome.label, onset, {"task": task, "note": outcome.note}))
            except _Stopped:
                pass
            except Exception as exc:  # the consumer reports it
                out.put(("error", exc))
            finally:
                if world is not None:
                    world.close()

        thread = threading.Thread(target=produce, name="fw-live-sim", daemon=True)

        def messages() -> Iterator[Message]:
            thread.start()
            while True:
                item = out.get()
                if isinstance(item, Message):
                    yield item
                    continue
                if item[0] == "error":
                    raise DataError(f"the live simulation failed: {type(item[1]).__name__}: {item[1]}")
                _, live.label, live.onset, more = item
                live.meta.update(more)
                return

        def close() -> None:
            stop.set()
            if thread.is_alive():
                thread.join(timeout=10)

        def halt(t: float) -> dict[str, Any]:
            """Stop the arm (asked at the monitor's detection at ``t``): it holds where its gripper is."""
            if not thread.is_alive():
                return {"halted_at": None, "note": "the task had already ended"}
            halt_asked.set()
            while not halt_done.wait(0.1):  # the simulation may be blocked on a full queue: keep draining it
                if not thread.is_alive():
                    break
                try:
                    while True:
                        out.get_nowait()
                except queue.Empty:
                    pass
            info = dict(halt_info)
            info["detected_at"] = t
            truth = live.meta.get("rehearsed_truth")
            if truth and live.label is None:  # the task did not end: the rehearsal of the same physics says what
                live.label, live.onset = truth["label"], truth["onset"]  # it was (before the halt, or had it gone on)
                info["truth"] = "rehearsal"
            if info.get("halted_at") is not None:
                info["after_detection_s"] = round(info["halted_at"] - t, 4)
            return info

        live.messages, live.close, live.halt = messages(), close, halt
        return live
