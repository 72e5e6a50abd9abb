"""
Train DualSMC on FloorPositioning-v0 with the paper's hyperparameters (zoo_configs/dualsmc.yml, column A), in
resumable chunks, evaluating on validation episodes along the way. ``--env LightDark3D-v0`` (column B) or any domain
with a dualsmc.yml entry trains that one instead (policy and hyperparameters from its entry).

    python benchmarks/floor_positioning.py --run-dir /work/runs/floor_seed0 --seed 0 --total-steps 1000000 \
        [--chunk 10000] [--eval-episodes 50] [--final-episodes 1000] [--n-envs 1] [--kwargs '{"discriminator_negatives": 16}']

Every chunk it saves the model and the replay buffer into ``--run-dir`` (and ``best_model.zip``, the model with the best
curve success so far) and appends a point to the learning curve (env steps, episodes, training wall-clock, success and
steps, filter RMSE on ``--eval-episodes`` episodes). The curve's episodes are validation episodes (seeds from
``VALIDATION_SEED_OFFSET``, disjoint from the 1,000 held-out test episodes), so choosing ``best_model.zip`` by them
does not inflate its held-out figures; runs started before this (whose record has no ``curve_seed_offset``) keep the
first held-out episodes they were started with. Run the same command again to resume: it loads the checkpoint and
continues the same curve. The curve is also written to ``--out`` (JSON) and plotted (PNG) beside it, with one held-out
episode drawn like the paper's qualitative figure (``*_episode.png``).
At ``--total-steps`` (or once it has trained ``--budget-seconds`` of wall-clock, counted over resumes and checked
between chunks) it evaluates on ``--final-episodes`` held-out episodes. ``--change-on-resume`` changes attributes
of a resumed model once; ``--schedule`` changes them when the run reaches given env steps (the shipped floor agent's
recipe in one command: docs/results.md, "A narrower policy once learned"). The schedule's changes already due are
re-applied at every resume, after ``--change-on-resume``: do not give both for the same key.
"""

import argparse
import json
import math
import time
from pathlib import Path

import torch as th
from _results import (  # benchmarks/_results.py (the script's folder is on sys.path)
    load_for_resume,
    lock_run_dir,
    machine,
    part_seed,
    plot_curve,
    save_checkpoint,
)

ROOT = Path(__file__).resolve().parents[1]
#: seed of the agent's torch RNG in the final held-out evaluation (as ``python -m sb3_dualsmc evaluate``'s default)
FINAL_AGENT_SEED = 0


def load_hyperparameters(env_id: str) -> dict:
    """The DualSMC entry of zoo_configs/dualsmc.yml for ``env_id``, without the zoo's n_timesteps and policy."""
    from sb3_dualsmc import zoo

    return zoo.algorithm_entry(zoo.ALGO, env_id, ROOT / "zoo_configs")


def plot_episode(model, env_id: str, path: Path, make_env) -> None:
    """One held-out episode (the first of the held-out set) drawn like the paper's "qualitative results" figure."""
    from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET
    from sb3_dualsmc.common.plotting import plot_floor_episode, plot_light_dark_episode, record_episode

    if env_id == "FloorPositioning-v0":
        plot_floor_episode(record_episode(model, make_env, seed=HELD_OUT_SEED_OFFSET), path)
    elif env_id == "LightDark3D-v0":
        plot_light_dark_episode(record_episode(model, make_env, seed=HELD_OUT_SEED_OFFSET), path)


def model_resumes(run_dir: Path) -> int:
    """Count the resumptions, so that each resumed part seeds its environment differently (and reproducibly)."""
    counter = run_dir / "resumes.txt"
    n = int(counter.read_text()) + 1 if counter.exists() else 1
    counter.write_text(str(n))
    return n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--run-dir", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--total-steps", type=int, default=1_000_000)
    parser.add_argument("--chunk", type=int, default=10_000)
    parser.add_argument(
        "--budget-seconds",
        type=float,
        default=math.inf,
        help="training wall-clock budget: no chunk starts once the run has trained this long (then the final evaluation)",
    )
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--final-episodes", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument(
        "--n-envs", type=int, default=1, help="envs acted for in one batch (one gradient update per env step, as with one)"
    )
    parser.add_argument("--full-observation", action="store_true", help="observe the true state (FullyObserved)")
    parser.add_argument("--kwargs", default="{}", help="DualSMC arguments overriding the zoo config, as JSON")
    parser.add_argument(
        "--change-on-resume",
        default="{}",
        help="attributes to set on the resumed model, as JSON (recorded in the curve's 'changes' with the step)",
    )
    parser.add_argument("--out", default=None, help="curve JSON (default benchmarks/results/floor_positioning_seed<S>.json)")
    parser.add_argument(
        "--keep-checkpoints",
        action="store_true",
        help="also keep every chunk's model as RUN/model_<steps>.zip (for benchmarks/select_checkpoint.py)",
    )
    parser.add_argument(
        "--schedule",
        default="{}",
        help='changes to make when the run reaches given env steps, as JSON {"STEPS": {hyperparameter: value}} '
        "(HyperparameterSchedule; recorded in the curve's 'changes' like --change-on-resume)",
    )
    parser.add_argument(
        "--learner",
        choices=["process", "inline", "inline-no-lag"],
        default="process",
        help="diagnostic, with update_process: run its learner in this process, as the learner process does (inline) or "
        "without the one-update lag (inline-no-lag); recorded in the curve's 'machines'",
    )
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)

    import gymnasium as gym
    from dualsmc_envs import FullyObserved
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_dualsmc import DualSMC, zoo
    from sb3_dualsmc.common.callbacks import HyperparameterSchedule
    from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET, VALIDATION_SEED_OFFSET, evaluate_pomdp
    from sb3_dualsmc.version import code_version

    wrapper = FullyObserved if args.full_observation else None

    def make_env():
        env = gym.make(args.env)
        return wrapper(env) if wrapper else env

    run_dir = Path(args.run_dir)
    lock_run_dir(run_dir)  # makes it; held until the process exits
    out = Path(args.out) if args.out else ROOT / "benchmarks" / "results" / f"floor_positioning_seed{args.seed}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt, buffer_path, curve_path = run_dir / "model.zip", run_dir / "replay_buffer.pkl", run_dir / "curve.json"
    hyperparameters = {**load_hyperparameters(args.env), **json.loads(args.kwargs)}
    if args.full_observation:
        hyperparameters["full_observation"] = True
    if args.n_envs > 1:
        hyperparameters["gradient_steps"] = -1  # one update per env step: the update-to-data ratio of one env

    if ckpt.exists():
        n_envs = int(json.loads(curve_path.read_text()).get("n_envs", 1))
        seed = part_seed(args.seed, model_resumes(run_dir))
        env = make_vec_env(args.env, n_envs=n_envs, seed=seed, wrapper_class=wrapper)
        model = load_for_resume(DualSMC, ckpt, env, seed)  # fresh episodes and draws in each part
        model.load_replay_buffer(buffer_path)
        record = json.loads(curve_path.read_text())
        print(f"resumed at {model.num_timesteps} steps from {ckpt}")
        changes = json.loads(args.change_on_resume)
        if changes:
            model.set_hyperparameters(**changes)  # validated; rebuilds the filter, the planner, the lr schedule, α's target
            record.setdefault("changes", []).append({"env_steps": int(model.num_timesteps), **changes})
            print(f"changed {changes}")
    else:
        env = make_vec_env(args.env, n_envs=args.n_envs, seed=args.seed, wrapper_class=wrapper)
        kwargs = zoo.constructor_kwargs(hyperparameters, env.action_space.shape[0])
        policy = zoo.config_entry(zoo.ALGO, args.env, ROOT / "zoo_configs")["policy"]
        model = DualSMC(policy, env, seed=args.seed, verbose=0, **kwargs)
        # the zoo entry's `callback` (its schedule) runs only as --schedule: recorded as given
        hyperparameters = {k: v for k, v in hyperparameters.items() if k != "callback"}
        record = {"env": args.env, "seed": args.seed, "hyperparameters": hyperparameters, "curve": [], "n_envs": args.n_envs}
        record["curve_seed_offset"] = VALIDATION_SEED_OFFSET
    if args.learner != "process" and not model.update_process:
        parser.error("--learner needs update_process (e.g. --kwargs '{\"update_process\": true}')")
    model._learner_kind = args.learner  # (not saved: set on every part)
    # what this part of the run ran on: mixed_precision="auto" (bf16 on AMX CPUs) makes the numerics machine-dependent
    record.setdefault("machines", []).append(
        {
            "from_env_steps": int(model.num_timesteps),
            "machine": machine(),
            "bf16": model._autocast_dtype is not None,
            "schedule": json.loads(args.schedule),  # as given to this part (the zoo entry's runs only through it)
            "code": code_version(),
            **({"learner": args.learner} if args.learner != "process" else {}),
        }
    )
    curve_seeds = record.get("curve_seed_offset", HELD_OUT_SEED_OFFSET)
    train_seconds = record["curve"][-1]["train_seconds"] if record["curve"] else 0.0

    # re-applies the changes already due when a resumed run starts; recorded in the curve once each
    schedule = HyperparameterSchedule({int(steps): changes for steps, changes in json.loads(args.schedule).items()}, verbose=1)
    recorded = {c["scheduled"] for c in record.get("changes", []) if "scheduled" in c}
    while model.num_timesteps < args.total_steps and train_seconds < args.budget_seconds:
        steps = min(args.chunk, args.total_steps - model.num_timesteps)
        start = time.perf_counter()
        model.learn(steps, callback=schedule, reset_num_timesteps=False, log_interval=10**9)
        for step in (s for s in schedule.applied if s not in recorded):
            applied = schedule.applied_at[step]  # later than scheduled where the run started past it
            record.setdefault("changes", []).append({"env_steps": applied, "scheduled": step, **schedule.schedule[step]})
            recorded.add(step)
        chunk_seconds = time.perf_counter() - start
        train_seconds += chunk_seconds
        result = evaluate_pomdp(model, make_env, n_episodes=args.eval_episodes, seed_offset=curve_seeds)
        point = {
            "env_steps": int(model.num_timesteps),
            "episodes": int(model._episode_num),
            "train_seconds": round(train_seconds, 1),
            "success_rate": result.success_rate,
            "mean_steps": result.mean_steps,
            "false_target_rate": result.false_target_rate,
            "mean_rmse": result.mean_rmse,
            "steps_per_second": round(steps / chunk_seconds, 2),
            "eval_episodes": args.eval_episodes,
        }
        record["curve"].append(point)
        if point["success_rate"] >= max(p["success_rate"] for p in record["curve"]):
            model.save(run_dir / "best_model.zip")  # the best by curve success so far (the zoo's best_model.zip)
        if args.keep_checkpoints:
            model.save(run_dir / f"model_{model.num_timesteps}.zip")
        text = json.dumps(record, indent=1)
        save_checkpoint(model, ckpt, buffer_path, text, curve_path)
        out.write_text(text)
        plot_curve(record["curve"], out.with_suffix(".png"), f"DualSMC on {args.env}")
        plot_episode(model, args.env, out.with_name(f"{out.stem}_episode.png"), make_env)
        print(json.dumps(point), flush=True)

    if record.get("final", {}).get("env_steps") != model.num_timesteps:
        finals: dict = {"env_steps": int(model.num_timesteps), "train_seconds": round(train_seconds, 1)}
        finals["agent_seed"], finals["eval_batch_size"] = FINAL_AGENT_SEED, 50  # evaluate's defaults: re-runnable there
        for deterministic in (False, True):
            result = evaluate_pomdp(
                model, make_env, n_episodes=args.final_episodes, deterministic=deterministic, agent_seed=FINAL_AGENT_SEED
            )
            finals["deterministic" if deterministic else "stochastic"] = {
                k: v for k, v in result.to_dict().items() if k not in ("episode_lengths", "episode_successes")
            }
            print(result.summary())
        record["final"] = finals
        out.write_text(json.dumps(record, indent=1))
        curve_path.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
