"""The detector kind: each built-in detector fits, scores online as offline, saves and reloads; the calibration
keeps its false-alarm budget on safe episodes it never saw; an out-of-tree detector passes the conformance suite;
the monitor stops the simulated arm at a detection."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import TESTS, fw_subprocess, install_fake_distribution

from fw.framework.compose import compose
from fw.framework.detection import scores_of, threshold_for
from fw.framework.episodes import Episode, Stream
from fw.framework.dataformat import open_dataset
from fw.framework.datawriter import DatasetWriter
from fw.framework.messages import LiveEpisode, episode_messages
from fw.framework.monitor import OnlineSettings, run_online
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import study_from_dict

CLASSES = ["safe", "DIS"]


def gripper_episode(i: int, label: str, rng: np.random.Generator) -> Episode:
    """4 s of a grasp at 20 Hz: the opening closes on the object at about 1 s; a DIS episode's object is taken at its
    onset (2-2.5 s) and the fingers close on nothing, the force drops."""
    t = np.arange(80) * 0.05 + rng.uniform(0, 0.02)
    grasp = rng.uniform(0.8, 1.2)
    opening = np.where(t < grasp, 0.08, 0.04) + rng.normal(0, 0.004, len(t))
    force = np.where(t < grasp, 0.0, 8.0) + rng.normal(0, 0.8, len(t))
    onset = None
    if label == "DIS":
        onset = float(rng.uniform(2.0, 2.5))
        after = t >= onset
        opening[after] = 0.005 + rng.normal(0, 0.004, after.sum())
        force[after] = rng.normal(0, 0.8, after.sum())
    data = np.stack([opening, force, np.full(len(t), 0.3)], axis=1)
    return Episode(
        f"g{i:03d}", label, {"gripper": Stream("gripper", t, data, columns=["opening", "force", "laser"])}, onset=onset
    )


@pytest.fixture(scope="module")
def grip_set(tmp_path_factory) -> Path:
    rng = np.random.default_rng(5)
    root = tmp_path_factory.mktemp("detect") / "set"
    with DatasetWriter(root, "grip", CLASSES, "safe") as w:
        for i in range(60):
            w.add(gripper_episode(i, "DIS" if i % 4 == 3 else "safe", rng))
    return root


def _study(root: Path, detector, budget: float = 0.1) -> dict:
    return {
        "name": "grip-detect",
        "data": {"source": "episodes", "params": {"path": str(root)}},
        "streams": {
            "gripper": {
                "modality": "gripper",
                "encoders": [
                    {"channels": {"names": ["opening", "force"]}},
                    "standardize",
                    {"pool": {"stats": ["mean", "min"]}},
                ],
            }
        },
        "head": "logreg",
        "detect": {"detector": detector, "false_alarms": budget, "folds": 4},
        "evaluate": {"online": {"tick": 0.1}},
    }


DETECTORS = [
    "hmm-monitor",
    {"phase-knn": {"tolerance": 5}},
    "onset-classifier",
    {"lstm-vae": {"window": 5, "hidden": 8, "latent": 2, "epochs": 8}},
    {"onset-classifier": {"smooth": 4}},
]


def _fitted(root: Path, detector, budget: float = 0.1) -> tuple[Pipeline, list[Episode]]:
    data = open_dataset(root)
    pipe = Pipeline(compose(study_from_dict(_study(root, detector, budget))), data.classes, data.safe_class, seed=0)
    pipe.fit(data.episodes[:40])
    return pipe, data.episodes[40:]


@pytest.mark.parametrize(
    "detector", DETECTORS, ids=["hmm-monitor", "phase-knn", "onset-classifier", "lstm-vae", "onset-smoothed"]
)
def test_each_detector_scores_online_as_offline_saves_reloads_and_detects(grip_set, tmp_path, detector):
    pipe, test = _fitted(grip_set, detector)
    cal = pipe.detection.calibration
    refit = cal["detector_fit"] == "refit"
    assert cal["held_out_episodes"] == (30 if refit else 8)  # the 30 safe of 40 each held out once, or fold 0
    assert cal["method"] == ("empirical" if refit else "gumbel")
    for ep in test[:4]:
        live = LiveEpisode(ep.id, episode_messages(ep), label=ep.label, onset=ep.onset)
        online = run_online(pipe, live, OnlineSettings(tick=0.1), stop_at_detection=False)
        got = np.array([np.nan if r["score"] is None else r["score"] for r in online["ticks"]])
        ((times, offline),) = scores_of(pipe.detection, [ep])
        np.testing.assert_allclose(got, offline, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose([r["t"] for r in online["ticks"]], times)
    pipe.save(tmp_path / "model")
    doc = json.loads((tmp_path / "model" / "detector.json").read_text())
    assert doc["threshold"] == pipe.detection.threshold and doc["calibration"]["method"] == cal["method"]
    back = Pipeline.load(tmp_path / "model", lambda raw: compose(study_from_dict(raw)))
    assert back.detection.threshold == pipe.detection.threshold
    for (_, a), (_, b) in zip(scores_of(pipe.detection, test[:3]), scores_of(back.detection, test[:3])):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    # the taken object is seen: most DIS test episodes raise an alarm after their onset, few safe ones do
    found, false = 0, 0
    for ep, (times, s) in zip(test, scores_of(pipe.detection, test)):
        alarm = np.flatnonzero(s >= pipe.detection.threshold)
        if ep.label == "DIS":
            found += len(alarm) > 0 and times[alarm[0]] >= ep.onset
        else:
            false += len(alarm) > 0
    assert found >= 4 and false <= 3, (found, false)


def test_a_smoothed_onset_classifier_scores_the_mean_of_its_last_ticks(grip_set):
    one, test = _fitted(grip_set, "onset-classifier")
    four, _ = _fitted(grip_set, {"onset-classifier": {"smooth": 4}})
    ((_, raw),) = scores_of(one.detection, test[:1])
    ((_, smooth),) = scores_of(four.detection, test[:1])
    want = [raw[i - 3 : i + 1].mean() if i >= 3 else np.nan for i in range(len(raw))]  # no score while warming up
    np.testing.assert_allclose(smooth, want, rtol=1e-9, atol=1e-9)
    assert four.detection.threshold != one.detection.threshold  # calibrated on the smoothed scores


def test_a_detector_state_that_does_not_fit_its_streams_is_refused_at_load_in_one_line(grip_set, tmp_path):
    from fw.framework.errors import DataError

    pipe, _ = _fitted(grip_set, "onset-classifier")
    pipe.save(tmp_path / "model")
    npz = tmp_path / "model" / "detector.npz"
    with np.load(npz) as arrays:
        state = {k: arrays[k] for k in arrays.files}
    key = next(k for k in state if k.endswith("coef"))
    state[key] = np.concatenate([state[key], state[key]])  # another model's, twice as wide
    np.savez(npz, **state)
    with pytest.raises(DataError, match="does not take the 4-wide rows its streams give"):
        Pipeline.load(tmp_path / "model", lambda raw: compose(study_from_dict(raw)))


def test_on_detect_refuses_shell_syntax_it_would_pass_as_arguments():
    from fw.framework.cli import _DetectCommand
    from fw.framework.errors import FwError

    for command in ("touch stopped; env", "echo a > f", "a | b", "a && b"):
        with pytest.raises(FwError, match="runs without a shell"):
            _DetectCommand(command, None)
    assert _DetectCommand("sh -c 'touch stopped; env > f'", None).argv[0] == "sh"


def test_the_calibrated_threshold_keeps_the_false_alarm_budget_on_unseen_safe_episodes(tmp_path):
    rng = np.random.default_rng(9)
    root = tmp_path / "many"
    with DatasetWriter(root, "grip", CLASSES, "safe") as w:
        for i in range(80):
            w.add(gripper_episode(i, "DIS" if i % 8 == 7 else "safe", rng))
    data = open_dataset(root)
    budget = 0.05
    pipe = Pipeline(
        compose(study_from_dict(_study(root, {"phase-knn": {"tolerance": 5}}, budget))),
        data.classes,
        data.safe_class,
        seed=0,
    )
    pipe.fit(data.episodes)
    cal = pipe.detection.calibration
    assert cal["held_out_episodes"] == 70 and cal["method"] == "empirical"  # 70 >= 1 / 0.05 - 1
    fresh = [gripper_episode(1000 + i, "safe", np.random.default_rng(100 + i)) for i in range(100)]
    alarms = sum(bool((s >= pipe.detection.threshold).any()) for _, s in scores_of(pipe.detection, fresh))
    # conformal: at most the budget in expectation; 100 draws: 11 or more would be beyond 3 standard errors
    assert alarms <= 11, alarms


def test_a_held_out_safe_episode_reaches_neither_the_detector_nor_its_encoders_before_it_is_scored(
    grip_set, monkeypatch
):
    import fw.framework.detection as detection

    fits: list[set[str]] = []
    real = detection._fit_encoders

    def spy(streams, episodes, *rest, **named):
        fits.append({e.id for e in episodes})
        return real(streams, episodes, *rest, **named)

    monkeypatch.setattr(detection, "_fit_encoders", spy)
    pipe, _ = _fitted(grip_set, "hmm-monitor")
    train = open_dataset(grip_set).episodes[:40]
    safe = {e.id for e in train if e.label == "safe"}
    final, *folds = fits
    # the fit on every fit episode (hmm-monitor: each to its onset), then one per calibration fold
    assert len(folds) == 4 and final == {e.id for e in train}
    held = [final - f for f in folds]  # what each fold's encoders were not fitted on: that fold's safe episodes
    assert all(h and h <= safe for h in held) and set().union(*held) == safe and sum(map(len, held)) == len(safe)
    assert pipe.detection.calibration["held_out_episodes"] == len(safe)


def test_a_fold_reuses_the_outputs_of_encoders_it_fits_alike_and_gets_the_rows_it_would_compute(grip_set, monkeypatch):
    import fw.framework.detection as detection

    reused, _ = _fitted(grip_set, "onset-classifier")  # channels comes out alike in every fold, standardize not
    monkeypatch.setattr(detection, "_same_state", lambda a, b: False)  # every fold computes every output itself
    computed, _ = _fitted(grip_set, "onset-classifier")
    assert reused.detection.calibration["maxima"] == computed.detection.calibration["maxima"]
    assert reused.detection.threshold == computed.detection.threshold


def test_threshold_for_takes_the_conformal_quantile_or_a_gumbel_beyond_every_maximum():
    m = np.arange(1.0, 101.0)
    value, method = threshold_for(m, 0.05)
    assert method == "empirical" and 96.0 < value <= 96.0 + 1e-9  # ceil(101 * 0.95) = 96th of 100
    value, method = threshold_for(np.array([1.0, 2.0, 3.0]), 0.02)
    assert method == "gumbel" and value > 3.0


def test_a_probability_detector_without_a_threshold_of_its_own_is_refused(grip_set):
    from fw.framework.errors import FwError
    from fw.framework.registry import load_registry
    from fw.plugins.detectors.rule import ProbabilityRule, RuleConfig

    class Silent(ProbabilityRule):
        def threshold(self):
            return None

    data = open_dataset(grip_set)
    plan = compose(study_from_dict({**_study(grip_set, "probability-rule"), "detect": "probability-rule"}))
    assert plan.detect.reads == "probabilities" and not plan.detect.streams
    pipe = Pipeline(plan, data.classes, data.safe_class)
    pipe.fit(data.episodes[:40])
    assert pipe.detection.threshold == 0.8 and pipe.detection.calibration["method"] == "own"
    registry = load_registry()
    if "silent-rule" not in {c.name for c in registry}:
        registry.add(
            "detector", "silent-rule", Silent, config=RuleConfig, tags={"input": "probabilities", "fit_on": "all"}
        )
    plan = compose(study_from_dict({**_study(grip_set, "probability-rule"), "detect": "silent-rule"}), registry)
    with pytest.raises(FwError, match="gives no threshold"):
        Pipeline(plan, data.classes, data.safe_class).fit(data.episodes[:40])


def test_an_out_of_tree_detector_passes_fw_plugins_check(tmp_path):
    site = install_fake_distribution(
        tmp_path / "site",
        "fw-extra-detector",
        {"extra-det": "fw_extra_detector"},
        TESTS / "plugin_pkg" / "fw_extra_detector",
    )
    result = fw_subprocess("plugins", "--check", "extra-cusum", env={"PYTHONPATH": str(site)})
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.splitlines()
    assert any(line.startswith("ok   detector extra-cusum: an anomalous execution scores higher") for line in lines)
    assert lines[-1] == "7 checks of 1 components: 7 hold, 0 fail, 0 skipped"


def test_the_monitor_stops_the_simulated_arm_at_the_detection(tmp_path):
    """A model trained on a small simulated set; its detector's threshold set so low that the first tick alarms:
    the sim source halts the arm there and the summary and the PNG say so."""
    sim = tmp_path / "sim"
    out = fw_subprocess(
        "data",
        "simulate",
        "--out",
        sim,
        "--episodes",
        "6",
        "--classes",
        "safe",
        "DIS",
        "--seed",
        "4",
        "--image-size",
        "16",
        "--workers",
        "1",
    )
    assert out.returncode == 0, out.stderr
    data = open_dataset(sim)
    study = study_from_dict(
        {
            "name": "sim-detect",
            "data": {"source": "episodes", "params": {"path": str(sim)}},
            "streams": {
                "gripper": {
                    "modality": "gripper",
                    "encoders": [{"channels": {"names": ["opening", "force"]}}, "standardize", "pool"],
                }
            },
            "head": "logreg",
            "detect": {"detector": {"phase-knn": {"tolerance": 5}}, "folds": 2},
        }
    )
    pipe = Pipeline(compose(study), data.classes, data.safe_class)
    pipe.fit(data.episodes)
    pipe.detection.threshold = -1.0  # every tick alarms: the first one stops the arm
    from fw.framework.registry import load_registry

    source = load_registry().build("source", "sim", {"seed": 2, "label": "safe", "image_size": 16, "attempt": 0})
    live = source.open({"classes": pipe.classes, "modalities": ["gripper"], "data": study.data.model_dump()})
    result = run_online(pipe, live, OnlineSettings(tick=0.1))
    summary = result["summary"]
    assert summary["detected"] and summary["detected_at"] == pytest.approx(0.1)
    halted = summary["halted"]
    assert halted["halted_at"] is not None and halted["halted_at"] >= 0.1
    assert halted["joint_speed_after"] < 0.05  # the arm stands still
    from fw.framework.monitor import timeline_png

    png = timeline_png(result["ticks"], summary, pipe.classes, tmp_path / "t.png")
    assert png.stat().st_size > 1000


def test_a_detector_whose_tick_gives_no_number_is_named_in_one_line(grip_set):
    from fw.framework.errors import ComponentError

    pipe, test = _fitted(grip_set, "onset-classifier")

    class Broken:
        def push(self, row):
            return "high"

    pipe.detection.detector.online = lambda: Broken()
    live = LiveEpisode(test[0].id, episode_messages(test[0]), label=test[0].label, onset=test[0].onset)
    with pytest.raises(ComponentError, match=r"detector 'onset-classifier' gave str 'high' for the tick at"):
        run_online(pipe, live, OnlineSettings(tick=0.1), stop_at_detection=False)


def test_detectors_as_rows_of_one_comparison_are_paired_and_pictured(grip_set, tmp_path, capsys):
    from fw.framework.comparison import online_significance, run_variants

    raw = _study(grip_set, "onset-classifier")
    raw.update(
        protocol={"split": "holdout", "test_size": 0.3, "seeds": 3},
        tracking={"uri": f"sqlite:///{tmp_path}/mlflow.db"},
        variants={"onset": {}, "nearest": {"detect.detector": {"phase-knn": {"tolerance": 5}}}},
    )
    result = run_variants(study_from_dict(raw))
    assert set(result.rows) == {"onset", "nearest"}
    best, tests = online_significance(result.rows)
    assert best in result.rows and set(tests) == set(result.rows) - {best}
    assert all(0 < t["p"] <= 1 for t in tests.values())
    assert "paired over the splits against the best row" in capsys.readouterr().out
    run = result.rows[best].artifact_uri.replace("file://", "")
    parent = Path(run).parents[1] / result.run_id / "artifacts"
    for picture in ("online.png", "earliness.png", "comparison.png"):
        assert (parent / picture).stat().st_size > 10_000, picture
