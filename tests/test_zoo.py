"""
RL-Zoo integration: ``python -m sb3_dualsmc train/enjoy/evaluate/multi-seed/check-configs`` through subprocesses, as the
zoo's own tests do, with tiny networks; the callbacks and the loaders in-process (importing rl_zoo3 patches
gymnasium's TimeLimit, so nothing here imports it into the test process).
"""

import csv
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml

from sb3_dualsmc import DualSMC, zoo
from sb3_dualsmc.version import code_version

ENV_ID = "FloorPositioning-v0"
REPO = Path(__file__).resolve().parents[1]
TINY_POLICY = "policy_kwargs:dict(net_arch=[16],lstm_hidden_size=8,lstm_layers=1)"
TINY_DUALSMC = [
    "n_particles:16",
    "n_trajectories:4",
    "planning_horizon:2",
    "top_m:2",
    "buffer_size:1000",
    "learning_starts:50",
    "batch_size:16",
    "exploration_episodes:0.0",  # the floor config explores at random in a fifth of its episodes: keep these planned
    TINY_POLICY,
]
TINY_KWARGS = {
    "n_particles": 16,
    "n_trajectories": 4,
    "planning_horizon": 2,
    "top_m": 2,
    "buffer_size": 1000,
    "learning_starts": 50,
    "batch_size": 16,
    "policy_kwargs": {"net_arch": [16], "lstm_hidden_size": 8, "lstm_layers": 1},
}


def run(*args: str, check: bool = True, timeout: float = 240) -> subprocess.CompletedProcess:
    """``python -m sb3_dualsmc ARGS``, one torch thread (the test machines have two busy cores), no display."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    result = subprocess.run(
        [sys.executable, "-m", "sb3_dualsmc", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )
    if check and result.returncode != 0:
        raise AssertionError(
            f"exit code {result.returncode}\n--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{result.stderr[-3000:]}"
        )
    return result


def logged(stdout: str, key: str) -> list[float]:
    """Every value of ``key`` (e.g. ``filter/ess``) in SB3's stdout tables."""
    group, name = key.split("/")
    values, in_group = [], False
    for line in stdout.splitlines():
        match = re.match(r"\|\s*(\S+?)(/?)\s*\|\s*(\S*)\s*\|", line)
        if not match:
            continue
        label, slash, value = match.groups()
        if slash:
            in_group = label == group
        elif in_group and label == name:
            values.append(float(value))
    return values


# --- train, enjoy, evaluate ---------------------------------------------------------------------------------------
def test_train_then_enjoy_and_evaluate_from_the_log_folder(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    train = run(
        "train", "--algo", "dualsmc", "--env", ENV_ID, "-n", "300", "-f", str(logs), "--seed", "0", "--num-threads", "1",
        "--eval-freq", "150", "--eval-episodes", "2", "--save-freq", "100", "--log-interval", "1",
        "-params", *TINY_DUALSMC,
    )  # fmt: skip
    run_dir = logs / "dualsmc" / f"{ENV_ID}_1"
    for name in (f"{ENV_ID}.zip", "best_model.zip", "rl_model_100_steps.zip", "rl_model_200_steps.zip", "evaluations.npz"):
        assert (run_dir / name).is_file(), f"{name} missing from {sorted(p.name for p in run_dir.iterdir())}"
    # the package's zoo_configs/dualsmc.yml is the default conf file; -params override it
    assert f"Loading hyperparameters from: {zoo.CONFIG_DIR / 'dualsmc.yml'}" in train.stdout
    config = dict(yaml.load((run_dir / ENV_ID / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert config["n_particles"] == 16 and config["resample_every"] == 8 and config["gamma"] == 0.95
    # the evaluation callback records successes (SuccessEvalCallback), the training monitor records is_success
    evaluations = np.load(run_dir / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [150, 300] and evaluations["successes"].shape == (2, 2)
    assert "is_success" in (run_dir / "0.monitor.csv").read_text().splitlines()[1]
    assert "New best success rate!" in train.stdout

    # the belief diagnostics and every loss reach the SB3 logger
    for key in ("filter/ess", "filter/rmse", "filter/proposer_weight_share", "planner/weight_entropy"):
        assert logged(train.stdout, key), f"{key} not logged"
    assert all(1 <= v <= 16 for v in logged(train.stdout, "filter/ess"))
    assert all(0 <= v <= 1 for v in logged(train.stdout, "filter/proposer_weight_share"))
    assert all(0 <= v <= math.log(4) + 1e-6 for v in logged(train.stdout, "planner/weight_entropy"))  # N = 4
    assert logged(train.stdout, "filter/degenerate_weights")
    for loss in ("transition_loss", "reward_loss", "observation_loss", "proposer_loss", "critic_loss", "actor_loss"):
        assert logged(train.stdout, f"train/{loss}"), loss
    assert logged(train.stdout, "train/ent_coef") and logged(train.stdout, "eval/success_rate")

    # enjoy a checkpoint, acting stochastically, rendered (matplotlib, no window here), through a whole episode
    enjoy = run("enjoy", "--algo", "dualsmc", "--env", ENV_ID, "-f", str(logs), "--load-checkpoint", "200",
                "--stochastic", "-n", "205", "--num-threads", "1")  # fmt: skip
    assert f"Loading {run_dir / 'rl_model_200_steps.zip'}" in enjoy.stdout
    assert f"Rendering {ENV_ID} with matplotlib" in enjoy.stdout
    assert re.search(r"Episode Length \d+", enjoy.stdout) and "Success rate:" in enjoy.stdout

    # the held-out protocol on the best model, both modes, JSON
    out = tmp_path / "eval.json"
    evaluate = run("evaluate", "--env", ENV_ID, "-f", str(logs), "--load-best", "--episodes", "6", "--json", str(out))
    report = json.loads(out.read_text())
    assert report["model"] == str(run_dir / "best_model.zip")
    assert report["code"] == code_version()  # the package version and the checkout's commit behind the figures
    assert set(report["results"]) == {"stochastic", "deterministic"}
    for mode, result in report["results"].items():
        assert result["n_episodes"] == 6 and len(result["episode_lengths"]) == 6
        assert result["deterministic"] == (mode == "deterministic")
        assert result["mean_rmse"] is not None and result["mean_rmse"] > 0
        assert re.search(rf"^{mode}\s+{100 * result['success_rate']:.1f} %", evaluate.stdout, re.M)


def test_a_model_loaded_for_inference_has_a_tiny_replay_buffer(tmp_path: Path) -> None:
    model = DualSMC("MlpPolicy", ENV_ID, seed=0, **TINY_KWARGS)
    model.save(tmp_path / "model")
    path = str(tmp_path / "model.zip")
    assert DualSMC.load(path).replay_buffer.buffer_size == 1000  # what plain loading allocates
    for loaded in (zoo.load_for_inference(DualSMC, path), zoo._inference_class(DualSMC).load(path)):
        assert loaded.replay_buffer.buffer_size == 1 and loaded.replay_buffer.particles.shape[0] == 1
        assert type(loaded) is DualSMC
        obs, _ = gym.make(ENV_ID).reset(seed=0)
        action, state = loaded.predict(obs, deterministic=True)
        assert action.shape == (2,) and state[0].shape == (1, 16, 2)


# --- hyperparameter search --------------------------------------------------------------------------------------------
def test_optimize_two_trials_in_a_shared_storage_then_train_with_a_trial(tmp_path: Path) -> None:
    storage = tmp_path / "study.log"
    run(
        "train", "--algo", "dualsmc", "--env", ENV_ID, "-optimize", "--n-trials", "2", "-n", "200",
        "--n-evaluations", "1", "--eval-episodes", "2", "--sampler", "random", "--pruner", "none", "--no-optim-plots",
        "--storage", str(storage), "--study-name", "floor", "-f", str(tmp_path), "--seed", "0", "--num-threads", "1",
        "-params", "n_particles:16", "buffer_size:1000", "learning_starts:50", TINY_POLICY,
    )  # fmt: skip
    import optuna

    study = optuna.load_study(
        study_name="floor", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage)))
    )
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE"]
    searched = set(zoo.SEARCH_SPACE) - {"n_particles"} | {"learning_rate"}
    for trial in study.trials:
        assert set(trial.params) == searched  # K was fixed with -params, so it is not searched
        assert trial.params["n_trajectories"] in zoo.SEARCH_SPACE["n_trajectories"]
    (report,) = (tmp_path / "dualsmc").glob("report_*.csv")
    assert len(list(csv.DictReader(report.open()))) == 2

    # a trial's parameters, read back from the shared storage (needs the zoo's converter for dualsmc)
    run("train", "--env", ENV_ID, "--storage", str(storage), "--study-name", "floor", "--trial-id", "1", "-n", "60",
        "--eval-freq", "-1", "-f", str(tmp_path / "logs"), "--num-threads", "1",
        "-params", "n_particles:16", "buffer_size:1000", "learning_starts:50", TINY_POLICY)  # fmt: skip
    config = dict(
        yaml.load((tmp_path / "logs/dualsmc" / f"{ENV_ID}_1" / ENV_ID / "config.yml").read_text(), yaml.UnsafeLoader)
    )
    for name, value in study.trials[1].params.items():
        assert config[name] == value, name


def test_the_sampler_searches_dualsmcs_parameters_but_not_those_fixed_on_the_command_line(monkeypatch) -> None:
    import optuna

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    params = zoo.sample_dualsmc_params(study.ask(), 2, 1, {})
    assert set(params) == set(zoo.SEARCH_SPACE) | {"learning_rate"}
    assert zoo.LEARNING_RATE_RANGE[0] <= params["learning_rate"] <= zoo.LEARNING_RATE_RANGE[1]
    monkeypatch.setattr(zoo, "_fixed_in_search", frozenset({"n_particles", "learning_rate"}))
    params = zoo.sample_dualsmc_params(study.ask(), 2, 1, {})
    assert set(params) == set(zoo.SEARCH_SPACE) - {"n_particles"}
    assert zoo.convert_dualsmc_params(params) == params


# --- zoo_configs ------------------------------------------------------------------------------------------------------------
def test_every_zoo_configs_entry_builds(tmp_path: Path) -> None:
    out = tmp_path / "report.json"
    result = run("check-configs", "--json", str(out))
    rows = json.loads(out.read_text())["entries"]
    expected = {(algo, env) for algo in ("dualsmc", "sac", "ppo_lstm") for env in zoo.pomdp_env_ids()}
    for path in zoo.CONFIG_DIR.glob("*.yml"):
        expected |= {(path.stem, env) for env in yaml.safe_load(path.read_text())}
    assert {(row["algo"], row["env"]) for row in rows} == expected
    assert all(row["ok"] for row in rows), [row for row in rows if not row["ok"]]
    for row in rows:  # every key of the entry but the zoo's own went to the constructor
        assert set(row["constructor_keys"]) >= set(row["keys"]) - zoo.ZOO_KEYS, row
    assert ENV_ID in yaml.safe_load((zoo.CONFIG_DIR / "dualsmc.yml").read_text())
    assert result.stdout.count("ok ") == len(rows)

    # a key the constructor does not take fails the check
    bad = tmp_path / "bad"
    bad.mkdir()
    entry = yaml.safe_load((zoo.CONFIG_DIR / "dualsmc.yml").read_text())[ENV_ID]
    (bad / "dualsmc.yml").write_text(yaml.safe_dump({ENV_ID: {**entry, "n_particle": 10}}))
    failed = run("check-configs", "--conf-dir", str(bad), check=False)
    assert failed.returncode == 1 and "n_particle" in failed.stdout and "FAIL" in failed.stdout

    # so does a schedule that sets a name the model cannot change (found before training, not at its step)
    (bad / "dualsmc.yml").write_text(
        yaml.safe_dump({ENV_ID: {**entry, "callback": [{SCHEDULE: {"schedule": {90000: {"n_particles": 10}}}}]}})
    )
    failed = run("check-configs", "--conf-dir", str(bad), check=False)
    assert failed.returncode == 1 and "n_particles" in failed.stdout and "90000 env steps" in failed.stdout


SCHEDULE = "sb3_dualsmc.common.callbacks.HyperparameterSchedule"


def test_the_floor_entry_holds_the_shipped_agents_recipe_and_the_package_copy_is_the_same() -> None:
    """The floor entry trains the shipped agent's recipe: its schedule of proposer, negatives and entropy target."""
    for path in zoo.CONFIG_DIR.glob("*.yml"):  # the package's copy (installed) and the repository's top-level one agree
        assert path.read_text() == (REPO / "zoo_configs" / path.name).read_text(), path.name
    entry = yaml.safe_load((zoo.CONFIG_DIR / "dualsmc.yml").read_text())[ENV_ID]
    assert entry["callback"] == [
        {
            SCHEDULE: {
                "schedule": {
                    90_000: {"proposer_loss": "density"},
                    180_000: {"discriminator_uniform_negatives": 16},
                    210_000: {"target_entropy": "auto"},
                }
            }
        }
    ]
    assert entry["n_timesteps"] == 250_000 and entry["target_entropy"] == 0.0 and "proposer_loss" not in entry
    # scripts that build the model from the entry (the benchmarks) get constructor arguments only: no callback
    hyperparameters = zoo.algorithm_entry(zoo.ALGO, ENV_ID)
    assert hyperparameters == {k: v for k, v in entry.items() if k not in ("n_timesteps", "policy")}
    kwargs = zoo.constructor_kwargs(hyperparameters, 2)
    assert "callback" not in kwargs and "noise_type" not in kwargs and "action_noise" in kwargs
    shipped = yaml.safe_load((zoo.TRAINED_AGENTS_DIR / "dualsmc" / f"{ENV_ID}_1" / ENV_ID / "config.yml").read_text())
    # the shipped agent's config is the entry with the schedule's changes applied
    assert shipped["proposer_loss"] == "density" and shipped["discriminator_uniform_negatives"] == 16
    assert shipped["target_entropy"] == "auto"


# --- errors ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["train", "--env", "FloorPositoning-v0", "-n", "10"],
            f"FloorPositoning-v0 not found in gym registry, you maybe meant {ENV_ID}?",
        ),
        (["train", "--algo", "dualsmcc", "-n", "10"], "argument --algo: invalid choice: 'dualsmcc'"),
        (
            ["enjoy", "--env", "FloorPositioning-v9"],
            f"FloorPositioning-v9 not found in gym registry, you maybe meant {ENV_ID}?",
        ),
        (["evaluate", "--episodes", "0"], "--episodes and --eval-batch-size must be >= 1, got 0 and 50"),
    ],
)
def test_a_wrong_env_id_or_algorithm_gets_the_zoos_message_not_a_traceback(
    tmp_path: Path, args: list[str], message: str
) -> None:
    result = run(*args, "-f", str(tmp_path), check=False)
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


# --- the zoo's algorithms through the same entry point ----------------------------------------------------------------------
def test_sac_and_ppo_lstm_baselines_run_on_the_pomdp_domain_through_the_same_commands(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    sac = run("train", "--alg", "sac", "--env", ENV_ID, "-n", "120", "-f", str(logs), "--seed", "0", "--num-threads", "1",
              "--eval-freq", "-1", "-params", "buffer_size:1000", "learning_starts:50", "batch_size:16",
              "policy_kwargs:dict(net_arch=[16])")  # fmt: skip
    assert f"Loading hyperparameters from: {zoo.CONFIG_DIR / 'sac.yml'}" in sac.stdout
    ppo = run("train", "--algo", "ppo_lstm", "--env", ENV_ID, "-n", "64", "-f", str(logs), "--seed", "0", "--num-threads", "1",
              "--eval-freq", "-1", "-params", "n_envs:1", "n_steps:32", "batch_size:32", "n_epochs:1",
              "policy_kwargs:dict(net_arch=[16],lstm_hidden_size=8)")  # fmt: skip
    assert f"Loading hyperparameters from: {zoo.CONFIG_DIR / 'ppo_lstm.yml'}" in ppo.stdout
    for algo in ("sac", "ppo_lstm"):
        run_dir = logs / algo / f"{ENV_ID}_1"
        assert (run_dir / f"{ENV_ID}.zip").is_file()
        config = dict(yaml.load((run_dir / ENV_ID / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
        assert config["gamma"] == 0.95  # from our file, not the zoo's (which has no entry for the domain)
    out = tmp_path / "eval.json"
    run("evaluate", "--algo", "ppo_lstm", "--env", ENV_ID, "-f", str(logs), "--episodes", "3", "--mode", "deterministic",
        "--json", str(out))  # fmt: skip
    result = json.loads(out.read_text())["results"]["deterministic"]
    assert result["n_episodes"] == 3 and result["mean_rmse"] is None  # no particle belief to measure
    # SAC was trained on 4 stacked frames (sac.yml): the protocol's raw envs are stacked on the agent's side
    sac_config = dict(yaml.load((logs / "sac" / f"{ENV_ID}_1" / ENV_ID / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert sac_config["frame_stack"] == 4
    run("evaluate", "--algo", "sac", "--env", ENV_ID, "-f", str(logs), "--episodes", "3", "--mode", "stochastic",
        "--json", str(out))  # fmt: skip
    assert json.loads(out.read_text())["results"]["stochastic"]["n_episodes"] == 3


def test_abbreviated_options_count_as_given_so_no_default_overrides_them() -> None:
    assert zoo._is_option("--alg", "--algo") and zoo._is_option("--conf=my.yml", "--conf-file")
    assert zoo._is_option("--algo", "--algo") and not zoo._is_option("--env-kwargs", "--env")
    assert not zoo._is_option("--", "--algo") and not zoo._is_option("-a", "--algo")
    assert zoo._option(["--alg", "sac", "--en=Foo-v0"], "--algo") == "sac"
    assert zoo._option(["--alg", "sac", "--en=Foo-v0"], "--env") == "Foo-v0"
    assert zoo._with_defaults(["--alg", "sac"], {("--algo",): "dualsmc", ("--env",): ENV_ID}) == [
        "--alg", "sac", "--env", ENV_ID
    ]  # fmt: skip


# --- multi-seed -------------------------------------------------------------------------------------------------------------
def test_multi_seed_trains_each_seed_and_aggregates_the_held_out_figures(tmp_path: Path) -> None:
    out = tmp_path / "multi.json"
    result = run(
        "multi-seed", "--n-seeds", "2", "--first-seed", "3", "--episodes", "4", "--mode", "deterministic", "--json", str(out),
        "--env", ENV_ID, "-n", "80", "-f", str(tmp_path / "logs"), "--eval-freq", "-1", "--num-threads", "1",
        "-params", *TINY_DUALSMC,
    )  # fmt: skip
    report = json.loads(out.read_text())
    assert report["seeds"] == [3, 4] and [run_["seed"] for run_ in report["runs"]] == [3, 4]
    assert len({run_["log_path"] for run_ in report["runs"]}) == 2
    for run_ in report["runs"]:
        args = yaml.load((Path(run_["log_path"]) / ENV_ID / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
        assert args["seed"] == run_["seed"] and args["n_timesteps"] == 80
    rates = [100 * run_["results"]["deterministic"]["success_rate"] for run_ in report["runs"]]
    aggregate = report["aggregate"]["deterministic"]["success_rate_percent"]
    assert aggregate["mean"] == pytest.approx(np.mean(rates)) and aggregate["std"] == pytest.approx(np.std(rates, ddof=1))
    assert "mean ± std over 2 seeds: success" in result.stdout
    rmse = [run_["results"]["deterministic"]["mean_rmse"] for run_ in report["runs"]]
    assert rmse[0] != rmse[1]  # two different models

    # each seed's figures are those of `evaluate` on its model (deterministic acting is reproducible)
    single = tmp_path / "single.json"
    run("evaluate", "--model", report["runs"][1]["model"], "--env", ENV_ID, "--episodes", "4", "--mode", "deterministic",
        "--json", str(single))  # fmt: skip
    assert json.loads(single.read_text())["results"]["deterministic"]["mean_rmse"] == pytest.approx(rmse[1])


def test_multi_seed_checks_its_evaluation_options_before_training(tmp_path: Path) -> None:
    result = run("multi-seed", "--n-seeds", "1", "--episodes", "0", "--env", ENV_ID, "-n", "80", "-f", str(tmp_path / "logs"),
                 check=False)  # fmt: skip
    assert result.returncode == 2 and "--episodes and --eval-batch-size must be >= 1" in result.stderr
    assert not (tmp_path / "logs").exists()


def test_mean_std_over_seeds_skips_seeds_without_a_figure() -> None:
    assert zoo._mean_std([10.0, 20.0, float("nan")]) == (15.0, pytest.approx(7.0710678), 2)
    assert zoo._mean_std([5.0]) == (5.0, 0.0, 1)
    mean, std, n = zoo._mean_std([float("nan")])
    assert math.isnan(mean) and math.isnan(std) and n == 0


# --- tensorboard ---------------------------------------------------------------------------------------------------------
def test_tensorboard_gets_the_belief_diagnostics(tmp_path: Path) -> None:
    # the first episode ends by its time limit (200 steps), and --log-interval 1 dumps the logger then
    args = ["train", "--env", ENV_ID, "-n", "210", "-f", str(tmp_path), "-tb", str(tmp_path / "tb"), "--num-threads", "1",
            "--eval-freq", "-1", "--log-interval", "1", "-params", *TINY_DUALSMC]  # fmt: skip
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # a dependency

    run(*args)
    (events,) = (tmp_path / "tb" / ENV_ID).glob("DualSMC_1/events.out.tfevents.*")
    accumulator = EventAccumulator(str(events))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    assert {"filter/ess", "filter/rmse", "filter/proposer_weight_share", "planner/weight_entropy", "train/critic_loss"} <= tags


# --- the evaluation callback -------------------------------------------------------------------------------------------
class ScriptedOutcomes(gym.Env):
    """Each episode plays the next (success, reward, length) of ``OUTCOMES``, whatever the actions."""

    OUTCOMES: list[tuple[bool, float, int]] = []
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.success, self.reward, self.length = ScriptedOutcomes.OUTCOMES.pop(0)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.t += 1
        done = self.t >= self.length
        reward = self.reward if done else 0.0
        return np.zeros(1, np.float32), reward, done, False, {"is_success": self.success and done}


def test_the_best_model_is_the_best_by_success_rate_then_reward(tmp_path: Path) -> None:
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    rounds = [
        [(True, -20.0, 5), (True, -20.0, 5)],  # success 1.0, reward -20: the first best
        [(False, 50.0, 3), (False, 50.0, 3)],  # success 0.0, reward 50: SB3's EvalCallback would take this one
        [(True, 100.0, 4), (False, 100.0, 4)],  # success 0.5
        [(True, 0.0, 6), (True, 0.0, 6)],  # success 1.0, reward 0 > -20: the new best
    ]
    # each evaluation resets the env, plays two episodes, and the VecEnv's automatic reset draws one more outcome
    ScriptedOutcomes.OUTCOMES = [outcome for r in rounds for outcome in (*r, (False, 0.0, 1))]
    eval_env = DummyVecEnv([lambda: Monitor(ScriptedOutcomes())])
    model = SAC(
        "MlpPolicy", DummyVecEnv([lambda: Monitor(ScriptedOutcomes())]), policy_kwargs={"net_arch": [8]}, buffer_size=10
    )
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = zoo.SuccessEvalCallback(
        eval_env, n_eval_episodes=2, eval_freq=1, best_model_save_path=str(tmp_path), log_path=str(tmp_path), verbose=0
    )
    callback.init_callback(model)
    best = []
    for _ in rounds:
        callback.on_step()
        best.append((callback.best_success_rate, callback.best_mean_reward))
    assert best == [(1.0, -20.0), (1.0, -20.0), (1.0, -20.0), (1.0, 0.0)]
    assert (tmp_path / "best_model.zip").is_file()
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert [float(row["eval/success_rate"]) for row in rows] == [1.0, 0.0, 0.5, 1.0]
    assert [row["eval/success_steps"] for row in rows] == ["5.0", "", "4.0", "6.0"]


def test_the_demo_trains_and_evaluates_on_one_torch_thread_by_default() -> None:
    # without OMP_NUM_THREADS torch would take every core; the demo asks for one unless told otherwise
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    command = [sys.executable, "-m", "sb3_dualsmc", "demo", "--timesteps", "40", "--episodes", "2", "--shipped-episodes", "0"]
    demo = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert demo.returncode == 0, demo.stderr[-3000:]
    trained = r"trained DualSMC on FloorPositioning-v0 for 40 steps in [0-9.]+ s \([0-9.]+ env steps/s, 1 torch thread"
    assert re.search(trained, demo.stdout), demo.stdout
    assert "evaluation over 2 held-out episodes: success rate" in demo.stdout
    assert "shipped agent" not in demo.stdout  # --shipped-episodes 0 skips it


def test_the_console_script_lists_the_commands() -> None:
    script = shutil.which("sb3-dualsmc", path=str(Path(sys.executable).parent))
    assert script is not None, "the package was installed without its console script (pip install -e .)"
    result = subprocess.run([script], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    for command in ("demo", "train", "enjoy", "evaluate", "multi-seed", "check-configs"):
        assert command in result.stdout.split("commands:")[1]


def test_enjoy_and_evaluate_fall_back_to_the_shipped_agent_only_without_a_run(tmp_path: Path, monkeypatch) -> None:
    shipped = tmp_path / "trained_agents"
    (shipped / "dualsmc" / f"{ENV_ID}_1").mkdir(parents=True)
    monkeypatch.setattr(zoo, "TRAINED_AGENTS_DIR", shipped)
    logs = tmp_path / "logs"
    assert zoo.shipped_agent("dualsmc", ENV_ID) is None  # a folder without the model is no agent
    assert zoo.default_folder("dualsmc", ENV_ID, str(logs)) == str(logs)
    (shipped / "dualsmc" / f"{ENV_ID}_1" / f"{ENV_ID}.zip").write_bytes(b"")
    assert zoo.shipped_agent("dualsmc", ENV_ID) == shipped / "dualsmc" / f"{ENV_ID}_1" / f"{ENV_ID}.zip"
    assert zoo.default_folder("dualsmc", ENV_ID, str(logs)) == str(shipped)
    (logs / "dualsmc" / f"{ENV_ID}_3").mkdir(parents=True)  # the user's own run wins
    assert zoo.default_folder("dualsmc", ENV_ID, str(logs)) == str(logs)
    assert zoo.default_folder("dualsmc", "ModifiedReacher-v0", str(logs)) == str(logs)


def test_the_shipped_agent_solves_held_out_episodes_out_of_the_box() -> None:
    """The agent in sb3_dualsmc/trained_agents (its README has its 1,000-episode figures) loads for inference and acts
    through predict on held-out episodes far better than chance (a random walk reaches the true target in ~1 %)."""
    from sb3_dualsmc.common.evaluation import evaluate_pomdp

    path = zoo.shipped_agent("dualsmc", ENV_ID)
    assert path is not None, "the package ships a trained FloorPositioning-v0 agent"
    assert path.stat().st_size < 8 * 2**20  # a few MB: no optimizer moments, no replay buffer
    model = zoo.load_for_inference(DualSMC, str(path))
    result = evaluate_pomdp(model, ENV_ID, n_episodes=20, deterministic=True, batch_size=20)
    assert result.success_rate >= 0.3, result.summary()
    assert result.mean_steps <= 100, result.summary()


def test_a_hyperparameter_schedule_runs_as_a_zoo_callback(tmp_path: Path) -> None:
    """The floor recipe's schedule as the zoo's ``callback`` key (the form zoo_configs/dualsmc.yml shows)."""
    entry = dict(yaml.safe_load((zoo.CONFIG_DIR / "dualsmc.yml").read_text())[ENV_ID])
    entry["callback"] = [
        {"sb3_dualsmc.common.callbacks.HyperparameterSchedule": {"schedule": {100: {"target_entropy": "auto"}}, "verbose": 1}}
    ]
    conf = tmp_path / "conf.yml"
    conf.write_text(yaml.safe_dump({ENV_ID: entry}))
    logs = tmp_path / "logs"
    train = run(
        "train", "--algo", "dualsmc", "--env", ENV_ID, "-n", "150", "-f", str(logs), "--seed", "0", "--num-threads", "1",
        "--conf-file", str(conf), "-params", *TINY_DUALSMC,
    )  # fmt: skip
    assert "100 env steps: set {'target_entropy': 'auto'} (scheduled for 100)" in train.stdout
    model = DualSMC.load(logs / "dualsmc" / f"{ENV_ID}_1" / f"{ENV_ID}.zip")
    assert model.target_entropy == "auto" and model.target_entropy_value == -2.0  # the zoo entry's 0.0, changed
