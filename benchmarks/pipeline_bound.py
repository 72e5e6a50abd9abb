"""
What an actor-learner split into two processes would allow for one env at the paper's floor-positioning sizes
(K = 100, N = 30, M = 3, H = 10, batch 64): a probe, not a package option.

    python benchmarks/pipeline_bound.py [--seconds 40] [--kwargs JSON] [--threads 1] [--label NAME]
        [--out benchmarks/results/pipeline_bound.json]

``learn`` alternates an env step (filter update, plan, env step, store) with a gradient update on one process, so one
env's rate is 1 / (acting + update). Threads cannot overlap them (the GIL between their many small ops; session
11's ``async_update``, docs/results.md). Two processes could: an actor that steps the env with parameters one
update old and a learner that updates back to back, at 1 / max(acting, update). This script measures both loops,
each in its own fresh process on ``--threads`` intra-op threads:

1. **alone**: the actor loop (``learn`` with ``gradient_steps=0``: every env step acts through the filter and the
   planner and stores the transition, no update) and the learner loop (``train(1)`` back to back on a buffer filled
   by 1,000 random steps), one after the other;
2. **together**: both at once, one per core, as the two processes of such a split would run.

It reports env steps per second of the actor, updates per second of the learner, and their minimum together: the
most that the split would give (it leaves out the cost of shipping transitions and parameters between processes).
"""

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

from _results import paper_sizes_model, run_stamp, write_labelled  # benchmarks/_results.py (on sys.path)


def loop(role: str, kwargs: dict[str, Any], threads: int, seconds: float, seed: int, start: Any, out: Any) -> None:
    """One process: build the model, wait for ``start``, run ``role``'s loop for ``seconds``; put its rate on ``out``."""
    import torch as th

    th.set_num_threads(threads)
    model = paper_sizes_model(1, seed, kwargs)
    if role == "actor":
        model.gradient_steps, model.learning_starts = 0, 0  # act through the planner, never update

        def step(n: int) -> None:
            model.learn(n, reset_num_timesteps=False)

    else:

        def step(n: int) -> None:
            model.train(n, model.batch_size)

    step(50)  # warm-up (allocator, caches; compiles when kwargs ask for it)
    start.wait()
    count, begin = 0, time.perf_counter()
    while time.perf_counter() - begin < seconds:
        step(20)
        count += 20
    out.put((role, count / (time.perf_counter() - begin)))


def measure(roles: list[str], kwargs: dict[str, Any], threads: int, seconds: float, seed: int) -> dict[str, float]:
    """Run ``roles`` in fresh processes started at the same moment; their rates by role."""
    ctx = mp.get_context("spawn")
    start, out = ctx.Barrier(len(roles)), ctx.Queue()
    procs = [ctx.Process(target=loop, args=(r, kwargs, threads, seconds, seed, start, out)) for r in roles]
    for p in procs:
        p.start()
    rates = dict(out.get() for _ in procs)
    for p in procs:
        p.join()
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=40.0, help="timed seconds of each loop")
    parser.add_argument("--threads", type=int, default=1, help="intra-op torch threads of each process")
    parser.add_argument("--kwargs", default='{"discriminator_negatives": 16}', help="DualSMC keyword arguments (JSON)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "pipeline_bound.json"))
    args = parser.parse_args()
    kwargs = json.loads(args.kwargs)
    actor_alone = measure(["actor"], kwargs, args.threads, args.seconds, args.seed)["actor"]
    learner_alone = measure(["learner"], kwargs, args.threads, args.seconds, args.seed)["learner"]
    together = measure(["actor", "learner"], kwargs, args.threads, args.seconds, args.seed)
    results: dict[str, Any] = {
        "kwargs": kwargs,
        "seconds": args.seconds,
        "actor_alone_env_steps_per_s": actor_alone,
        "learner_alone_updates_per_s": learner_alone,
        "sequential_bound_env_steps_per_s": 1 / (1 / actor_alone + 1 / learner_alone),
        "actor_together_env_steps_per_s": together["actor"],
        "learner_together_updates_per_s": together["learner"],
        "split_bound_env_steps_per_s": min(together.values()),
    }
    results.update(run_stamp(args.seed))
    results["threads"] = args.threads  # of each process (run_stamp reads this parent's, which computes nothing)
    write_labelled(results, args.label, args.out)


if __name__ == "__main__":
    main()
