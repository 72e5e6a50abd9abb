"""
A test of the stale-negatives hypothesis (docs/results.md, "Modified Reacher"): fine-tune only Z, the trained agent's
observation model, on the newest ``--recent`` transitions of its replay buffer (their stored particles are the
current filter's near misses), then compare the target error of the belief on held-out episodes before and after.

    MUJOCO_GL=egl python benchmarks/reacher_z_finetune.py --run-dir runs/reacher_observed/dualsmc_seed0 \
        [--recent 5000] [--updates 1000] [--episodes 50]

Seed 0 for the batches and the held-out acting. Prints Z's loss at the first update and over the last 50, and the
belief's target error (m) by time step before and after; writes ``benchmarks/results/reacher_z_finetune.json``.
Nothing is saved back to the run.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th
from _results import load_run  # benchmarks/ (the script's folder is on sys.path)
from reacher_comparison import target_belief_over_time  # benchmarks/ (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parents[1]
STEPS = (0, 1, 3, 5, 10, 15, 25, 49)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", default="runs/reacher_observed/dualsmc_seed0")
    parser.add_argument("--recent", type=int, default=5000, help="the newest transitions Z is fine-tuned on")
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--episodes", type=int, default=50, help="held-out episodes for the belief's error")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "reacher_z_finetune.json"))
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    import dualsmc_envs  # noqa: F401  (registers the domain)

    run_dir = Path(args.run_dir)
    model = load_run(run_dir, with_buffer=True)
    buffer = model.replay_buffer
    if buffer.full:
        raise SystemExit("the buffer has wrapped; this probe reads the newest transitions as those before pos only")
    before = target_belief_over_time(model, args.episodes)
    z_model = model.policy.observation_model
    optimizer = th.optim.Adam(z_model.parameters(), lr=model.learning_rate)
    rng, logs = np.random.default_rng(0), {}
    start = time.perf_counter()
    for _ in range(args.updates):
        data = buffer._get_samples(rng.integers(buffer.pos - args.recent, buffer.pos, args.batch_size))
        loss = model._filter_losses(data, logs)[0].compute()  # Z's loss (eq. 2) with the stored particles as negatives
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    seconds = time.perf_counter() - start
    after = target_belief_over_time(model, args.episodes)
    losses = logs["observation_loss"]
    result = {
        "run_dir": str(run_dir),
        "recent": args.recent,
        "updates": args.updates,
        "seconds": round(seconds, 1),
        "z_loss_first": losses[0],
        "z_loss_last50": float(np.mean(losses[-50:])),
        "error_before": before["error"],
        "error_after": after["error"],
    }
    print(
        f"Z fine-tuned on the newest {args.recent} transitions, {args.updates} updates, {seconds:.0f} s: "
        f"loss {losses[0]:.3f} -> {result['z_loss_last50']:.3f}"
    )
    for name, errors in (("before", before["error"]), ("after", after["error"])):
        cells = ", ".join(f"{errors[t]:.3f}" for t in STEPS)
        print(f"{name}: target error at steps {STEPS}: {cells}; mean over the episode {np.mean(errors):.3f} m")
    Path(args.out).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
