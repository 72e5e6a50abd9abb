"""
``update_process`` with the actor pinned to CPU 0 and the learner process to CPU 1 (``os.sched_setaffinity`` on every
thread of each), against leaving both to the scheduler, interleaved in one process, at the paper's floor-positioning
sizes (K = 100, N = 30, M = 3, H = 10, batch 64): a probe, not a package option.

    python benchmarks/split_affinity.py [--rounds 3] [--chunk-steps 1500] [--skip-steps 300] [--threads 2]
        [--kwargs JSON] [--label NAME] [--out benchmarks/results/split_affinity.json]

The question: does the scheduler cost the split time by moving or preempting the two processes (the actor wakes the
learner at every update, and on two cores the woken one may land on the waker's core)? Each round is one ``learn``
call of ``--chunk-steps`` env steps per setting, the settings alternating; the pinning is applied at the
``--skip-steps``-th step (once the learner runs) and lifted after the round; each round is timed from that step to its
last, with the actor's mean wait for the learner per update (``learner_wait_ms``).
"""

import argparse
import json
import os
from contextlib import suppress
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from _results import paper_sizes_model, run_stamp, timed_learn, write_labelled  # benchmarks/_results.py
from stable_baselines3.common.callbacks import BaseCallback


def pin(pid: int, cpus: set[int]) -> None:
    """Every thread of process ``pid`` to ``cpus``."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        with suppress(OSError):  # a thread that ended meanwhile
            os.sched_setaffinity(int(tid), cpus)


class PinAt(BaseCallback):
    """At the ``step``-th env step: the actor to CPU 0 and the learner process to CPU 1."""

    def __init__(self, step: int) -> None:
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        if self.n_calls == self.step:
            pin(os.getpid(), {0})
            pin(self.model._learner.process.pid, {1})
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--chunk-steps", type=int, default=1500)
    parser.add_argument("--skip-steps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the split gives each side half)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--kwargs",
        default='{"discriminator_negatives": 8, "update_process": true, "compile_planner": true, "compile_update": true}',
        help="DualSMC arguments as JSON (update_process on)",
    )
    parser.add_argument("--label", default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "split_affinity.json"))
    args = parser.parse_args()
    if os.cpu_count() < 2:
        raise SystemExit("split_affinity.py needs two CPUs")
    th.set_num_threads(args.threads)
    kwargs: dict[str, Any] = json.loads(args.kwargs)
    if not kwargs.get("update_process"):
        raise SystemExit('split_affinity.py measures update_process: add "update_process": true to --kwargs')
    model = paper_sizes_model(1, args.seed, kwargs)
    model.learning_starts = 0
    model.learn(20, reset_num_timesteps=False)  # (a compiled planner compiles here)
    every = set(range(os.cpu_count()))
    rates: dict[str, list[float]] = {"free": [], "pinned": []}
    waits: dict[str, list[float]] = {"free": [], "pinned": []}
    for _ in range(args.rounds):
        for name in rates:
            pinning = PinAt(args.skip_steps) if name == "pinned" else None
            rate, wait = timed_learn(model, args.skip_steps, args.chunk_steps - args.skip_steps, callback=pinning)
            pin(os.getpid(), every)
            rates[name].append(round(rate, 2))
            waits[name].append(round(wait or 0.0, 2))
            print(f"{name}: {rates[name][-1]} env steps/s, the actor waited {waits[name][-1]} ms per update", flush=True)
    results = {
        "median_learn_steps_per_s": {k: float(np.median(v)) for k, v in rates.items()},
        "rounds": rates,
        "learner_wait_ms": waits,
        "chunk_steps": args.chunk_steps,
        "skip_steps": args.skip_steps,
        "kwargs": kwargs,
        **run_stamp(args.seed),
    }
    for key, median in results["median_learn_steps_per_s"].items():
        print(f"median {key}: {median:.1f} env steps/s")
    write_labelled(results, args.label or f"{args.threads} threads, {args.kwargs}", args.out)


if __name__ == "__main__":
    main()
