"""sim-tabletop's difficulty levels: standard is sim v7 unchanged, hard builds other scenes."""

from __future__ import annotations

import numpy as np
import pytest

from fw.plugins.datasets.sim import SimConfig, simulate_episode
from fw.plugins.datasets.sim.difficulty import LEVELS, STANDARD, noise_at
from fw.plugins.datasets.sim.interpreter import InterpreterNoise
from test_draws import DRAWS_STUDY, write

SMALL = {"image_size": 32, "audio_rate": 8000, "interpreter": "realistic"}


def test_standard_keeps_the_cache_keys_of_sim_v7():
    # the 249-episode set of the chapter 6 studies, simulated before the levels existed
    assert (
        SimConfig(
            episodes=249, seed=0, proportions="table-6.1", image_size=128, interpreter="realistic", workers=2
        ).content_key()
        == "fb1612533b0ba9d0"
    )
    assert (
        SimConfig(
            episodes=249,
            seed=0,
            proportions="table-6.1",
            image_size=128,
            interpreter="realistic",
            difficulty="standard",
        ).content_key()
        == "fb1612533b0ba9d0"
    )
    keys = {SimConfig(episodes=249, difficulty=level).content_key() for level in LEVELS}
    assert len(keys) == 3


def test_standard_noise_is_the_noise_model_itself_and_hard_has_more():
    noise = InterpreterNoise()
    assert noise_at(noise, STANDARD) is noise
    hard, easy = noise_at(noise, LEVELS["hard"]), noise_at(noise, LEVELS["easy"])
    assert hard.miss_rate > noise.miss_rate and hard.xy_noise > noise.xy_noise and hard.min_visible > noise.min_visible
    assert easy.miss_rate == 0 and easy.spurious_unknown == 0 and easy.latency == noise.latency


def _objects(episode) -> int:
    return len([n for n in episode.meta["objects"] if n.startswith("distractor")])


def test_a_standard_episode_is_what_it_was_and_hard_builds_another_scene():
    standard, _ = simulate_episode(SimConfig(seed=3, **SMALL), 0, "LOC")
    again, _ = simulate_episode(SimConfig(seed=3, difficulty="standard", **SMALL), 0, "LOC")
    assert np.array_equal(np.asarray(standard.streams["gripper"].data), np.asarray(again.streams["gripper"].data))
    assert standard.streams["symbols"].data == again.streams["symbols"].data
    hard, info = simulate_episode(SimConfig(seed=3, difficulty="hard", **SMALL), 0, "LOC")
    assert 1 <= _objects(standard) <= 2 and 3 <= _objects(hard) <= 4
    easy, _ = simulate_episode(SimConfig(seed=3, difficulty="easy", **SMALL), 0, "LOC")
    assert _objects(easy) == 0
    assert hard.label in ("LOC", "safe") and info["attempts"] >= 1


def test_plugins_list_the_levels(fw):
    code, out, _ = fw("plugins", "--kind", "dataset")
    flat = " ".join(out.split())
    assert code == 0 and "difficulty" in flat and "hard" in flat


@pytest.mark.parametrize("value", ["extreme", "3", "[hard]"])
def test_an_unknown_level_is_one_line(fw, tmp_path, value):
    code, _, err = fw("validate", write(tmp_path, DRAWS_STUDY), "--set", f"data.params.difficulty={value}")
    assert code == 3 and "difficulty" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
