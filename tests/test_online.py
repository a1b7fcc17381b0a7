"""Online identification: sources, incremental inference equal to offline at the end, detection and onset."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import write_dataset
from test_saif import CLASSES, saif_episode, saif_study

from fw.framework.compose import compose
from fw.framework.dataformat import open_dataset
from fw.framework.datawriter import DatasetWriter
from fw.framework.decision import onset_of
from fw.framework.errors import FwError
from fw.framework.messages import LiveEpisode, episode_messages
from fw.framework.monitor import OnlineSettings, run_online
from fw.framework.steppers import ConvMaxStepper
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import study_from_dict


def test_replay_gives_every_reading_once_in_time_order(tiny_dataset):
    data = open_dataset(tiny_dataset)
    ep = data.episodes[0]
    msgs = list(episode_messages(ep, audio_chunk_s=0.05))
    times = [m.t for m in msgs]
    assert times == sorted(times)
    count = {m: sum(1 for x in msgs if x.modality == m) for m in ("frames", "gripper", "symbols")}
    assert count == {m: len(ep.streams[m]) for m in count}
    audio = np.concatenate([m.data for m in msgs if m.modality == "audio"])
    np.testing.assert_array_equal(audio, ep.streams["audio"].data)


@pytest.mark.parametrize("layers", [[(5, 1, 2), (5, 1, 2)], [(3, 2, 0), (3, 2, 0), (3, 2, 0)]])
def test_a_conv_max_stack_online_equals_the_prefix_at_every_tick(layers):
    torch.manual_seed(0)

    class Stack(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.convs = torch.nn.ModuleList(
                torch.nn.Conv1d(3 if i == 0 else 4, 4, k, stride=s, padding=p) for i, (k, s, p) in enumerate(layers)
            )

        def time_layers(self):
            return layers

        def feature_map(self, x):
            h = x.transpose(1, 2)
            for c in self.convs:
                h = torch.relu(c(h))
            return h

        def from_pooled(self, pooled):
            return pooled

    m = Stack()
    x = torch.randn(120, 3)
    stepper = ConvMaxStepper(m)
    stepper.push(x[:15])  # long enough for every layer
    t, rng = 15, np.random.default_rng(0)
    while t < len(x):
        n = int(rng.integers(1, 6))
        out = stepper.push(x[t : t + n])
        t = min(len(x), t + n)
        np.testing.assert_allclose(
            out.detach().numpy(), m.feature_map(x[None, :t]).amax(dim=2)[0].detach().numpy(), rtol=1e-5, atol=1e-6
        )
    assert len(stepper.buffer) < 40  # only a tail is kept


@pytest.fixture(scope="module")
def saif_set(tmp_path_factory):
    rng = np.random.default_rng(1)
    root = tmp_path_factory.mktemp("online") / "set"
    with DatasetWriter(root, "saif-online", CLASSES, "safe") as w:
        for i in range(16):
            w.add(saif_episode(i, CLASSES[i % 4], rng))
    return root


def _trained(raw: dict, root) -> tuple[Pipeline, list]:
    study = study_from_dict(raw)
    plan = compose(study)
    data = open_dataset(root)
    pipe = Pipeline(plan, data.classes, data.safe_class, seed=0)
    pipe.fit(data.episodes[:12])
    return pipe, data.episodes[12:]


def _online(pipe, ep, **kw):
    live = LiveEpisode(ep.id, episode_messages(ep), label=ep.label, onset=ep.onset)
    return run_online(pipe, live, OnlineSettings(tick=0.1, threshold=0.8, persistence=2), stop_at_detection=False, **kw)


STEP_HEADS = [
    {"lstm": {"hidden": 16, "layers": 2}},
    {"gru": {"hidden": 16, "layers": 1}},
    {"rnn": {"hidden": 16, "layers": 1}},
    {"transformer": {"layers": 1, "heads": 2, "d_model": 16, "dropout": 0.0}},
    {"lstm": {"hidden": 16, "layers": 1, "attention": True}},
    "hmm",
    {"crf": {"max_iterations": 30}},
]


@pytest.mark.parametrize(
    "head", STEP_HEADS, ids=lambda h: h if isinstance(h, str) else next(iter(h)) + str(len(h[next(iter(h))]))
)
def test_per_step_heads_online_agree_with_offline_at_the_end(saif_set, head):
    raw = saif_study(saif_set, head)
    raw["train"].update(epochs=15, threads=1)
    pipe, test = _trained(raw, saif_set)
    for ep in test:
        (offline,) = pipe.predict([ep])
        result = _online(pipe, ep)
        decision = result["decision"]
        np.testing.assert_array_equal(decision["step_pred"], offline.step_pred)
        np.testing.assert_allclose(decision["step_times"], offline.step_times)
        assert decision["pred"] == offline.pred
        np.testing.assert_allclose(decision["probs"], offline.probs)
        assert all("t" in r and "probs" in r for r in result["ticks"])


def _clue_like(root, vision: list, head: dict | None = None) -> dict:
    return {
        "name": "clue-online",
        "data": {"source": "episodes", "params": {"path": str(root)}},
        "streams": {
            "vision": {"modality": "frames", "encoders": vision},
            "audio": {
                "modality": "audio",
                "encoders": [{"mfcc": {"hop_ms": 32}}, {"mfcc-cnn": {"channels": [4, 4], "stride": [2, 1]}}],
            },
            "gripper": {
                "modality": "gripper",
                "encoders": [{"channels": {"names": ["opening", "force"]}}, "standardize", {"gripper-cnn": {"out": 8}}],
            },
        },
        "fusion": "late-concat",
        "head": head or {"mlp": {"hidden": [8]}},
        "decision": "episode",
        "train": {"epochs": 3, "batch_size": 4, "val_fraction": 0.0, "threads": 1, "progress": False},
    }


@pytest.mark.parametrize(
    "vision",
    [
        [{"frame-pixels": {"size": 6}}, "standardize", {"lstm": {"hidden": 8, "layers": 1, "attention": True}}],
        [{"efficientnet-lite0": {"weights": "none", "image_size": 32, "fps": 2}}, {"gru": {"hidden": 8, "layers": 1}}],
        [{"frame-pixels": {"size": 6}}, {"transformer": {"layers": 1, "heads": 2, "d_model": 8}}],
    ],
    ids=["pixels-lstm-attention", "cnn-gru", "pixels-transformer"],
)
def test_episode_heads_online_agree_with_offline_at_the_end(tmp_path, vision):
    root = write_dataset(tmp_path / "set", n=8)
    pipe, test = _trained(_clue_like(root, vision), root)
    test = open_dataset(root).episodes
    for ep in test[:4]:
        (offline,) = pipe.predict([ep])
        result = _online(pipe, ep)
        np.testing.assert_allclose(result["decision"]["probs"], offline.probs, rtol=1e-4, atol=1e-5)
        assert result["decision"]["pred"] == offline.pred


def test_a_frame_cnn_runs_off_the_tick_with_its_stated_lag_and_the_same_end(tmp_path):
    root = write_dataset(tmp_path / "set", n=8)
    raw = _clue_like(
        root,
        [{"efficientnet-lite0": {"weights": "none", "image_size": 32, "fps": 2}}, {"gru": {"hidden": 8, "layers": 1}}],
    )
    raw["streams"] = {"vision": raw["streams"]["vision"]}
    pipe, _ = _trained(raw, root)
    ep = open_dataset(root).episodes[0]

    def watch(lag, wait=True):
        live = LiveEpisode(ep.id, episode_messages(ep), label=ep.label, onset=ep.onset)
        return run_online(
            pipe,
            live,
            OnlineSettings(tick=0.1, threshold=0.8, persistence=2, background_lag=lag, background_wait=wait),
            stop_at_detection=False,
        )

    inline, off, again = watch(0.0), watch(0.3), watch(0.3)
    assert inline["summary"]["background"] == [] and off["summary"]["background"] == ["vision"]
    assert off["summary"]["lags_s"] == {"vision": 0.3}
    probs = lambda res: [r["probs"] for r in res["ticks"][:-1]]  # the end of the task aside
    assert probs(off) == probs(again)  # the trajectory does not depend on the worker's pace
    assert probs(off)[3:] == probs(inline)[:-3]  # the same features, three ticks (0.3 s) later
    assert probs(off)[:3] == [None] * 3
    np.testing.assert_allclose(off["decision"]["probs"], inline["decision"]["probs"], rtol=1e-5, atol=1e-6)
    (offline,) = pipe.predict([ep])
    np.testing.assert_allclose(off["decision"]["probs"], offline.probs, rtol=1e-4, atol=1e-5)
    assert sum(r["background_cpu_ms"] for r in off["ticks"]) > 0
    # ticks that never wait: features at least 0.3 s late (later while the worker is behind), the same end
    never = watch(0.3, wait=False)
    assert probs(never)[:3] == [None] * 3 and all(r["wait_ms"] < 5.0 for r in never["ticks"][:-1])
    np.testing.assert_allclose(never["decision"]["probs"], offline.probs, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("head,encoders", [("logreg", ["standardize", "pool"]), ({"minirocket": {"kernels": 84}}, [])])
def test_fit_episode_heads_online_agree_with_offline(tmp_path, head, encoders):
    root = write_dataset(tmp_path / "set", n=9, frames=False)
    raw = {
        "name": "fit-online",
        "data": {"source": "episodes", "params": {"path": str(root)}},
        "streams": {"gripper": {"modality": "gripper", "encoders": encoders}},
        "head": head,
    }
    pipe, _ = _trained(raw, root)
    for ep in open_dataset(root).episodes[:3]:
        (offline,) = pipe.predict([ep])
        result = _online(pipe, ep)
        np.testing.assert_allclose(result["decision"]["probs"], offline.probs, rtol=1e-4, atol=1e-6)


def test_detection_needs_the_threshold_on_consecutive_ticks():
    from fw.plugins.detectors.rule import ProbabilityRule, RuleConfig

    rule = ProbabilityRule(RuleConfig(threshold=0.8, persistence=3))
    rule.bind(["safe", "DIS"], "safe")
    stepper = rule.online()
    seq = [[0.9, 0.1], [0.1, 0.9], [0.1, 0.9], [0.5, 0.5], [0.1, 0.9], [0.1, 0.9], [0.15, 0.85]]
    alarms = [stepper.push(np.array(p)) >= rule.threshold() for p in seq]
    assert alarms == [False, False, False, False, False, False, True]


def test_onset_is_the_first_step_of_the_run():
    times = np.arange(8) * 0.5
    assert onset_of(times, np.array([0, 0, 2, 0, 2, 2, 2, 2]), 2, persistence=2) == 2.0
    assert onset_of(times, np.array([0, 0, 0]), 2) is None


def test_a_per_step_model_detects_the_anomaly_after_its_onset_and_names_its_start(saif_set):
    raw = saif_study(saif_set, {"gru": {"hidden": 16, "layers": 1}})
    raw["train"].update(epochs=40, threads=1)
    pipe, test = _trained(raw, saif_set)
    ep = next(e for e in test if e.label == "DIS")
    result = _online(pipe, ep)
    s = result["summary"]
    assert s["detected"] and s["class"] == "DIS"
    assert s["detected_at"] >= ep.onset  # nothing is seen before it happens
    assert s["onset"] is not None and abs(s["onset"] - ep.onset) <= 0.2
    assert s["delay_s"] == pytest.approx(s["detected_at"] - ep.onset)
    safe = next(e for e in test if e.label == "safe")
    assert not _online(pipe, safe)["summary"]["detected"]


def test_fw_monitor_replays_an_episode_and_writes_log_summary_and_picture(saif_set, tmp_path, fw, capsys):
    raw = saif_study(saif_set, {"gru": {"hidden": 16, "layers": 1}})
    raw["train"].update(epochs=40, threads=1)
    pipe, test = _trained(raw, saif_set)
    model = pipe.save(tmp_path / "model")
    ep = next(e for e in test if e.label == "DIS")
    folder = saif_set / "episodes" / ep.id
    code, out, err = fw(
        "monitor",
        model,
        "--source",
        "replay",
        folder,
        "--out",
        tmp_path / "mon",
        "--speed",
        "max",
        "--persistence",
        "2",
    )
    assert code == 0, err
    rows = [json.loads(line) for line in (tmp_path / "mon" / f"{ep.id}.jsonl").read_text().splitlines()]
    assert rows and all({"t", "probs", "detected", "class"} <= set(r) for r in rows)
    assert rows[-1]["detected"] and rows[-1]["class"] == "DIS"
    summary = json.loads((tmp_path / "mon" / f"{ep.id}.summary.json").read_text())
    assert summary["true"] == "DIS" and summary["detected_at"] == rows[-1]["t"]
    assert (tmp_path / "mon" / f"{ep.id}.png").stat().st_size > 10_000
    assert "identified DIS" in out and "probability-rule" in out
    code, _, err = fw("monitor", model, "--source", "replay", tmp_path / "nothing", "--out", tmp_path / "x")
    assert code == 3 and "neither an episode folder" in err
    code, _, err = fw("monitor", model, "--source", "replay", folder, "--out", tmp_path / "x", "--tick", "0")
    assert code == 3 and "tick" in err
    for source in (["--source", "sim"], ["--source=sim"]):  # a source's choice is a flag with its choices named
        with pytest.raises(SystemExit):
            fw("monitor", model, *source, "--camera", "ceiling", "--out", tmp_path / "x")
        assert "invalid choice: 'ceiling' (choose from 'head', 'workspace')" in capsys.readouterr().err
    # the live view in rerun: a recording file (rerun-sdk is optional: without it, one clear line)
    rrd = tmp_path / "view" / "watch.rrd"
    code, out, err = fw(
        "monitor",
        model,
        "--source",
        "replay",
        folder,
        "--out",
        tmp_path / "mon2",
        "--speed",
        "max",
        "--persistence",
        "2",
        "--rerun",
        rrd,
    )
    if importlib.util.find_spec("rerun") is None:
        assert code == 3 and "needs the package rerun-sdk" in err
    else:
        assert code == 0, err
        import subprocess
        import sys

        cli = Path(sys.executable).parent / "rerun"
        shown = subprocess.run(
            [str(cli), "rrd", "print", "--verbose", str(rrd)], capture_output=True, text=True, timeout=120
        )
        assert shown.returncode == 0, shown.stderr
        assert "/probability/DIS" in shown.stdout and "/events" in shown.stdout


@pytest.mark.skipif(importlib.util.find_spec("rerun") is None, reason="rerun-sdk is optional")
def test_the_live_view_shows_each_camera_as_its_own_image(tmp_path):
    import subprocess
    import sys

    from fw.framework.liveview import RerunView
    from fw.framework.messages import Message

    rrd = tmp_path / "two.rrd"
    view = RerunView(str(rrd), "ep", ["safe", "DIS"], 0.5)
    for k in range(3):
        view.message(Message(0.1 * k, "frames", np.full((8, 8, 3), 40 * k, np.uint8)))
        view.message(Message(0.1 * k, "frames.wrist", np.full((6, 6, 3), 50 * k, np.uint8)))
        view.message(Message(0.1 * k, "gripper", np.zeros(2)))
    view.close({"detected_at": None})
    shown = subprocess.run(
        [str(Path(sys.executable).parent / "rerun"), "rrd", "print", "--verbose", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert shown.returncode == 0, shown.stderr
    assert "/camera_wrist" in shown.stdout and "/camera" in shown.stdout.replace("/camera_wrist", "")


def test_a_study_reports_delay_false_alarms_onset_error_and_earliness(saif_set, tmp_path):
    from fw.framework.runner import run

    raw = saif_study(saif_set, {"gru": {"hidden": 16, "layers": 1}})
    raw["train"].update(epochs=40, threads=1)
    raw["evaluate"] = {"online": {"persistence": 2, "after_onset": [0.0, 0.5, 1.0]}}
    raw["protocol"] = {"seeds": 1, "test_size": 0.25}
    result = run(study_from_dict(raw), tracking_uri=f"sqlite:///{tmp_path / 'm.db'}")
    (split,) = result.per_split.values()
    online = split.online
    rows = {r["episode"]: r for r in online["episodes"]}
    dis = [r for r in rows.values() if r["true"] == "DIS"]
    assert dis and all(r["detected"] == "DIS" and r["detected_at"] >= r["onset"] for r in dis)
    block = online["per_class"]["DIS"]
    delays = [r["detected_at"] - r["onset"] for r in dis]
    assert block["delay_s"]["mean"] == pytest.approx(np.mean(delays))
    assert block["delay_s"]["median"] == pytest.approx(np.median(delays))
    assert block["accuracy_at_detection"] == 1.0
    assert block["onset_error_s"]["mean"] <= 0.2
    assert online["false_alarms"]["safe_episodes"] == sum(r["true"] == "safe" for r in rows.values())
    f1 = [p["f1_weighted"] for p in online["earliness"]]
    assert f1 == sorted(f1) and f1[-1] > 0.5  # the longer after the onset, the more is identified
    assert result.extras["online"]["online_DIS_delay_mean_s"]["mean"] == pytest.approx(np.mean(delays))
    assert (Path(result.artifact_uri.replace("file://", "")) / "earliness.png").is_file()


def test_training_on_random_prefixes_labels_the_part_before_the_onset_safe(saif_set):
    raw = saif_study(saif_set, "hmm")
    raw["train"]["prefixes"] = 2
    pipe = Pipeline(compose(study_from_dict(raw)), CLASSES, "safe", seed=0)
    data = open_dataset(saif_set)
    out = pipe.with_prefixes(data.episodes[:4])
    assert len(out) == 12
    for cut in out[4:]:
        whole = next(e for e in data.episodes if cut.id.startswith(e.id + "@"))
        end = float(cut.id.split("@")[1])
        assert all(
            s.times[-1] <= end + 1e-9 or len(s.times) == 1 for s in cut.streams.values() if s.modality != "audio"
        )
        assert cut.label == (whole.label if whole.onset is None or end >= whole.onset else "safe")
    assert [c.id for c in out[4:]] == [c.id for c in pipe.with_prefixes(data.episodes[:4])[4:]]


def test_training_on_cuts_after_the_onset_adds_each_anomaly_cut_there_with_its_class(saif_set):
    raw = saif_study(saif_set, "hmm")
    raw["train"]["onset_prefixes"] = [0.1, 0.3]
    pipe = Pipeline(compose(study_from_dict(raw)), CLASSES, "safe", seed=0)
    eps = open_dataset(saif_set).episodes[:6]
    out = pipe.with_prefixes(eps)
    anomalous = [e for e in eps if e.label != "safe" and e.onset is not None]
    assert anomalous and len(out) == len(eps) + 2 * len(anomalous)
    for cut, (ep, d) in zip(out[len(eps) :], [(e, d) for e in anomalous for d in (0.1, 0.3)]):
        assert cut.id == f"{ep.id}@{ep.onset + d:.3f}" and cut.label == ep.label and cut.onset == ep.onset
        assert all(s.times[-1] <= ep.onset + d + 1e-9 for s in cut.streams.values() if s.modality != "audio")
    with pytest.raises(FwError, match="no anomalous training episode has an onset"):
        pipe.with_prefixes([e for e in eps if e.label == "safe"])
    raw["train"]["onset_prefixes"] = [0.1, 500.0]
    late = Pipeline(compose(study_from_dict(raw)), CLASSES, "safe", seed=0)
    with pytest.raises(FwError, match="500 s is past the end of every anomalous training episode"):
        late.with_prefixes(eps)


def test_fw_predict_gives_the_onset_of_a_per_step_model(saif_set, tmp_path, fw):
    raw = saif_study(saif_set, {"gru": {"hidden": 16, "layers": 1}})
    raw["train"].update(epochs=40, threads=1)
    pipe, test = _trained(raw, saif_set)
    model = pipe.save(tmp_path / "model")
    ep = next(e for e in test if e.label == "DIS")
    code, out, err = fw("predict", model, saif_set / "episodes" / ep.id, "--json")
    assert code == 0, err
    (row,) = json.loads(out)
    assert row["class"] == "DIS" and abs(row["onset"] - ep.onset) <= 0.2


def test_a_rosbag_source_gives_the_bags_messages_in_time_order_to_fw_monitor(fw, tmp_path):
    from test_import import recording, write_bag, write_map
    from fw.framework.episodes import Episode, Stream
    from fw.framework.registry import load_registry

    rec = recording(np.random.default_rng(3))
    bag = write_bag(tmp_path / "run07.bag", 1, rec)
    bag_map = write_map(tmp_path)
    source = load_registry().build("source", "rosbag", {"path": str(bag), "map": str(bag_map)})
    live = source.open({"modalities": ["wrench", "gripper"]})
    msgs = list(live.messages)
    assert [m.t for m in msgs] == sorted(m.t for m in msgs)
    assert sum(m.modality == "wrench" for m in msgs) == len(rec["wrench"]) and live.label == "DIS"
    t0 = min(ns for items in rec.values() for ns, _ in items)
    wrench = [m for m in msgs if m.modality == "wrench"]
    np.testing.assert_allclose([m.t for m in wrench], [(ns - t0) / 1e9 for ns, _ in rec["wrench"]])
    np.testing.assert_array_equal(np.stack([m.data for m in wrench]), [v for _, v in rec["wrench"]])
    # a model of the wrench stream watches the bag
    rng = np.random.default_rng(0)
    with DatasetWriter(tmp_path / "ft", "ft", ["safe", "DIS"], "safe") as w:
        for i in range(8):
            label = ["safe", "DIS"][i % 2]
            values = rng.normal(size=(40, 6)) + (2.0 if label == "DIS" else 0.0)
            w.add(
                Episode(
                    f"e{i}",
                    label,
                    {
                        "wrench": Stream(
                            "wrench", np.arange(40) * 0.01, values, columns=["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
                        )
                    },
                )
            )
    raw = {
        "name": "ft",
        "data": {"source": "episodes", "params": {"path": str(tmp_path / "ft")}},
        "streams": {"ft": {"modality": "wrench", "encoders": ["pool"]}},
        "head": "logreg",
    }
    pipe, _ = _trained(raw, tmp_path / "ft")
    model = pipe.save(tmp_path / "model")
    code, out, err = fw(
        "monitor",
        model,
        "--source",
        "rosbag",
        bag,
        "--map",
        bag_map,
        "--out",
        tmp_path / "mon",
        "--speed",
        "max",
        "--tick",
        "0.05",
    )
    assert code == 0, err
    rows = [json.loads(line) for line in (tmp_path / "mon" / "run07.jsonl").read_text().splitlines()]
    assert len(rows) >= 5 and all("probs" in r for r in rows)


@pytest.mark.parametrize(
    "seed,label,first_fails,camera,extra",
    [
        (4, "DIS", False, None, {}),
        (1, "OTA", True, None, {}),
        (4, "DIS", False, "workspace", {}),
        (4, "DIS", False, None, {"workspace": 24}),
    ],
)  # a second camera, as the model's training set had
def test_the_live_sim_acts_out_the_episode_fw_data_simulate_gives_for_its_seed_and_class(
    seed, label, first_fails, camera, extra, monkeypatch
):
    from dataclasses import replace

    from fw.framework.registry import load_registry
    from fw.plugins.datasets import sim
    from fw.plugins.datasets.sim import tasks

    made = []  # the rehearsal is the simulator's own attempt loop: what it made is the offline episode
    real = sim.simulate_episode
    configs = []
    monkeypatch.setattr(sim, "simulate_episode", lambda *a: configs.append(a[0]) or made.append(real(*a)) or made[-1])
    if first_fails:  # the physics of the first attempt ends otherwise: the simulator tries a second attempt seed
        task, calls = tasks.TASK_OF[label], []
        act = tasks.TASKS[task]

        def once_wrong(world, rng, intent):
            calls.append(1)
            outcome = act(world, rng, intent)
            return replace(outcome, label="safe", onset=None) if len(calls) == 1 else outcome

        monkeypatch.setitem(tasks.TASKS, task, once_wrong)
    params = {"seed": seed, "label": label, "image_size": 32, **({"camera": camera} if camera else {})}
    hints = {
        "classes": ["safe", "DIS", "OTA"],
        **({"data": {"source": "sim-tabletop", "params": {"extra_cameras": extra}}} if extra else {}),
    }
    live = load_registry().build("source", "sim", params).open(hints)
    msgs = list(live.messages)
    ((offline, info),) = made
    assert [c.camera for c in configs] == [camera or "head"]
    assert info["attempts"] == (2 if first_fails else 1) and live.meta["rehearsed"] == info["outcomes"]
    assert live.meta["attempt"] == info["attempts"] - 1
    assert live.label == offline.label == label and live.onset == pytest.approx(offline.onset)
    assert [m.t for m in msgs] == sorted(m.t for m in msgs)
    assert (
        {m.modality for m in msgs}
        == set(offline.streams)
        == {"frames", "audio", "gripper", "symbols", *(f"frames.{c}" for c in extra)}
    )
    for modality in ("frames", "gripper", "symbols", *(f"frames.{c}" for c in extra)):
        got = [m for m in msgs if m.modality == modality]
        want = offline.streams[modality]
        np.testing.assert_allclose([m.t for m in got], want.times)
    for modality in ("frames", *(f"frames.{c}" for c in extra)):
        np.testing.assert_array_equal(
            np.stack([m.data for m in msgs if m.modality == modality]), np.stack(list(offline.streams[modality].data))
        )
    np.testing.assert_allclose(
        np.stack([m.data for m in msgs if m.modality == "gripper"]), offline.streams["gripper"].data
    )
    assert [m.data for m in msgs if m.modality == "symbols"] == list(offline.streams["symbols"].data)
    audio = np.concatenate([m.data for m in msgs if m.modality == "audio"])
    want = np.asarray(offline.streams["audio"].data)
    assert abs(len(audio) - len(want)) < 0.1 * 16000  # the same length, give or take the microphone's start
    rms = lambda x: float(np.sqrt(np.mean(x.astype(np.float64) ** 2)))
    assert 0.5 < rms(audio) / rms(want) < 2.0  # the same sources of sound, other noise draws


def test_the_live_sim_refuses_a_model_that_reads_what_it_does_not_record():
    from fw.framework.errors import DataError
    from fw.framework.registry import load_registry

    two = {"data": {"source": "sim-tabletop", "params": {"extra_cameras": {"workspace": 24}}}}
    sim = load_registry().build("source", "sim", {"seed": 4, "image_size": 16})
    assert sim.sim_config({**two, "modalities": ["frames", "frames.workspace"]}).extra_cameras == {"workspace": 24}
    with pytest.raises(DataError, match="reads frames.workspace, which the simulator does not record"):
        sim.sim_config({"modalities": ["frames", "frames.workspace"]})  # a model of a hand-made two-camera set
    with pytest.raises(DataError, match="leave --camera out"):
        load_registry().build("source", "sim", {"camera": "workspace"}).sim_config({**two, "modalities": ["frames"]})


def test_the_live_sim_with_a_named_attempt_needs_no_rehearsal(monkeypatch):
    from fw.framework.registry import load_registry
    from fw.plugins.datasets import sim

    monkeypatch.setattr(sim, "simulate_episode", lambda *a: pytest.fail("rehearsed"))
    source = load_registry().build("source", "sim", {"seed": 4, "label": "DIS", "image_size": 16, "attempt": 0})
    live = source.open({"classes": ["safe", "DIS"]})
    first = next(iter(live.messages))
    live.close()
    assert live.meta["attempt"] == 0 and "rehearsed" not in live.meta and first.t >= 0
