"""The simulated tabletop: every class's anomaly really happens, sensors have their rates and ranges,
generation is deterministic (any number of workers, shards, interrupted runs), studies can name it."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fw.framework.errors import EXIT_ERROR
from fw.framework.dataformat import check_dataset, open_dataset, read_manifest
from fw.plugins.datasets.sim import CLASSES, SimConfig, SimTabletop, generate, intents

SMALL = dict(image_size=32, proportions="uniform", seed=11)


@pytest.fixture(scope="module")
def every_class(tmp_path_factory) -> Path:
    """One episode of every class, written by two workers."""
    out = tmp_path_factory.mktemp("sim") / "all"
    return generate(out, SimConfig(episodes=7, workers=2, **SMALL), progress=False)


def final(ep, stream="symbols"):
    return ep.streams[stream].data[-1]


def last_seen(ep, name):
    """The scene interpreter's last sighting of an object."""
    return next(
        r["objects"][name]
        for r in reversed(ep.streams["symbols"].data)
        if r["objects"].get(name, {}).get("exists") == "yes"
    )


def target_of(ep, kind=None):
    return next(
        n for n, o in ep.meta["objects"].items() if o["role"] == "target" and (kind is None or o["kind"] == kind)
    )


def test_the_set_has_one_episode_of_every_class_and_is_clean(every_class):
    data = open_dataset(every_class)
    assert not data.problems and not check_dataset(every_class)
    assert sorted(data.labels) == sorted(CLASSES)
    manifest = read_manifest(every_class)
    for entry in manifest["episodes"]:
        assert entry["sim"]["intended"] == entry["label"] or entry["sim"]["relabelled"]


def test_the_physics_outcome_matches_the_label(every_class):
    for ep in open_dataset(every_class).episodes:
        last = final(ep)["objects"]
        if ep.label == "DIS":
            assert last[target_of(ep)]["exists"] == "no"
        elif ep.label == "LOC":
            first = next(
                r["objects"][target_of(ep)]["pos"]
                for r in ep.streams["symbols"].data
                if r["objects"].get(target_of(ep), {}).get("exists") == "yes"
            )
            assert np.linalg.norm(np.subtract(last_seen(ep, target_of(ep))["pos"][:2], first[:2])) > 0.08
        elif ep.label == "OTA":
            assert last_seen(ep, target_of(ep, "bottle"))["tilt"] > 55
        elif ep.label == "EUA":
            blocks = [n for n, o in ep.meta["objects"].items() if o["kind"] == "block" and o["role"] == "target"]
            heights = [last_seen(ep, b)["pos"][2] for b in blocks]
            assert max(heights) < 0.625 + 0.1  # nothing is left two blocks high
        elif ep.label == "SPC":
            assert int(ep.meta["note"].split()[0]) >= 3  # spheres on the table
        elif ep.label == "FCA":
            fruit = last[target_of(ep, "fruit")]
            container = next(n for n, o in ep.meta["objects"].items() if o["kind"] == "container")
            half = ep.meta["objects"][container]["size"] / 2
            if fruit["exists"] == "yes":  # else it rolled off the table altogether
                inside = np.abs(np.subtract(fruit["pos"][:2], last_seen(ep, container)["pos"][:2])) < half
                assert fruit["pos"][2] < 0.625 + 0.04 and not inside.all()
            else:
                assert fruit["exists"] in ("no", "unknown")
        if ep.label == "safe":
            assert ep.onset is None
        else:
            assert 0 < ep.onset < ep.duration


def test_streams_have_their_rates_and_ranges(every_class):
    for ep in open_dataset(every_class).episodes:
        frames, audio, grip, sym = (ep.streams[m] for m in ("frames", "audio", "gripper", "symbols"))
        assert frames.data[0].shape == (32, 32, 3)
        assert 9.0 < frames.nominal_rate < 11.0 and 9.0 < sym.nominal_rate < 11.5
        assert 45 < grip.nominal_rate < 55 and audio.rate == 16000
        assert len(audio) / 16000 == pytest.approx(audio.times[-1] - audio.times[0], abs=0.01)
        assert 0 <= audio.times[0] < 0.03  # the microphone's own clock
        assert np.max(np.abs(audio.data)) <= 1.0 and np.std(audio.data) > 0
        opening, force, laser = np.asarray(grip.data).T
        assert opening.min() >= -0.001 and opening.max() <= 0.081
        assert force.min() >= 0 and 0 <= laser.min() and laser.max() <= 0.5
        assert grip.columns == ["opening", "force", "laser"]
        phases = {r["phase"] for r in sym.data}
        assert phases & {"pick-started", "push-started", "pour-started"}
        exists = {o["exists"] for r in sym.data for o in r["objects"].values()}
        assert "yes" in exists
        events = ep.meta["sound_events"]
        assert {e["class"] for e in events} == {"drop", "ego-noise", "no-sound"}
        end = max(s.times[-1] for s in ep.streams.values())
        assert all(e["start"] < e["end"] <= end + 0.01 for e in events)
        # every stream on its own clock: no two share their timestamps
        assert not np.array_equal(frames.times[:5], sym.times[:5])


def test_generation_is_deterministic_with_any_number_of_workers(every_class, tmp_path):
    again = generate(tmp_path / "again", SimConfig(episodes=7, workers=1, **SMALL), progress=False)
    a, b = read_manifest(every_class), read_manifest(again)
    assert [e["files"] for e in a["episodes"]] == [e["files"] for e in b["episodes"]]


def test_interrupted_generation_completes_the_same_set(tmp_path):
    config = SimConfig(episodes=3, classes=["LOC", "OTA"], **SMALL)
    whole = generate(tmp_path / "whole", config, progress=False)
    part = tmp_path / "part"
    shutil.copytree(whole, part)
    (part / "dataset.json").unlink()  # as if killed before the end:
    shutil.rmtree(part / "episodes" / "ep00002")  # one episode never finished,
    (part / "episodes" / ".tmp-ep00002-123").mkdir()  # another was half-written
    generate(part, config, progress=False)
    assert [e["files"] for e in read_manifest(part)["episodes"]] == [
        e["files"] for e in read_manifest(whole)["episodes"]
    ]
    assert not list((part / "episodes").glob(".tmp-*"))


def test_shards_merge_into_the_whole_set(tmp_path, fw):
    config = SimConfig(episodes=3, classes=["LOC", "OTA"], **SMALL)
    whole = generate(tmp_path / "whole", config, progress=False)
    for i in (0, 1):
        code, _, err = fw(
            "data",
            "simulate",
            "--out",
            tmp_path / f"s{i}",
            "--episodes",
            3,
            "--classes",
            "LOC",
            "OTA",
            "--image-size",
            32,
            "--proportions",
            "uniform",
            "--seed",
            11,
            "--shard",
            f"{i}/2",
        )
        assert code == 0, err
    assert len(read_manifest(tmp_path / "s0")["episodes"]) == 2
    code, _, err = fw("data", "merge", tmp_path / "merged", tmp_path / "s0", tmp_path / "s1")
    assert code == 0, err
    assert [e["files"] for e in read_manifest(tmp_path / "merged")["episodes"]] == [
        e["files"] for e in read_manifest(whole)["episodes"]
    ]
    code, _, err = fw("data", "merge", tmp_path / "bad", tmp_path / "s0")
    assert code == EXIT_ERROR and "do not make a whole set" in err


def test_class_shares_follow_table_6_1():
    order = intents(SimConfig(episodes=249))
    assert {c: order.count(c) for c in CLASSES} == {
        "safe": 68,
        "LOC": 22,
        "DIS": 41,
        "EUA": 33,
        "OTA": 18,
        "SPC": 43,
        "FCA": 24,
    }
    assert order == intents(SimConfig(episodes=249)) and order != intents(SimConfig(episodes=249, seed=1))
    assert sorted(intents(SimConfig(episodes=7, proportions="uniform"))) == sorted(CLASSES)


def test_a_study_names_the_simulator_and_the_set_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("FW_CACHE_DIR", str(tmp_path / "cache"))
    source = SimTabletop(SimConfig(episodes=2, classes=["OTA"], **SMALL))
    first = source.open(tmp_path)
    assert len(first.episodes) == 2 and first.root.parent.name == "sim-tabletop"
    stamp = (first.root / "dataset.json").stat().st_mtime_ns
    assert source.open(tmp_path).root == first.root
    assert (first.root / "dataset.json").stat().st_mtime_ns == stamp  # not generated again


def test_bad_simulate_arguments_are_clear(fw, tmp_path):
    code, _, err = fw("data", "simulate", "--out", tmp_path / "x", "--classes", "LOC", "BOOM")
    assert code == EXIT_ERROR and "unknown class 'BOOM'" in err
    code, _, err = fw("data", "simulate", "--out", tmp_path / "x", "--shard", "3/2")
    assert code == EXIT_ERROR and "--shard 3/2" in err


def test_contact_sheet(fw, every_class, tmp_path):
    ep = next(e for e in open_dataset(every_class).episodes if e.label == "OTA")
    code, out, err = fw("data", "show", every_class, ep.id, "--out", tmp_path / "sheet.png")
    assert code == 0, err
    from PIL import Image

    with Image.open(tmp_path / "sheet.png") as img:
        assert img.size[0] > 800 and img.size[1] > 400
    code, _, err = fw("data", "show", every_class, "nope")
    assert code == EXIT_ERROR and "no episode 'nope'" in err


def test_a_tiny_end_to_end_study_on_simulated_episodes(tmp_path, fw):
    data = generate(tmp_path / "tiny", SimConfig(episodes=4, classes=["LOC", "OTA"], **SMALL), progress=False)
    study = tmp_path / "s.yaml"
    study.write_text(f"""
extends: sim_base.yaml
name: sim-tiny
data: {{source: episodes, params: {{path: {data}}}}}
train: {{epochs: 2, progress: false, val_fraction: 0}}
protocol: {{seeds: 1, test_size: 0.5, groups: "off"}}
""")
    code, out, err = fw("run", study)
    assert code == 0, err
    assert "f1_weighted" in out and "LOC" in out and "OTA" in out


def test_too_few_episodes_per_class_is_a_clear_error(tmp_path, fw, every_class):
    study = tmp_path / "s.yaml"
    study.write_text(f"extends: sim_base.yaml\nname: x\ndata: {{source: episodes, params: {{path: {every_class}}}}}\n")
    code, _, err = fw("run", study)
    assert code == EXIT_ERROR and "need at least 2 episodes of every class" in err


# ---- the scene interpreter's noise model -------------------------------------------------------


@pytest.fixture(scope="module")
def interpreters():
    """One OTA episode seen by the perfect and by the realistic interpreter (the same physics)."""
    from fw.plugins.datasets.sim import simulate_episode

    return {
        mode: simulate_episode(SimConfig(image_size=48, interpreter=mode, seed=5), 0, "OTA")[0]
        for mode in ("perfect", "realistic")
    }


def test_the_interpreter_changes_only_the_symbols(interpreters):
    a, b = interpreters["perfect"], interpreters["realistic"]
    assert a.label == b.label == "OTA"
    assert np.array_equal(a.streams["audio"].data, b.streams["audio"].data)
    assert np.array_equal(a.streams["gripper"].data, b.streams["gripper"].data)
    assert all(np.array_equal(x, y) for x, y in zip(a.streams["frames"].data, b.streams["frames"].data))
    assert np.allclose(a.streams["symbols"].times, b.streams["symbols"].times)
    assert a.streams["symbols"].data != b.streams["symbols"].data


def test_the_realistic_interpreter_is_late_noisy_and_unsure(interpreters):
    from fw.plugins.datasets.sim.interpreter import InterpreterNoise

    noise = InterpreterNoise()
    a, b = interpreters["perfect"], interpreters["realistic"]
    times = b.streams["symbols"].times
    early = [r for t, r in zip(times, b.streams["symbols"].data) if t < noise.latency - noise.latency_jitter]
    assert early and all(
        o["exists"] == "unknown" for r in early for o in r["objects"].values()
    )  # nothing delivered yet
    # the bottle's pose as reported: the realistic one strays further from the true (perfect, 4 mm noise) one
    name = target_of(a, "bottle")
    errs = {mode: [] for mode in ("perfect", "realistic")}
    for ra, rb in zip(a.streams["symbols"].data, b.streams["symbols"].data):
        if ra["phase"] == "pushing":  # up to here the bottle stands still (the latency does not matter)
            break
        oa, ob = ra["objects"].get(name, {}), rb["objects"].get(name, {})
        if oa.get("exists") == ob.get("exists") == "yes":
            errs["realistic"].append(np.linalg.norm(np.subtract(oa["pos"], ob["pos"])[:2]))
    assert errs["realistic"] and np.mean(errs["realistic"]) > 0.004
    states = [o["exists"] for r in b.streams["symbols"].data for o in r["objects"].values()]
    perfect = [o["exists"] for r in a.streams["symbols"].data for o in r["objects"].values()]
    assert states.count("yes") < perfect.count("yes")  # misses, occlusion and weak matches cost sightings
    assert "unknown" in states and "no" in states


def test_a_perfect_interpreter_keeps_the_sets_made_before_it_had_a_noise_model():
    # the perfect interpreter's key leaves the noise figures out (a set made before they existed keeps its key)
    assert SimConfig(interpreter_noise={"latency": 0.3}).content_key() == SimConfig().content_key()
    assert SimConfig(interpreter="realistic").content_key() != SimConfig().content_key()
    assert (
        SimConfig(interpreter="realistic", interpreter_noise={"latency": 0.3}).content_key()
        != SimConfig(interpreter="realistic").content_key()
    )


def test_the_interpreter_option_is_listed_and_checked(fw, tmp_path):
    code, out, _ = fw("plugins", "--kind", "dataset")
    assert code == 0 and "interpreter" in out
    study = tmp_path / "s.yaml"
    study.write_text("extends: saif.yaml\nname: x\n")
    code, out, err = fw("validate", study, "--set", "data.params.interpreter=psychic")
    assert code == EXIT_ERROR and "perfect" in err + out and "realistic" in err + out


def _full_scan(rec, w, t):
    """The impact scan of sim version 5, every contact point of every step: the reference."""
    import pybullet as p
    from fw.plugins.datasets.sim.sensors import SETTLE_S

    now = {}
    for cp in p.getContactPoints(physicsClientId=w.client):
        a, b = cp[1], cp[2]
        if a == b or a == 0 and b == 0:
            continue
        key = (min(a, b), max(a, b))
        now[key] = now.get(key, 0.0) + cp[9]
    for key, force in now.items():
        before = rec.ref_contacts.get(key)
        if force < 0.5 or (before is not None and force - before < max(2.0, 2.0 * before)) or t < SETTLE_S:
            continue
        rec.ref_impacts.append(rec._impact(w, key, force, t))  # the scans differ in the pairs and times they see
    rec.ref_contacts = now


def test_the_cheaper_contact_scan_hears_every_impact_the_full_scan_heard(monkeypatch):
    """The scan skips the settling time and loops faster; the impacts, so the audio, are those of the full scan
    (a pour: beads in piles that sleep and wake, the most contacts of any task)."""
    from fw.plugins.datasets.sim import sensors, simulate_episode

    made = []

    class Checked(sensors.Recorder):
        def __post_init__(self):
            super().__post_init__()
            self.ref_contacts, self.ref_impacts = {}, []
            made.append(self)

        def __call__(self, w):
            super().__call__(w)
            _full_scan(self, w, w.t - self.t0)

    monkeypatch.setattr(sensors, "Recorder", Checked)
    ep, info = simulate_episode(SimConfig(image_size=16, seed=11, attempts=1), 0, "SPC")
    rec = made[-1]
    assert len(rec.impacts) > 20 and {i[2] for i in rec.impacts} >= {"sphere"}
    assert rec.impacts == rec.ref_impacts
    rng = np.random.default_rng(0)
    a, _ = sensors.synthesise_audio(rec, ep.duration, 16000, np.random.default_rng(0))
    rec.impacts = rec.ref_impacts
    b, _ = sensors.synthesise_audio(rec, ep.duration, 16000, rng)
    assert np.array_equal(a, b)


def test_two_processes_simulating_one_set_at_once_both_get_it(tmp_path):
    """The shared cache's race: the second process waits for the first and reuses its set (no 'already exists')."""
    import subprocess
    import sys

    code = (
        "import sys; from pathlib import Path; from fw.plugins.datasets.sim import SimConfig, generate; "
        "generate(Path(sys.argv[1]), SimConfig(episodes=2, classes=['OTA'], image_size=16, attempts=1, "
        "audio_rate=8000, seed=4), progress=False); print('done')"
    )
    out = tmp_path / "shared" / "set"
    runs = [
        subprocess.Popen(
            [sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    results = [r.communicate(timeout=600) for r in runs]
    assert [r.returncode for r in runs] == [0, 0], results
    assert all("done" in o for o, _ in results)
    assert any("waiting" in e for _, e in results)  # one of them waited for the other
    assert not check_dataset(out) and len(open_dataset(out).episodes) == 2


class _Heard:
    """What the microphone is given by a recorder: joint speeds, gripper rows, impacts, scrapes."""

    def __init__(self, speed=(), impacts=(), at=(), scrapes=(), gripper=()):
        self.speed, self.impacts, self.impact_at, self.scrapes = list(speed), list(impacts), list(at), list(scrapes)
        self.gripper_times = [t for t, _ in gripper]
        self.gripper = [[o, 0.0, 0.5] for _, o in gripper]


def _db(x):
    return 20 * np.log10(np.sqrt(np.mean(np.square(x, dtype=np.float64))) / 0.5) + 94.0


def test_the_microphone_hears_the_measured_levels_and_decays():
    from fw.plugins.datasets.sim.sensors import ACOUSTICS, MATERIALS, MIC_AT, Microphone

    rate = 16000

    def hear(rec, seconds=2.0, seed=0):
        mic = Microphone(rate, np.random.default_rng(seed))
        return mic.chunk(rec, seconds)[0], mic

    quiet, mic = hear(_Heard())
    assert abs(_db(quiet) - mic.room_db) < 2.5  # the room's level (pink noise, hum, self-noise)
    # ego-noise: +20 dB per decade of joint speed, far above the room at working speeds
    slow, _ = hear(_Heard(speed=[(0, 0.2), (2, 0.2)]))
    fast, _ = hear(_Heard(speed=[(0, 2.0), (2, 2.0)]))
    assert 16 < _db(fast) - _db(slow) < 22 and _db(fast) > mic.room_db + 15
    # an impact: louder for a larger impulse, and a glass bead rings longer than a wooden table top
    at = [list(MIC_AT + [0.6, 0.0, -0.15])]

    def ring(material):
        audio, _ = hear(_Heard(impacts=[(0.5, 0.05, material, 0.05, False)], at=at))
        env = np.abs(audio[int(0.5 * rate) : int(0.9 * rate)])
        return np.array([env[i : i + 160].max() for i in range(0, len(env) - 160, 160)])

    glass, wood = ring("sphere"), ring("table")
    assert glass[5] / glass[0] > wood[5] / wood[0]  # 50 ms after the strike
    assert MATERIALS["sphere"][1] < MATERIALS["table"][1]
    loud, _ = hear(_Heard(impacts=[(0.5, 0.5, "block", 0.05, False)], at=at))
    soft, _ = hear(_Heard(impacts=[(0.5, 0.005, "block", 0.05, False)], at=at))
    window = slice(int(0.5 * rate), int(0.55 * rate))
    assert 30 < _db(loud[window]) - _db(soft[window]) < 50  # two decades of impulse: about 40 dB
    # scraping: band-limited friction noise while something slides, louder when faster
    scrape = [(t, 0.2, 2.0, False) for t in np.arange(0.6, 1.4, 1 / 60)]
    sliding, _ = hear(_Heard(scrapes=scrape))
    assert _db(sliding[int(0.7 * rate) : int(1.3 * rate)]) > _db(quiet[int(0.7 * rate) : int(1.3 * rate)]) + 6
    spectrum = np.abs(np.fft.rfft(sliding[int(0.7 * rate) : int(1.3 * rate)]))
    freqs = np.fft.rfftfreq(int(0.6 * rate), 1 / rate)
    band = (freqs > 400) & (freqs < 4000)
    assert spectrum[band].mean() > 3 * spectrum[freqs > 6500].mean()
    # the gripper's motor is heard while the fingers move
    closing, _ = hear(_Heard(gripper=[(t, max(0.0, 0.08 - 0.1 * max(0.0, t - 0.5))) for t in np.arange(0, 2, 0.02)]))
    assert _db(closing[int(0.6 * rate) : int(1.2 * rate)]) > _db(quiet[int(0.6 * rate) : int(1.2 * rate)]) + 6
    assert ACOUSTICS["drop_audible_db"] > ACOUSTICS["room_db"]


def test_live_audio_is_the_data_sets_microphone():
    from fw.plugins.datasets.sim.live import LiveAudio
    from fw.plugins.datasets.sim.sensors import Microphone

    assert isinstance(LiveAudio(16000, np.random.default_rng(0)), Microphone)
    rec = _Heard(speed=[(0, 1.0), (2, 1.0)], impacts=[(0.3, 0.1, "block", 0.05, False)], at=[[0.5, 0.0, 0.65]])
    mic = Microphone(16000, np.random.default_rng(1))
    parts = [mic.chunk(rec, t)[0] for t in (0.25, 0.5, 1.0)]  # chunk by chunk, the impact's tail carried over
    assert sum(len(x) for x in parts) == 16000 and np.max(np.abs(parts[1])) > 4 * np.max(np.abs(parts[0]))


def test_the_workspace_camera_frames_the_whole_table_the_head_camera_does_not():
    """An object the hand slides 15-24 cm sideways (LOC) can end at |y| 0.32 m: in the workspace camera's view, at
    the side of (or beyond) the head camera's."""
    from typing import get_args

    from fw.plugins.datasets.sim import Camera
    from fw.plugins.datasets.sim.sensors import CAMERAS, Recorder
    from fw.plugins.datasets.sim.world import TABLE_Z, World

    assert set(get_args(Camera)) == set(CAMERAS)  # what a study may name is what the recorder can place
    corners = [(x, y, TABLE_Z) for x in (0.36, 0.70) for y in (-0.34, 0.34)]
    inside = {}
    for placement in ("head", "workspace"):
        worst = []
        for seed in range(12):  # the placement's jitter: eye +-3 cm, look +-2 cm, field of view 6 deg
            world = World.create(np.random.default_rng(seed))
            try:
                rec = Recorder(world, np.random.default_rng([seed, 1]), image_size=128, placement=placement)
                pixels = [rec._pixel(np.array(c)) for c in corners]
            finally:
                world.close()
            worst.append(min(min(r, c, 127 - r, 127 - c) for r, c in pixels))  # the margin to the frame's side
        inside[placement] = min(worst)
    assert inside["workspace"] >= 1
    assert inside["head"] < 0


def test_a_placed_cameras_detections_do_not_shift_the_rest_of_the_run(monkeypatch):
    """The perfect interpreter's misses draw from their own generator for a placed camera: how many objects are
    detected leaves the run, the gripper and the audio as they were. The head camera keeps sim v7's shared draws."""
    from fw.plugins.datasets.sim import sensors, simulate_episode

    runs, placed, recorder = {}, [], sensors.Recorder
    for camera in ("head", "workspace"):
        for miss in (0.0, 0.5):

            class Missing(recorder):
                miss_rate: float = miss

                def __post_init__(self):
                    placed.append(self.placement)
                    super().__post_init__()

            monkeypatch.setattr(sensors, "Recorder", dataclass(Missing))
            ep, _ = simulate_episode(SimConfig(image_size=16, camera=camera, seed=3, attempts=1), 0, "DIS")
            runs[camera, miss] = ep
    assert placed == ["head", "head", "workspace", "workspace"]  # the set's camera is the recorder's
    same = {
        camera: np.array_equal(runs[camera, 0.0].streams["audio"].data, runs[camera, 0.5].streams["audio"].data)
        and np.array_equal(runs[camera, 0.0].streams["gripper"].data, runs[camera, 0.5].streams["gripper"].data)
        for camera in ("head", "workspace")
    }
    assert same == {"head": False, "workspace": True}
    assert runs["workspace", 0.0].streams["symbols"].data != runs["workspace", 0.5].streams["symbols"].data


def test_the_head_camera_keeps_the_sets_made_before_the_camera_could_be_placed(fw, tmp_path):
    assert SimConfig(camera="head").content_key() == SimConfig().content_key()
    assert SimConfig(camera="workspace").content_key() != SimConfig().content_key()
    study = tmp_path / "s.yaml"
    study.write_text("extends: saif.yaml\nname: x\n")
    code, out, err = fw("validate", study, "--set", "data.params.camera=ceiling")
    assert code == EXIT_ERROR and "head" in err + out and "workspace" in err + out
    code, out, err = fw(
        "data",
        "simulate",
        "--out",
        tmp_path / "ws",
        "--episodes",
        "1",
        "--classes",
        "safe",
        "--image-size",
        "16",
        "--camera",
        "workspace",
    )
    assert code == 0, err
    assert read_manifest(tmp_path / "ws")["sim"]["params"]["camera"] == "workspace"


def test_a_further_camera_adds_its_frames_and_leaves_the_run_as_it_was(fw, tmp_path):
    """``extra_cameras`` renders other placements at the camera's instants (stream frames.PLACEMENT) from their own
    draws: every stream of the set without them is the same, so a two-camera row compares with the one-camera rows
    on the same episodes; a one-camera set keeps its key."""
    from fw.plugins.datasets.sim import simulate_episode

    assert SimConfig(extra_cameras={}).content_key() == SimConfig().content_key()
    assert SimConfig(extra_cameras={"workspace": 24}).content_key() != SimConfig().content_key()
    one, _ = simulate_episode(SimConfig(image_size=16, seed=3, attempts=1), 0, "DIS")
    two, _ = simulate_episode(SimConfig(image_size=16, seed=3, attempts=1, extra_cameras={"workspace": 24}), 0, "DIS")
    assert set(two.streams) == set(one.streams) | {"frames.workspace"}
    for name, stream in one.streams.items():
        other = two.streams[name]
        np.testing.assert_array_equal(other.times, stream.times)
        if name == "symbols":
            assert other.data == stream.data
        else:
            np.testing.assert_array_equal(np.asarray(list(other.data)), np.asarray(list(stream.data)))
    side = two.streams["frames.workspace"]
    np.testing.assert_array_equal(side.times, one.streams["frames"].times)
    assert side.data[0].shape == (24, 24, 3) and side.data[-1].std() > 0
    for bad, word in (
        ({"camera": "workspace", "extra_cameras": {"workspace": 24}}, "the camera itself"),
        ({"extra_cameras": {"ceiling": 24}}, "workspace"),
        ({"extra_cameras": {"workspace": 8}}, "16"),
    ):
        with pytest.raises(ValueError, match=word):
            SimConfig(**bad)
    code, out, err = fw(
        "data",
        "simulate",
        "--out",
        tmp_path / "two",
        "--episodes",
        "2",
        "--classes",
        "safe",
        "DIS",
        "--proportions",
        "uniform",
        "--image-size",
        "16",
        "--extra-camera",
        "workspace:20",
    )
    assert code == 0, err
    assert "frames.workspace" in read_manifest(tmp_path / "two")["modalities"]  # what every episode has
    ep = open_dataset(tmp_path / "two").episodes[0]
    study = tmp_path / "two.yaml"
    study.write_text(
        f"extends: saif.yaml\nname: two\ndata: {{source: episodes, params: {{path: {tmp_path / 'two'}}}}}\n"
        "streams:\n  side: {modality: frames.workspace, encoders: [frame-pixels, standardize]}\n"
    )
    code, out, err = fw("validate", study)  # a study reads the second camera: refused for its two episodes only
    assert "stratified holdout splits need at least 2 episodes" in err and "frames.workspace" not in err, err
    assert ep.streams["frames.workspace"].data[0].shape == (20, 20, 3)  # stored and read back as frames
    code, out, err = fw("data", "show", tmp_path / "two", ep.id, "--out", tmp_path / "sheet.png")
    assert code == 0 and (tmp_path / "sheet.png").stat().st_size > 0, err  # a row of frames for each camera
    code, out, err = fw("data", "simulate", "--out", tmp_path / "bad", "--episodes", "1", "--extra-camera", "workspace")
    assert code == EXIT_ERROR and "PLACEMENT:SIZE" in err and "Traceback" not in err
    code, out, err = fw(
        "data",
        "simulate",
        "--out",
        tmp_path / "bad",
        "--episodes",
        "1",
        "--extra-camera",
        "workspace:20",
        "--extra-camera",
        "workspace:30",
    )
    assert code == EXIT_ERROR and "given twice" in err and not (tmp_path / "bad").exists()


def test_the_live_sim_refuses_a_label_the_model_was_not_trained_on_in_one_line():
    from fw.framework.errors import DataError
    from fw.plugins.datasets.sim.live import LiveSim, LiveSimConfig

    source = LiveSim(LiveSimConfig(label="EUA", image_size=16))
    with pytest.raises(DataError, match=r"--label EUA is not a class of the model's training set \(safe, LOC, DIS\)"):
        source.open({"classes": ["safe", "LOC", "DIS"], "modalities": ["gripper"], "data": {}})
