"""The benchmark scripts' checkpoints: a resumed part draws fresh episodes, and a checkpoint's files are replaced together."""

import sys
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from tiny import tiny_model

from sb3_dualsmc import DualSMC

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _results import load_for_resume, part_seed, save_together

ENV = "dualsmc_envs:FloorPositioning-v0"


def _env(seed: int):
    return make_vec_env(ENV, n_envs=1, seed=seed, env_kwargs={"max_episode_steps": 200})


def test_a_resumed_part_starts_fresh_episodes_where_sb3s_load_replays_the_first_parts(tmp_path: Path) -> None:
    model = tiny_model(_env(0), seed=0)
    model.learn(20)  # transition 0 holds the first part's first start state
    model.save(tmp_path / "model.zip")
    first_start = model.replay_buffer.states[0, 0].copy()

    replayed = DualSMC.load(tmp_path / "model.zip", env=_env(1))  # SB3 reseeds the env with the saved seed 0
    replayed.learn(1, reset_num_timesteps=False)
    np.testing.assert_allclose(replayed.replay_buffer.states[0, 0], first_start)

    resumed = load_for_resume(DualSMC, tmp_path / "model.zip", _env(1), seed=1)
    resumed.learn(1, reset_num_timesteps=False)
    assert not np.allclose(resumed.replay_buffer.states[0, 0], first_start)
    again = load_for_resume(DualSMC, tmp_path / "model.zip", _env(1), seed=1)
    again.learn(1, reset_num_timesteps=False)
    np.testing.assert_allclose(again.replay_buffer.states[0, 0], resumed.replay_buffer.states[0, 0])  # reproducible


def test_a_checkpoint_interrupted_while_writing_keeps_the_previous_files(tmp_path: Path) -> None:
    model_path, curve_path = tmp_path / "model.bin", tmp_path / "curve.json"
    save_together([(lambda p: p.write_bytes(b"model 1"), model_path), ("curve 1", curve_path)])

    def killed(path: Path) -> None:
        path.write_bytes(b"half a mod")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        save_together([(lambda p: p.write_bytes(b"model 2"), model_path), (killed, curve_path)])
    assert model_path.read_bytes() == b"model 1" and curve_path.read_text() == "curve 1"
    save_together([(lambda p: p.write_bytes(b"model 2"), model_path), ("curve 2", curve_path)])
    assert model_path.read_bytes() == b"model 2" and curve_path.read_text() == "curve 2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curve.json", "model.bin"]  # no temporary left behind


def test_resumed_parts_of_neighbouring_seeds_do_not_share_seeds() -> None:
    # the first part keeps the run's seed; resumed parts get seeds mixed from (seed, resumes), reproducibly, so that
    # seed 0's first resumed part no longer replays seed 1's first part (seed + resumes did)
    assert part_seed(3, 0) == 3
    parts = {(seed, resumes): part_seed(seed, resumes) for seed in range(5) for resumes in range(6)}
    assert len(set(parts.values())) == len(parts)
    assert part_seed(0, 1) not in range(5) and part_seed(0, 1) == part_seed(0, 1)
    assert all(0 <= s < 2**31 for s in parts.values())


@pytest.mark.parametrize("rollout_boundary", [True, False])
def test_the_wall_clock_budget_stops_an_on_policy_run_between_rollouts(monkeypatch, rollout_boundary: bool) -> None:
    # a clock that reads one "second" per env step taken; a 20 s budget expires in the second 16-step rollout
    import baselines_floor
    from sb3_contrib import RecurrentPPO

    model = RecurrentPPO("MlpLstmPolicy", _env(0), n_steps=16, batch_size=16, n_epochs=1, seed=0)
    monkeypatch.setattr(baselines_floor.time, "perf_counter", lambda: float(model.num_timesteps))
    model.learn(10_000, callback=baselines_floor.WallClockBudget(20, rollout_boundary=rollout_boundary))
    if rollout_boundary:  # both rollouts collected and trained, then one dropped step of the third
        assert (model._n_updates, model.num_timesteps) == (2, 33)
    else:  # stopped in the middle of the second rollout, whose steps are never trained on
        assert model._n_updates == 1 and 16 < model.num_timesteps < 32
    # the next chunk continues from the env's observation after the dropped step, not the one before it
    np.testing.assert_array_equal(model._last_obs, model.env.buf_obs[None])


def test_an_off_policy_chunk_hands_the_model_the_envs_last_observation(monkeypatch) -> None:
    import baselines_floor
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", _env(0), learning_starts=5, buffer_size=200, batch_size=8, seed=0)
    monkeypatch.setattr(baselines_floor.time, "perf_counter", lambda: float(model.num_timesteps))
    model.learn(10_000, callback=baselines_floor.WallClockBudget(12))
    assert model.num_timesteps == 12 and model.replay_buffer.pos == 11  # the 12th step is not stored
    np.testing.assert_array_equal(model._last_obs, model.env.buf_obs[None])
    np.testing.assert_array_equal(model._last_original_obs, model.env.buf_obs[None])
