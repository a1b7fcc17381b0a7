"""`sim-tabletop`: a PyBullet tabletop where a Franka Panda performs the thesis' tasks and the thesis'
anomalies really happen, recorded by a head camera, a microphone, the gripper and a scene interpreter.

Every episode is a pure function of (seed, index, parameters): the same seed gives byte-identical
episodes with any number of workers or shards. The label follows the physics outcome: an episode
whose outcome contradicts its intended class is simulated again with a new attempt seed (up to
``attempts`` times) and otherwise relabelled; the manifest says which.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

import numpy as np
from pydantic import Field, field_validator, model_validator

from fw.framework.cache import cache_root
from fw.framework.episodes import Episode, EpisodeSet, Stream, DataPreview
from fw.framework.dataformat import (
    EPISODE_FILE,
    MANIFEST,
    _sha256,
    open_dataset,
    preview_dataset,
    read_manifest,
)
from fw.framework.datawriter import DatasetWriter, check_out_folder, write_episode
from fw.framework.errors import DataError
from fw.framework.executor import Executor, Failure, make_executor, parse_workers, settle
from fw.framework.contract import Config, hookimpl

from .difficulty import LEVELS, Difficulty, described as levels_described, noise_at
from .interpreter import InterpreterNoise

CLASSES = ("safe", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA")
TABLE_6_1 = {"safe": 68, "LOC": 22, "DIS": 41, "EUA": 33, "OTA": 18, "SPC": 43, "FCA": 24}  # of 249
# §5.4.2: 132 anomaly scenarios (23 LOC, 49 DIS, 39 EUA, 21 OTA); safe episodes join at this share when asked for
TABLE_5_1 = {"safe": 20, "LOC": 23, "DIS": 49, "EUA": 39, "OTA": 21, "SPC": 20, "FCA": 20}
SHARES = {"table-6.1": TABLE_6_1, "table-5.1": TABLE_5_1}
VERSION = 7  # bump when the simulation changes what it writes: cached sets are keyed by it
# 6: free objects are plain rigid bodies that sleep at rest, IK at 60 Hz, a low-poly Panda on camera (faster)
# 7: the microphone (sensors.Microphone): levels in dB SPL, loss-factor decays, scraping, gripper motor, reverb


Camera = Literal["head", "workspace"]  # the placements of sensors.CAMERAS
Interpreter = Literal["perfect", "realistic"]
Proportions = Literal["table-6.1", "table-5.1", "uniform"]


MAX_EPISODES = 100_000  # about 30 GB at 64 x 64 pixels and days of simulation: a larger count is a typo


class SimConfig(Config):
    episodes: int = Field(
        70,
        ge=1,
        le=MAX_EPISODES,
        description="episodes in the set; with fewer than about 50, proportions: uniform "
        "(Table 6.1's shares leave the rarest classes one or two episodes, which a stratified split "
        "refuses)",
    )
    seed: int = Field(0, ge=0, description="the set's seed: the same seed and parameters give byte-identical episodes")
    classes: list[str] = Field(
        default_factory=lambda: list(CLASSES),
        description="the classes to simulate, a subset of safe LOC DIS EUA OTA SPC FCA",
    )
    proportions: Proportions = Field(
        "table-6.1", description="class shares of the set: Table 6.1 (ch. 6), §5.4.2 (ch. 5) or equal"
    )
    image_size: int = Field(224, ge=16, le=512, description="the camera frames' width and height (px)")
    camera_hz: float = Field(10.0, gt=0, le=60, description="camera frames per second")
    camera: Camera = Field(
        "head",
        description="where the camera stands: head (sim v7: off to the robot's left; an object slid to the "
        "table's side can leave the view) or workspace (centred and higher: the whole table the tasks use in view, "
        "objects ~20 % smaller). A placed camera's detections draw from their own generator, so the runs, audio and "
        "gripper of a workspace set do not depend on what it sees (the head camera's do, as in sim v7)",
    )
    extra_cameras: dict[Camera, Annotated[int, Field(strict=True, ge=16, le=512)]] = Field(
        default_factory=dict,
        description="further cameras, placement: image size, taking frames at the camera's "
        "instants (stream frames.PLACEMENT) and detecting nothing; the set is the one without them plus their frames "
        "(e.g. {workspace: 160} beside the head camera)",
    )
    symbol_hz: float = Field(10.0, gt=0, le=60, description="scene interpreter records per second")
    gripper_hz: float = Field(50.0, gt=0, le=500, description="gripper readings (opening, force, laser) per second")
    audio_rate: int = Field(16000, ge=8000, le=48000, description="microphone samples per second")
    interpreter: Interpreter = Field(
        "perfect",
        description="scene interpreter of the symbols stream: realistic (misses, arm occlusion -> "
        "unknown, pose noise, spurious unknown, latency: a template-matching detector's figures) or perfect (sim v5)",
    )
    interpreter_noise: InterpreterNoise = Field(
        default_factory=InterpreterNoise, description="the realistic interpreter's figures (and their sources)"
    )
    difficulty: Difficulty = Field(
        "standard", description="the scenes' difficulty (docs: the simulated benchmark); " + levels_described()
    )
    combined: list[str] = Field(
        default_factory=list,
        description="simultaneous anomalies: pairs DIS+EUA, DIS+OTA, "
        "DIS+SPC, DIS+FCA (the hand takes a bystander object away while the task's own "
        "anomaly happens), each episode labelled with both",
    )
    combined_episodes: int = Field(
        0, ge=0, le=MAX_EPISODES, description="episodes of every combined pair, after the single-class ones"
    )
    attempts: int = Field(6, ge=1, le=20, description="simulations per episode before it is relabelled")
    workers: int = Field(1, ge=1, description="processes (the set does not depend on it)")

    @field_validator("classes")
    @classmethod
    def _known(cls, value: list[str]) -> list[str]:
        bad = [c for c in value if c not in CLASSES]
        if bad:
            raise ValueError(f"unknown class {bad[0]!r}; choose from {', '.join(CLASSES)}")
        if not value:
            raise ValueError("name at least one class")
        return [c for c in CLASSES if c in value]

    @field_validator("combined")
    @classmethod
    def _pairs(cls, value: list[str]) -> list[str]:
        from .tasks import COMBINABLE

        out = []
        for pair in value:
            parts = sorted(set(pair.split("+")), key=lambda c: CLASSES.index(c) if c in CLASSES else 99)
            if len(parts) != 2 or "DIS" not in parts or not set(parts) - {"DIS"} <= set(COMBINABLE):
                raise ValueError(
                    f"combined pair {pair!r}: write DIS+X with X one of {', '.join(COMBINABLE)} (the hand "
                    "takes a bystander object away while X happens)"
                )
            out.append("+".join(parts))
        return list(dict.fromkeys(out))

    @model_validator(mode="after")
    def _combined_complete(self) -> "SimConfig":
        if bool(self.combined) != bool(self.combined_episodes):
            raise ValueError("combined and combined_episodes go together: the pairs and the episodes of each")
        missing = sorted({c for pair in self.combined for c in pair.split("+")} - set(self.classes))
        if missing:
            raise ValueError(f"combined pairs name {', '.join(missing)}, which classes leaves out")
        if self.camera in self.extra_cameras:
            raise ValueError(f"extra_cameras names {self.camera!r}, the camera itself; name another placement")
        return self

    def content_key(self) -> str:
        """Identifies what the set holds (workers aside)."""
        doc = self.model_dump(exclude={"workers"})
        if not self.combined:  # sets without simultaneous anomalies keep their key
            doc.pop("combined"), doc.pop("combined_episodes")
        if self.interpreter == "perfect":  # the sets made before the interpreter had a noise model keep their key
            doc.pop("interpreter"), doc.pop("interpreter_noise")
        if self.camera == "head":  # and those made before the camera could be placed
            doc.pop("camera")
        if not self.extra_cameras:  # and those with one camera
            doc.pop("extra_cameras")
        if self.difficulty == "standard":  # and those made before the difficulty levels
            doc.pop("difficulty")
        return hashlib.sha256(json.dumps([VERSION, doc], sort_keys=True).encode()).hexdigest()[:16]


def intents(config: SimConfig) -> list[str]:
    """The intended class of every episode: the class shares by largest remainder, in a seeded order."""
    table = SHARES.get(config.proportions)
    shares = {c: (table[c] if table else 1.0) for c in config.classes}
    total = sum(shares.values())
    exact = {c: config.episodes * s / total for c, s in shares.items()}
    counts = {c: int(np.floor(v)) for c, v in exact.items()}
    for c in sorted(exact, key=lambda c: (-(exact[c] - counts[c]), CLASSES.index(c)))[
        : config.episodes - sum(counts.values())
    ]:
        counts[c] += 1
    order = [c for c in config.classes for _ in range(counts[c])]
    np.random.default_rng([config.seed, 7]).shuffle(order)
    if config.combined:  # after the single-class episodes, so those stay what they are without combined ones
        pairs = [c for c in config.combined for _ in range(config.combined_episodes)]
        np.random.default_rng([config.seed, 8]).shuffle(pairs)
        order += pairs
    return order


def recorded(config: SimConfig) -> set[str]:
    """The modalities of every episode of the set (and of the live source): the sensors and their further cameras."""
    return {"frames", "audio", "gripper", "symbols", *(f"frames.{c}" for c in config.extra_cameras)}


def recorder_options(config: SimConfig, index: int, attempt: int) -> dict[str, Any]:
    """What the recorder of an episode's attempt is given beside its rates — the interpreter and its own draws, the
    camera and a placed camera's own detection draws — in one place, so the live source records as the set does.
    The head camera's detections draw from the run's rng (sim v7: what it sees shifts the rest of the run), and its
    sets stay what they were."""
    noisy = config.interpreter == "realistic"
    level = LEVELS[config.difficulty]
    return {
        "interpreter": noise_at(config.interpreter_noise, level) if noisy else None,
        "camera_jitter": level.camera_jitter,
        "noise_rng": np.random.default_rng([config.seed, index, attempt, 17]) if noisy else None,
        "placement": config.camera,
        "perception_rng": None if config.camera == "head" else np.random.default_rng([config.seed, index, attempt, 23]),
        "extra_cameras": tuple(config.extra_cameras.items()),
        "extra_rng": np.random.default_rng([config.seed, index, attempt, 31]) if config.extra_cameras else None,
    }


def simulate_episode(config: SimConfig, index: int, intent: str) -> tuple[Episode, dict[str, Any]]:
    """One episode: attempts with fresh seeds until the physics gives the intended class, else relabel."""
    from .sensors import Recorder, synthesise_audio
    from .tasks import SAFE_TASKS, TASK_OF, TASKS
    from .world import World

    tried = []
    result = None
    steps = frames = 0  # the physics steps and camera frames of all attempts (the floor of bench/sim_rate.py)
    from .tasks import BystanderTaken, combined_outcome, near_miss

    pair = intent.split("+") if "+" in intent else None
    own = next(c for c in pair if c != "DIS") if pair else intent  # the task's own anomaly
    for attempt in range(config.attempts):
        rng = np.random.default_rng([config.seed, index, attempt])
        task = TASK_OF.get(own) or SAFE_TASKS[int(rng.integers(len(SAFE_TASKS)))]
        world = World.create(rng, LEVELS[config.difficulty])
        try:
            rec = Recorder(
                world,
                rng,
                config.image_size,
                config.camera_hz,
                config.symbol_hz,
                config.gripper_hz,
                **recorder_options(config, index, attempt),
            )
            world.hooks.append(rec)
            world.wait(0.3)
            bystander = None
            if pair:
                side = np.random.default_rng([config.seed, index, attempt, 29])
                bystander = BystanderTaken(world, side, float(side.uniform(1.5, 4.0)))
            nudge = near_miss(world, np.random.default_rng([config.seed, index, attempt, 37]), intent)
            outcome = TASKS[task](world, rng, own)
            if bystander is not None:
                outcome = combined_outcome(outcome, bystander.outcome(world))
            if nudge is not None:
                outcome = nudge.within_tolerance(world, outcome)
            world.wait(0.3)
            duration = world.t
        finally:
            world.close()
        steps, frames = steps + world.steps, frames + len(rec.frames)
        tried.append(outcome.label)
        result = (rng, rec, outcome, duration, attempt, task, world)
        if outcome.label == intent:
            break
        if attempt == config.attempts - 1 and outcome.label in config.classes:
            break
    rng, rec, outcome, duration, attempt, task, world = result
    if outcome.label not in config.classes and outcome.label not in config.combined:
        raise DataError(
            f"episode {index}: {config.attempts} simulations of a {intent} episode all ended "
            f"'{outcome.label}' ({outcome.note}); raise attempts"
        )
    audio, sound_events = synthesise_audio(rec, duration, config.audio_rate, rng)
    skip = int(rng.integers(0, int(0.03 * config.audio_rate)))  # the microphone starts on its own clock
    streams = {
        "frames": Stream("frames", np.array(rec.frame_times), rec.frames),
        "audio": Stream.audio(audio[skip:], config.audio_rate, start=skip / config.audio_rate),
        "gripper": Stream(
            "gripper", np.array(rec.gripper_times), np.array(rec.gripper), columns=["opening", "force", "laser"]
        ),
        "symbols": Stream("symbols", np.array(rec.symbol_times), rec.symbols),
        **{
            f"frames.{placement}": Stream(f"frames.{placement}", np.array(rec.frame_times), frames)
            for placement, frames in rec.extra_frames.items()
        },
    }
    info = {
        "intended": intent,
        "attempts": attempt + 1,
        "outcomes": tried,
        "relabelled": outcome.label != intent,
        "task": task,
        "steps": steps,
        "frames": frames,
    }
    meta = {
        "task": task,
        "note": outcome.note,
        "sound_events": sound_events,
        "sim": info,
        "objects": {n: {"kind": o.kind, "role": o.role, "size": round(o.size, 4)} for n, o in world.objects.items()},
    }
    onset = None if outcome.label == "safe" else round(float(outcome.onset if outcome.onset is not None else 0.0), 4)
    labels = outcome.label.split("+") if "+" in outcome.label else None
    # two anomalies: ``label`` (what single-label studies read) is the task's own one, ``labels`` both; the onset
    # is the earlier of the two
    first = next(c for c in labels if c != "DIS") if labels else outcome.label
    ep = Episode(f"ep{index:05d}", first, streams, onset=onset, group=f"ep{index:05d}", meta=meta, labels=labels)
    return ep, info


def _write_one(args: tuple[str, dict, int, str]) -> tuple[int, dict[str, str], dict[str, Any], str]:
    root, cfg, index, intent = args
    config = SimConfig.model_validate(cfg)
    ep, info = simulate_episode(config, index, intent)
    sums = write_episode(Path(root), ep)
    return index, sums, {**info, **({"labels": ep.labels} if ep.labels else {})}, ep.label


def _done(root: Path) -> dict[str, tuple[str, dict[str, str], dict[str, Any]]]:
    """Episodes a previous, interrupted run finished (complete folders; temporary ones are dropped)."""
    out = {}
    folder = root / "episodes"
    if not folder.is_dir():
        return out
    for sub in sorted(folder.iterdir()):
        if sub.name.startswith(".tmp-"):
            shutil.rmtree(sub, ignore_errors=True)
            continue
        doc_path = sub / EPISODE_FILE
        if doc_path.is_file():
            doc = json.loads(doc_path.read_text())
            sums = {q.relative_to(sub).as_posix(): _sha256(q) for q in sorted(sub.rglob("*")) if q.is_file()}
            labels = {"labels": doc["labels"]} if doc.get("labels") else {}
            out[sub.name] = (doc["label"], sums, {**doc.get("meta", {}).get("sim", {}), **labels})
    return out


@contextmanager
def _one_writer(out: Path):
    """Hold ``out``'s lock (a file beside it) while this process writes there: a second process simulating
    the same set, into the shared cache or one --out folder, waits here and then finds the set complete.
    The kernel drops the lock of a killed process; its half-written set is completed by the next writer.
    Where there is no fcntl (Windows) there is no lock: one writer per set is then the user's to ensure."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.parent / f".{out.name}.lock", "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"another process is simulating {out}; waiting for it to finish", file=sys.stderr, flush=True)
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def generate(
    out: Path,
    config: SimConfig,
    shard: tuple[int, int] = (0, 1),
    progress: bool = True,
    executor: Executor | None = None,
) -> Path:
    """Write (or complete) the data set at ``out``; with a shard I/N only the episodes with index % N == I.
    One process at a time writes a folder; another one asking for the same set waits and reuses it. The episodes
    are simulated by ``executor`` when given (a Ray cluster: ``out`` must be a folder every node writes to), else
    by ``config.workers`` local processes."""
    out = Path(out)
    if (out / MANIFEST).exists():
        return _finished(out, config, shard)
    with _one_writer(out):
        if (out / MANIFEST).exists():  # the process we waited for wrote it
            return _finished(out, config, shard)
        return _generate(out, config, shard, progress, executor)


def _finished(out: Path, config: SimConfig, shard: tuple[int, int]) -> Path:
    manifest = read_manifest(out)
    if manifest.get("sim", {}).get("key") == config.content_key() and manifest.get("shard") == list(shard):
        return out
    raise DataError(f"{out} already holds a different data set; choose an empty folder")


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr, flush=True)


def _generate(
    out: Path, config: SimConfig, shard: tuple[int, int], progress: bool, executor: Executor | None = None
) -> Path:
    check_out_folder(out)
    plan = [(i, c) for i, c in enumerate(intents(config)) if i % shard[1] == shard[0]]
    done = _done(out)
    todo = [(i, c) for i, c in plan if f"ep{i:05d}" not in done]
    out.mkdir(parents=True, exist_ok=True)
    (out / "episodes").mkdir(exist_ok=True)
    results = {eid: v for eid, v in done.items()}
    jobs = [(str(out), config.model_dump(), i, c) for i, c in todo]
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(
        TextColumn("simulating"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        disable=not progress,
        transient=False,
    )
    with bar:
        task = bar.add_task("episodes", total=len(plan), completed=len(plan) - len(todo))
        pool = executor or (make_executor(config.workers, None, threads=1, note=_note) if len(jobs) > 1 else None)
        if pool is not None:
            futures = {job[2]: pool.submit(_write_one, job) for job in jobs}
            by_index = {job[2]: job for job in jobs}
            try:
                for i, done in settle(
                    futures,
                    lambda i: pool.submit(_write_one, by_index[i]),
                    on_retry=lambda i, error: _note(f"episode {i}: {error}; simulating it again"),
                ):
                    if isinstance(done, Failure):  # a set has no holes: the episode failed twice
                        raise DataError(f"episode {i} could not be simulated (tried twice): {done.error}")
                    index, sums, info, label = done
                    results[f"ep{index:05d}"] = (label, sums, info)
                    bar.advance(task)
            finally:
                if executor is None:
                    pool.close()
        else:
            for job in jobs:
                index, sums, info, label = _write_one(job)
                results[f"ep{index:05d}"] = (label, sums, info)
                bar.advance(task)
    # the safe class labels the steps before an anomaly's onset even in a set of anomaly episodes only
    classes = list(config.classes) if "safe" in config.classes else ["safe", *config.classes]
    writer = DatasetWriter(
        out,
        f"sim-tabletop-{config.content_key()}",
        classes,
        "safe",
        info={
            "sim": {"key": config.content_key(), "version": VERSION, "params": config.model_dump(exclude={"workers"})},
            "shard": list(shard),
        },
        append=False,
    )
    for eid in sorted(results):
        label, sums, info = results[eid]
        labels = {"labels": info["labels"]} if info.get("labels") else {}
        writer.entries.append({"id": eid, "label": label, "group": eid, "files": sums, "sim": info, **labels})
    writer.modalities = recorded(config)
    writer.close()
    return out


def merge(out: Path, parts: list[Path]) -> Path:
    """Join shards of one simulated set into one data set with one manifest."""
    manifests = [read_manifest(p) for p in parts]
    keys = {m.get("sim", {}).get("key") for m in manifests}
    if len(keys) != 1 or None in keys:
        raise DataError("the parts are not shards of one simulated set (their parameters differ)")
    shards = sorted(tuple(m["shard"]) for m in manifests)
    n = shards[0][1]
    if sorted(s[0] for s in shards) != list(range(n)) or any(s[1] != n for s in shards):
        raise DataError(f"shards {', '.join(f'{a}/{b}' for a, b in shards)} do not make a whole set of {n}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise DataError(f"{out} is not empty")
    (out / "episodes").mkdir(parents=True)
    first = manifests[0]
    writer = DatasetWriter(
        out, first["name"], first["classes"], first["safe_class"], info={"sim": first["sim"], "shard": [0, 1]}
    )
    for part, manifest in zip(parts, manifests):
        for entry in manifest["episodes"]:
            shutil.copytree(part / "episodes" / entry["id"], out / "episodes" / entry["id"])
            writer.entries.append(entry)
        writer.modalities.update(manifest["modalities"])
    writer.close()
    return out


class SimTabletop:
    """PyBullet tabletop: a Panda performs pick/place, stack, push, pour, place-into; anomalies really happen."""

    memory_params = ("episodes", "image_size")  # what bounds the memory (the out-of-memory hint)

    def __init__(self, config: SimConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"episodes": 1, "classes": ["safe"], "image_size": 32, "attempts": 1, "audio_rate": 8000}

    def open(self, base_dir: Path) -> EpisodeSet:
        folder = cache_root() / "sim-tabletop" / self.config.content_key()
        if not (folder / MANIFEST).exists():
            generate(folder, self.config)
        return open_dataset(folder)

    def preview(self, base_dir: Path) -> DataPreview:
        folder = cache_root() / "sim-tabletop" / self.config.content_key()
        if (folder / MANIFEST).exists():
            return preview_dataset(folder)
        labels = intents(self.config)  # the intended classes (an episode the physics does not give is relabelled)
        return DataPreview(
            f"sim-tabletop (not simulated yet: {folder})",
            labels,
            [f"ep{i:05d}" for i in range(len(labels))],
            recorded(self.config),
            "safe",
        )


def _simulate_command(args: Any) -> int:
    from pydantic import ValidationError

    from fw.framework.errors import FwError
    from fw.framework.studyfile import study_error

    params = {
        k: v
        for k, v in {
            "episodes": args.episodes,
            "seed": args.seed,
            "classes": args.classes,
            "image_size": args.image_size,
            "workers": parse_workers(args.workers),
            "proportions": args.proportions,
            "camera_hz": args.camera_hz,
            "camera": args.camera,
            "interpreter": args.interpreter,
            "difficulty": args.difficulty,
            "combined": args.combined,
            "combined_episodes": args.combined_episodes,
        }.items()
        if v is not None
    }
    if args.extra_camera:
        extra = {}
        for item in args.extra_camera:
            placement, _, size = item.partition(":")
            if not size.isdigit():
                raise FwError(
                    f"--extra-camera {item}: write PLACEMENT:SIZE with SIZE the frames' side in pixels, "
                    "e.g. --extra-camera workspace:160"
                )
            if placement in extra:
                raise FwError(f"--extra-camera {item}: {placement} is given twice; give each placement once")
            extra[placement] = int(size)
        params["extra_cameras"] = extra
    try:
        config = SimConfig.model_validate(params)
    except ValidationError as exc:
        raise study_error("fw data simulate", exc) from None
    shard = (0, 1)
    if args.shard:
        try:
            i, n = (int(v) for v in args.shard.split("/"))
            assert 0 <= i < n
        except (ValueError, AssertionError):
            raise FwError(f"--shard {args.shard}: write I/N with 0 <= I < N, e.g. --shard 0/4") from None
        shard = (i, n)
    if args.executor and args.workers:
        raise FwError(
            "--workers is the local pool's size; with --executor ray the cluster runs as many episodes at "
            "once as its CPUs hold: leave --workers out"
        )
    with make_executor(None, args.executor, threads=1) if args.executor else nullcontext(None) as executor:
        print(f"wrote {generate(Path(args.out), config, shard, executor=executor)}")
    few = _too_few(config)
    if few:  # said once the set is there (a refused folder or plan is the only line)
        hint = "" if config.proportions == "uniform" else ", or --proportions uniform"
        print(
            f"note: {few}; the default stratified split needs 2 of each: pass more --episodes, fewer --classes{hint}",
            file=sys.stderr,
        )
    return 0


def _too_few(config: SimConfig) -> str | None:
    """What a set of this plan gives too few of for the default split (a class with fewer than 2 episodes), or None."""
    counts = {c: 0 for c in config.classes}
    for c in intents(config):
        if c in counts:
            counts[c] += 1
    few = [f"{c} {n}" for c, n in counts.items() if n < 2]
    if not few:
        return None
    return f"{config.episodes} episodes in {config.proportions} shares give {', '.join(few)} episode(s)" + (
        "" if len(few) < len(counts) else " (every class)"
    )


def _merge_command(args: Any) -> int:
    out = merge(Path(args.out), [Path(p) for p in args.parts])
    print(f"merged {len(args.parts)} parts into {out}")
    return 0


@hookimpl
def fw_data_commands(commands, registry):
    sp = commands.add_parser("simulate", help="write a simulated data set (PyBullet tabletop) in the episode format")

    def described(field: str) -> str:  # the option's help: its config field's description and default
        info = SimConfig.model_fields[field]
        said = f"{info.description} (default: {info.get_default(call_default_factory=True)})"
        return said.replace("%", "%%")  # (argparse formats a help text with %)

    sp.add_argument("--out", required=True, help="the data set folder (run again on it, it completes the set)")
    sp.add_argument("--episodes", type=int, help=described("episodes"))
    sp.add_argument("--seed", type=int, help=described("seed"))
    sp.add_argument("--classes", nargs="+", help=described("classes"))
    sp.add_argument("--proportions", choices=get_args(Proportions), help=described("proportions"))
    sp.add_argument("--image-size", type=int, help=described("image_size"))
    sp.add_argument("--camera-hz", type=float, help=described("camera_hz"))
    sp.add_argument(
        "--camera",
        choices=get_args(Camera),
        help="where the camera stands: head (default) or workspace (the whole table in view)",
    )
    sp.add_argument(
        "--extra-camera",
        action="append",
        metavar="PLACEMENT:SIZE",
        help="a further camera that takes frames at the camera's instants (stream frames.PLACEMENT), "
        f"e.g. workspace:160; placements: {', '.join(get_args(Camera))}",
    )
    sp.add_argument(
        "--interpreter",
        choices=get_args(Interpreter),
        help="scene interpreter of the symbols: perfect, or realistic (a template-matching detector's "
        "misses, arm occlusion, pose noise, spurious unknowns, latency)",
    )
    sp.add_argument("--difficulty", choices=get_args(Difficulty), help=described("difficulty"))
    sp.add_argument(
        "--combined",
        nargs="+",
        metavar="DIS+X",
        help="simultaneous anomalies: two anomalies in one episode, labelled with both (the hand takes a "
        "bystander object away, DIS, while the task's own anomaly X of EUA OTA SPC FCA happens)",
    )
    sp.add_argument("--combined-episodes", type=int, help="episodes of every --combined pair (multi-label sets)")
    sp.add_argument("--workers", metavar="N", help=described("workers"))
    sp.add_argument(
        "--executor",
        metavar="ray[:ADDRESS]",
        help="simulate the episodes on a Ray cluster (pip install "
        "'fw[ray]'; --out a folder every node writes to); the set is the same as with one process",
    )
    sp.add_argument("--shard", help="I/N: write only this machine's part of the set (join them with fw data merge)")
    sp.set_defaults(func=_simulate_command)
    sp = commands.add_parser("merge", help="join the shards of one simulated set into one data set")
    sp.add_argument("out", help="the joined data set's folder")
    sp.add_argument("parts", nargs="+", help="the shards' folders (fw data simulate --shard I/N)")
    sp.set_defaults(func=_merge_command)


@hookimpl
def fw_register(registry):
    registry.add(
        "dataset",
        "sim-tabletop",
        SimTabletop,
        config=SimConfig,
        tags={"modality": ("frames", "audio", "gripper", "symbols")},
    )
    from .live import LiveSim, LiveSimConfig

    registry.add("source", "sim", LiveSim, config=LiveSimConfig)


__all__ = ["SimConfig", "SimTabletop", "generate", "merge", "intents", "simulate_episode", "CLASSES", "TABLE_6_1"]
