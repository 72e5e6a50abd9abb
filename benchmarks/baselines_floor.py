"""
What a user would pick instead of DualSMC on FloorPositioning-v0: SB3's SAC with frame stacking and sb3-contrib's
RecurrentPPO, trained for a fixed wall-clock budget with their RL-Zoo configs (zoo_configs/sac.yml,
zoo_configs/ppo_lstm.yml) and evaluated with the same held-out protocol as DualSMC (``evaluate_pomdp``).

    python benchmarks/baselines_floor.py --algo sac --budget-seconds 3600 --seed 0 [--eval-episodes 1000] [--threads 1]
    python benchmarks/baselines_floor.py --algo ppo_lstm --budget-seconds 3600 --seed 0

Training stops at the budget (or at the config's n_timesteps, or ``--max-steps``); the result (success, steps,
false-target rate, training wall-clock, env steps) is printed and written to
benchmarks/results/baseline_floor_<algo>_seed<S>.json.
With ``--run-dir DIR`` training is resumable: every ``--chunk-seconds`` of training it saves the model (and SAC's
replay buffer) and the wall-clock spent so far into DIR; the same command resumes there and counts the budget on.
SAC sees the last ``frame_stack`` observations (VecFrameStack while training; the same stack, kept per episode, when
evaluated through ``predict``'s state).
After every chunk of ``--chunk-seconds`` of training (with or without a run folder) it appends a point to the learning
curve: env steps, training wall-clock, and success, mean steps and false-target rate of ``--curve-episodes`` validation
episodes acted stochastically (seeds from ``VALIDATION_SEED_OFFSET``, disjoint from the held-out test episodes; 0: no
curve). The curve is kept in the run folder (a resumed run continues it), written to ``--out`` and plotted beside it
(PNG). Evaluation time is not training time: the budget counts ``learn`` only. The curve's episodes draw from the
global RNG, so a run with a curve is reproducible but not the same run as one with ``--curve-episodes 0``.
With a run folder, the checkpoint with the best validation success so far is kept (``best_model.zip``) and, at the
end, evaluated on the held-out episodes too (``best_by_validation`` in the JSON), as DualSMC's rows are checkpoints
chosen by validation.
"""

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import torch as th
from _results import (  # benchmarks/_results.py (the script's folder is on sys.path)
    RESULTS_DIR,
    load_for_resume,
    lock_run_dir,
    part_seed,
    plot_curve,
    save_checkpoint,
)
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

ROOT = Path(__file__).resolve().parents[1]


class WallClockBudget(BaseCallback):
    """
    An SB3 callback that stops training after ``seconds`` of wall-clock. An off-policy algorithm stops at the next
    step. An on-policy one (``rollout_boundary``, RecurrentPPO) finishes the rollout it is collecting and that
    rollout's update, and stops at the first step of the next rollout (which ``collect_rollouts`` drops): a chunk then
    loses one step per env instead of the partly collected rollout (up to ``n_steps``), as it did until session 26.
    Either way the model is handed the env's observation after the dropped step (:meth:`_keep_last_step`).
    """

    def __init__(self, seconds: float, rollout_boundary: bool = False) -> None:
        super().__init__()
        self.seconds = seconds
        self.rollout_boundary = rollout_boundary
        self.over = False

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()

    def _on_rollout_start(self) -> None:
        self.over = time.perf_counter() - self.start >= self.seconds

    def _on_step(self) -> bool:
        go_on = not self.over if self.rollout_boundary else time.perf_counter() - self.start < self.seconds
        if not go_on:
            self._keep_last_step()
        return go_on

    def _keep_last_step(self) -> None:
        """
        SB3's ``collect_rollouts`` returns on a False before it records the step the env has just taken, so the next
        chunk would start from the observation before it. Hand the model that step's observation (on-policy, also its
        episode starts and LSTM state), so that the next chunk continues from where the env is; the one transition is
        still not stored.
        """
        model, new_obs = self.model, self.locals["new_obs"]
        model._last_obs = new_obs
        if getattr(model, "_vec_normalize_env", None) is None and hasattr(model, "_last_original_obs"):
            model._last_original_obs = new_obs
        model._last_episode_starts = self.locals["dones"]
        if "lstm_states" in self.locals:
            model._last_lstm_states = self.locals["lstm_states"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["sac", "ppo_lstm"], required=True)
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--budget-seconds", type=float, required=True, help="training wall-clock budget")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None)
    parser.add_argument("--run-dir", default=None, help="checkpoint folder: resumable training (model, buffer, wall-clock)")
    parser.add_argument("--chunk-seconds", type=float, default=600.0, help="training wall-clock between checkpoints")
    parser.add_argument("--max-steps", type=int, default=None, help="env-step cap (default: the config's n_timesteps)")
    parser.add_argument("--kwargs", default="{}", help="hyperparameters overriding the zoo config, as JSON (e.g. gamma)")
    parser.add_argument(
        "--curve-episodes", type=int, default=20, help="validation episodes per learning-curve point (0: no curve)"
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    import dualsmc_envs  # noqa: F401  (registers the domains)
    import gymnasium as gym
    from rl_zoo3.utils import ALGOS
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack

    from sb3_dualsmc import zoo
    from sb3_dualsmc.common.evaluation import VALIDATION_SEED_OFFSET, FrameStackAgent, evaluate_pomdp
    from sb3_dualsmc.version import code_version

    config = {**zoo.config_entry(args.algo, args.env, ROOT / "zoo_configs"), **json.loads(args.kwargs)}
    n_timesteps = int(config.pop("n_timesteps"))
    if args.max_steps is not None:
        n_timesteps = args.max_steps
    policy = config.pop("policy")
    n_envs = int(config.pop("n_envs", 1))
    frame_stack = int(config.pop("frame_stack", 1))
    run_dir = Path(args.run_dir) if args.run_dir else None
    if run_dir:
        lock_run_dir(run_dir)  # makes it; held until the process exits
    progress_path = run_dir / "progress.json" if run_dir else None
    progress = json.loads(progress_path.read_text()) if progress_path and progress_path.exists() else None
    resumes = progress["resumes"] + 1 if progress else 0
    env = make_vec_env(args.env, n_envs=n_envs, seed=part_seed(args.seed, resumes))  # fresh episodes on each resume
    if frame_stack > 1:
        env = VecFrameStack(env, frame_stack)
    config = zoo.constructor_kwargs(config, env.action_space.shape[0])
    algo_class = ALGOS[args.algo]
    if progress:
        model = load_for_resume(algo_class, run_dir / "model.zip", env, part_seed(args.seed, resumes))
        if (run_dir / "replay_buffer.pkl").exists():
            model.load_replay_buffer(run_dir / "replay_buffer.pkl")
        train_seconds = float(progress["train_seconds"])
        print(f"resumed at {model.num_timesteps} env steps, {train_seconds:.0f} s of training")
    else:
        model = algo_class(policy, env, seed=args.seed, verbose=0, **config)
        train_seconds = 0.0
    curve: list[dict[str, Any]] = progress.get("curve", []) if progress else []
    out = Path(args.out) if args.out else RESULTS_DIR / f"baseline_floor_{args.algo}_seed{args.seed}.json"
    out.parent.mkdir(parents=True, exist_ok=True)

    agent = FrameStackAgent(model, frame_stack) if frame_stack > 1 else model
    chunked = run_dir is not None or args.curve_episodes > 0
    while train_seconds < args.budget_seconds and model.num_timesteps < n_timesteps:
        seconds = min(args.chunk_seconds if chunked else math.inf, args.budget_seconds - train_seconds)
        start = time.perf_counter()
        budget = WallClockBudget(seconds, rollout_boundary=isinstance(model, OnPolicyAlgorithm))
        model.learn(n_timesteps - model.num_timesteps, callback=budget, reset_num_timesteps=False)
        train_seconds += time.perf_counter() - start
        if args.curve_episodes > 0:
            result = evaluate_pomdp(
                agent, lambda: gym.make(args.env), n_episodes=args.curve_episodes, seed_offset=VALIDATION_SEED_OFFSET
            )
            point = {
                "env_steps": int(model.num_timesteps),
                "train_seconds": round(train_seconds, 1),
                "success_rate": result.success_rate,
                "mean_steps": result.mean_steps,
                "false_target_rate": result.false_target_rate,
                "eval_episodes": args.curve_episodes,
            }
            curve.append(point)
            print(json.dumps(point), flush=True)
            plot_curve(curve, out.with_suffix(".png"), f"{args.algo} on {args.env} (seed {args.seed})")
            if run_dir and point["success_rate"] >= max(p["success_rate"] for p in curve):
                model.save(run_dir / "best_model.zip")  # the best by validation success so far, as DualSMC's runs
        if run_dir:
            state = {"train_seconds": round(train_seconds, 1), "env_steps": int(model.num_timesteps), "resumes": resumes}
            text = json.dumps({**state, "curve": curve})
            save_checkpoint(model, run_dir / "model.zip", run_dir / "replay_buffer.pkl", text, progress_path)
            print(json.dumps(state), flush=True)

    record: dict[str, Any] = {
        "algo": args.algo,
        "env": args.env,
        "seed": args.seed,
        "hyperparameters": {k: str(v) for k, v in config.items()},
        "frame_stack": frame_stack,
        "n_envs": n_envs,
        "budget_seconds": args.budget_seconds,
        "max_steps": n_timesteps,
        "train_seconds": round(train_seconds, 1),
        "env_steps": int(model.num_timesteps),
        "threads": args.threads,
        "curve_episodes": args.curve_episodes,
        "curve_seed_offset": VALIDATION_SEED_OFFSET,
        "code": code_version(),
        "curve": curve,
    }

    def held_out(agent: Any, name: str) -> dict[str, Any]:
        """The held-out protocol in both acting modes, per-episode lists left out."""
        results = {}
        for deterministic in (False, True):
            result = evaluate_pomdp(
                agent, lambda: gym.make(args.env), n_episodes=args.eval_episodes, deterministic=deterministic, agent_seed=0
            )
            results["deterministic" if deterministic else "stochastic"] = {
                k: v for k, v in result.to_dict().items() if k not in ("episode_lengths", "episode_successes")
            }
            print(f"{name}: {result.summary()}")
        return results

    record.update(held_out(agent, args.algo))
    # best_model.zip holds the curve's latest point of highest success (saved on ties too)
    best_point = max(reversed(curve), key=lambda p: p["success_rate"]) if curve else None
    if run_dir and (run_dir / "best_model.zip").exists() and best_point and best_point["env_steps"] != record["env_steps"]:
        # the checkpoint chosen by validation success, on the same held-out episodes (DualSMC's rows are chosen so)
        best = algo_class.load(run_dir / "best_model.zip", **({"buffer_size": 1} if args.algo == "sac" else {}))
        best_agent = FrameStackAgent(best, frame_stack) if frame_stack > 1 else best
        record["best_by_validation"] = {
            "curve_point": best_point,
            **held_out(best_agent, f"{args.algo}, best checkpoint by validation"),
        }
    print(f"{args.algo}: {record['env_steps']} env steps in {train_seconds:.0f} s")
    out.write_text(json.dumps(record, indent=1) + "\n")
    print(f"written to {out}")


if __name__ == "__main__":
    main()
