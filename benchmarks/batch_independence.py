"""
Does a held-out episode depend on the episodes evaluated beside it?

    python benchmarks/batch_independence.py [--model PATH] [--episodes 200] [--batch-sizes 1 10 50] [--threads 1]
        [--mode deterministic|stochastic] [--agent-seed 0] [--out benchmarks/results/batch_independence.json]

Runs the same ``--episodes`` held-out episodes of FloorPositioning-v0 (``evaluate_pomdp``) once per batch size and
compares each episode's length and success with the first batch size's. ``--mode stochastic`` acts stochastically
with ``agent_seed=--agent-seed``: since session 27 each episode then draws from a generator seeded by (agent seed,
episode index), where before all episodes drew from torch's global RNG in turn. Since session 26 each env's
filter and planner noise comes from its own generator (``DualSMC.predict``), so any episode that still differs does so
through the float rounding of the batched products, which differs between batch sizes and which the planner can
amplify; with one generator for the whole batch (before), almost every episode changed with the batch size. The
default model is the shipped agent. Figures are printed and written to ``--out``.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th
from _results import RESULTS_DIR, run_stamp  # benchmarks/_results.py (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "sb3_dualsmc" / "trained_agents" / "dualsmc" / "FloorPositioning-v0_1" / "FloorPositioning-v0.zip"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=str(SHIPPED))
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 10, 50])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--mode", choices=["deterministic", "stochastic"], default="deterministic")
    parser.add_argument("--agent-seed", type=int, default=0, help="evaluate_pomdp's agent_seed (stochastic mode)")
    parser.add_argument("--out", default=str(RESULTS_DIR / "batch_independence.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    import dualsmc_envs  # noqa: F401  (registers the environments)

    from sb3_dualsmc import DualSMC
    from sb3_dualsmc.common.evaluation import evaluate_pomdp

    model = DualSMC.load(args.model, buffer_size=1)
    deterministic = args.mode == "deterministic"
    agent_seed = None if deterministic else args.agent_seed
    runs = {}
    for batch_size in args.batch_sizes:
        start = time.perf_counter()
        result = evaluate_pomdp(
            model,
            args.env,
            n_episodes=args.episodes,
            deterministic=deterministic,
            batch_size=batch_size,
            agent_seed=agent_seed,
        )
        runs[batch_size] = {
            "success_rate": result.success_rate,
            "mean_steps": result.mean_steps,
            "mean_rmse": result.mean_rmse,
            "seconds": round(time.perf_counter() - start, 1),
            "episode_lengths": [int(n) for n in result.episode_lengths],
            "episode_successes": [bool(s) for s in result.episode_successes],
        }
    reference = args.batch_sizes[0]
    ref_lengths = np.array(runs[reference]["episode_lengths"])
    ref_successes = np.array(runs[reference]["episode_successes"])
    print(f"{args.episodes} held-out episodes, {args.mode}, against batch size {reference}")
    print(f"{'batch':>5} | success | steps | same length | same outcome | seconds")
    for batch_size, run in runs.items():
        same_length = int((np.array(run["episode_lengths"]) == ref_lengths).sum())
        same_outcome = int((np.array(run["episode_successes"]) == ref_successes).sum())
        run["same_length_as_reference"], run["same_outcome_as_reference"] = same_length, same_outcome
        print(
            f"{batch_size:>5} | {100 * run['success_rate']:5.1f} % | {run['mean_steps']:5.1f} | "
            f"{same_length:>5} / {args.episodes} | {same_outcome:>6} / {args.episodes} | {run['seconds']:7.1f}"
        )
    record = {"model": args.model, "env": args.env, "episodes": args.episodes, "reference_batch_size": reference}
    record.update(mode=args.mode, agent_seed=agent_seed)
    record.update(runs=runs, **run_stamp(0))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
