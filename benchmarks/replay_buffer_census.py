"""
What a trained run's replay buffer and policy say about its exploration: for each run folder of
``benchmarks/floor_positioning.py`` (its checkpoint ``model.zip`` and ``replay_buffer.pkl``), a sample of transitions
drawn uniformly from the buffer and, on their beliefs, π's spread and the entropy coefficient.

    python benchmarks/replay_buffer_census.py --runs runs/filter_split_neg8_seed1 runs/filter_split_neg8_seed2 ...
        [--samples 4096] [--seed 0] [--out benchmarks/results/replay_buffer_census.json]

Per run, on the sampled beliefs: ``alpha`` (the entropy coefficient α), ``pi_std`` (π's mean standard deviation
before the tanh), ``pi_abs_mean_action`` (mean |tanh μ|), ``log_pi`` (mean log π of a sampled action; −entropy); over
every transition written to the buffer (not the sample, whose rewards are the buffer's n-step returns):
``reward_mean``, ``reached_target`` (transitions with reward > 0: episodes that ended at the true target) and
``false_target`` (reward < −50: steps spent on the false target, which does not end an episode), each also as a share
of the transitions. A run that seldom found the true target while exploring shows few ``reached_target`` (session
40: ``update_process="filter"``'s seed 2). Results are printed and merged into the JSON file, one entry per run folder
(its name).
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch as th
from _results import load_run  # benchmarks/ (the script's folder is on sys.path)


def census(run_dir: Path, samples: int, seed: int) -> dict[str, float | int]:
    """The figures of one run folder, from ``samples`` transitions drawn with NumPy's and torch's RNG seeded ``seed``."""
    model = load_run(run_dir, with_buffer=True)
    np.random.seed(seed)
    th.manual_seed(seed)
    data = model.replay_buffer.sample(samples)
    actor = model.policy.actor
    with th.inference_mode():
        mean, log_std = actor.distribution(data.top_states, data.belief_mean)
        _, log_pi = actor.sample(data.top_states, data.belief_mean)
        figures = {
            "num_timesteps": int(model.num_timesteps),
            "alpha": float(model.entropy_coefficient()),
            "pi_std": float(log_std.exp().mean()),
            "pi_abs_mean_action": float(th.tanh(mean).abs().mean()),
            "log_pi": float(log_pi.mean()),
            "samples": samples,
        }
    # The rewards of every transition written (not a sample): how often exploration reached each target
    buffer = model.replay_buffer
    rewards = buffer.rewards[: buffer.size()].reshape(-1)
    figures["transitions"] = int(rewards.size)
    figures["reward_mean"] = float(rewards.mean())
    figures["reached_target"] = int((rewards > 0).sum())
    figures["false_target"] = int((rewards < -50).sum())
    figures["share_reached_target"] = figures["reached_target"] / rewards.size
    figures["share_false_target"] = figures["false_target"] / rewards.size
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="+", required=True, help="run folders holding model.zip and replay_buffer.pkl")
    parser.add_argument("--samples", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "replay_buffer_census.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    out = Path(args.out)
    results = json.loads(out.read_text()) if out.exists() else {}
    for run in args.runs:
        run_dir = Path(run)
        figures = census(run_dir, args.samples, args.seed)
        print(run_dir.name, " ".join(f"{key} {value:.4g}" for key, value in figures.items()))
        results[run_dir.name] = {**figures, "seed": args.seed}
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"written to {out}")


if __name__ == "__main__":
    main()
