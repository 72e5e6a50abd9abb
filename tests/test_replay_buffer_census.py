"""benchmarks/replay_buffer_census.py: a run folder's exploration figures count every reward written to its replay
buffer (not a sample's n-step returns), and read α and π from its checkpoint."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny import tiny_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from replay_buffer_census import census


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny run's checkpoint whose buffer holds one arrival at the true target and two steps on the false one."""
    model = tiny_model(seed=0, n_steps=3, gamma=0.9)
    model.learn(40)
    buffer = model.replay_buffer
    buffer.rewards[: buffer.pos] = 0.0
    buffer.rewards[10, 0], buffer.rewards[20, 0], buffer.rewards[21, 0] = 100.0, -100.0, -100.0
    folder = tmp_path_factory.mktemp("run")
    model.save(folder / "model.zip")
    model.save_replay_buffer(folder / "replay_buffer.pkl")
    return folder, model


def test_the_targets_are_counted_over_every_transition_written(run_dir):
    folder, model = run_dir
    figures = census(folder, samples=64, seed=0)
    assert figures["transitions"] == model.replay_buffer.pos == 40
    assert figures["reached_target"] == 1 and figures["false_target"] == 2
    assert figures["share_reached_target"] == pytest.approx(1 / 40)
    assert figures["reward_mean"] == pytest.approx(-100 / 40)
    assert figures["alpha"] == pytest.approx(math.exp(float(model.log_ent_coef.detach())), rel=1e-6)
    assert figures["samples"] == 64 and figures["pi_std"] > 0 and 0 <= figures["pi_abs_mean_action"] <= 1


def test_the_sample_is_seeded(run_dir):
    folder, _ = run_dir
    assert census(folder, 32, seed=3) == census(folder, 32, seed=3)
    assert census(folder, 32, seed=3)["log_pi"] != census(folder, 32, seed=4)["log_pi"]


def test_a_folder_without_a_replay_buffer_is_refused(run_dir, tmp_path):
    folder, _ = run_dir
    (tmp_path / "model.zip").write_bytes((folder / "model.zip").read_bytes())
    with pytest.raises(FileNotFoundError, match=r"replay_buffer\.pkl not found"):
        census(tmp_path, 16, 0)
    assert np.isfinite(census(folder, 16, 0)["log_pi"])


def test_load_run_reads_the_checkpoint_with_or_without_its_buffer(run_dir, tmp_path):
    """``_results.load_run`` (census, shared_pass_gradients.py and the Reacher probes): the saved weights, and the saved
    buffer only when asked for; a folder without the checkpoint is refused by name."""
    import torch as th
    from _results import load_run

    folder, model = run_dir
    with_buffer, without = load_run(folder, with_buffer=True), load_run(folder)
    assert with_buffer.replay_buffer.pos == model.replay_buffer.pos == 40
    assert np.array_equal(with_buffer.replay_buffer.rewards, model.replay_buffer.rewards)
    assert without.replay_buffer.buffer_size == 1 and without.replay_buffer.pos == 0
    for loaded in (with_buffer, without):
        for name, value in model.policy.state_dict().items():
            assert th.equal(loaded.policy.state_dict()[name], value), name
    with pytest.raises(FileNotFoundError, match=r"model\.zip not found"):
        load_run(tmp_path)
