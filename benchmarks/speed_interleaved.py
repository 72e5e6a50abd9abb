"""
``learn`` env steps per second of DualSMC under two (or more) settings of one attribute, interleaved in one process,
at the paper's floor-positioning sizes (K = 100, N = 30, M = 3, H = 10, batch 64).

    python benchmarks/speed_interleaved.py --attribute parallel_update --values false true [--n-envs 8] [--threads 2]
        [--chunk-steps 240] [--skip-steps 0] [--rounds 4] [--kwargs JSON] [--label NAME]
        [--out benchmarks/results/speed_interleaved.json]

This machine's speed drifts by tens of percent within minutes (docs/results.md, "Speed"), so two settings measured one
after the other in separate processes are not comparable. Here one model learns ``--rounds`` rounds of
``--chunk-steps`` env steps per setting, the settings alternating, and the median over rounds is reported per setting
(with every round's figure). The attribute is set on the model between chunks (it must be one that DualSMC reads
at each step or update, e.g. ``parallel_update``). One gradient update per env step, as ``benchmarks/speed.py``.
With ``--skip-steps S`` each round is timed from its S-th env step, leaving out what each ``learn`` call pays once
(``update_process`` starts its learner process at the first update), whose seconds are reported as ``startup_s``.
With ``update_process`` on, ``learner_wait_ms`` is the mean time the actor waited for each update over the timed steps
(the logger's ``time/learner_wait_ms``): which side of the split bounds it.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th

# benchmarks/_results.py
from _results import StepClock, alternate_settings, mean_wait_ms, paper_sizes_model, run_stamp, wait_total, write_labelled


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--attribute", required=True, help="the DualSMC attribute to vary")
    parser.add_argument("--values", nargs="+", required=True, help='its values, as JSON (false, true, 8, "auto")')
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--chunk-steps", type=int, default=240)
    parser.add_argument("--skip-steps", type=int, default=0, help="env steps of each round left out of its timing")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kwargs", default='{"discriminator_negatives": 16}', help="DualSMC arguments as JSON")
    parser.add_argument("--label", default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "speed_interleaved.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    values = [json.loads(v) for v in args.values]
    model = paper_sizes_model(args.n_envs, args.seed, json.loads(args.kwargs))
    model.learning_starts = 0
    startup: dict[str, list[float]] = {json.dumps(v): [] for v in values}
    skip = args.skip_steps // args.n_envs  # vector steps
    timed_steps = args.chunk_steps - skip * args.n_envs

    waits: dict[str, list[float]] = {json.dumps(v): [] for v in values}

    def measure(value: object) -> float:
        clock = StepClock(skip)
        start = time.perf_counter()
        # no log dump inside the chunk: the logger keeps the mean actor wait over all of it
        model.learn(args.chunk_steps, reset_num_timesteps=False, callback=clock, log_interval=10**9)
        end = time.perf_counter()
        wait = mean_wait_ms(clock.waits, wait_total(model.logger))
        if wait is not None:
            waits[json.dumps(value)].append(round(wait, 2))
            print(
                f"{args.attribute}={json.dumps(value)}: the actor waited {wait:.2f} ms per update for the learner", flush=True
            )
        begin = clock.at if skip else start
        if skip:  # what the skipped steps took beyond their share at the timed rate
            startup[json.dumps(value)].append(round((begin - start) - skip * args.n_envs * (end - begin) / timed_steps, 2))
        return round(timed_steps / (end - begin), 2)

    def warm_up() -> None:  # (a compiled planner compiles here, untimed)
        model.learn(10 * args.n_envs, reset_num_timesteps=False)

    rounds = alternate_settings(model, args.attribute, values, args.rounds, measure, "env steps/s", warm_up)
    results = {
        "attribute": args.attribute,
        "median_learn_steps_per_s": {k: float(np.median(v)) for k, v in rounds.items()},
        "rounds": rounds,
        "n_envs": args.n_envs,
        "chunk_steps": args.chunk_steps,
        "skip_steps": args.skip_steps,
        **({"startup_s": startup} if skip else {}),
        **({"learner_wait_ms": {k: v for k, v in waits.items() if v}} if any(waits.values()) else {}),
        "kwargs": json.loads(args.kwargs),
        **run_stamp(args.seed),
    }
    for key, median in results["median_learn_steps_per_s"].items():
        print(f"median {args.attribute}={key}: {median:.1f} env steps/s")
    label = args.label or f"{args.attribute}, {args.n_envs} envs, {args.threads} threads"
    write_labelled(results, label, args.out)


if __name__ == "__main__":
    main()
