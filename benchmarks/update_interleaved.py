"""
The gradient update alone (``train(1)``, milliseconds) under two (or more) settings of one DualSMC attribute,
interleaved in one process, at the paper's floor-positioning sizes (K = 100, N = 30, M = 3, H = 10, batch 64).

    python benchmarks/update_interleaved.py --attribute discriminator_negatives --values 8 4 [--threads 1]
        [--rounds 10] [--updates 40] [--kwargs JSON] [--label NAME] [--out benchmarks/results/update_interleaved.json]

``benchmarks/speed_interleaved.py`` measures ``learn`` (acting and the update taking turns); this measures what a
lever of the update alone changes, which is what bounds ``update_process``'s learner (it runs the updates back to
back on one thread, ``benchmarks/pipeline_bound.py``). One model, its buffer filled by ``--fill-steps`` env steps of
acting; then ``--rounds`` rounds, the settings alternating, each ``--updates`` updates after two untimed ones; the
median over rounds of the mean update time is reported per setting, with every round's figure. The allocator keeps
freed memory (``tune_allocator``), as in ``learn``.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th
from _results import alternate_settings, paper_sizes_model, run_stamp, write_labelled  # benchmarks/_results.py (on sys.path)

from sb3_dualsmc.common.allocator import retain_freed_memory


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--attribute", required=True, help="the DualSMC attribute to vary (read at each update)")
    parser.add_argument("--values", nargs="+", required=True, help="its values, as JSON (false, true, 8)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--updates", type=int, default=40, help="timed updates per round")
    parser.add_argument("--fill-steps", type=int, default=500, help="env steps of acting that fill the buffer first")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kwargs", default='{"discriminator_negatives": 16}', help="DualSMC arguments as JSON")
    parser.add_argument("--label", default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "update_interleaved.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    retain_freed_memory()

    values = [json.loads(v) for v in args.values]
    model = paper_sizes_model(1, args.seed, json.loads(args.kwargs))
    model.gradient_steps, model.learning_starts = 0, 0  # acting only: fill the buffer
    model.learn(args.fill_steps)

    def measure(_value: object) -> float:
        model.train(2, model.batch_size)
        start = time.perf_counter()
        model.train(args.updates, model.batch_size)
        return round((time.perf_counter() - start) / args.updates * 1e3, 2)

    def warm_up() -> None:
        model.train(10, model.batch_size)

    rounds = alternate_settings(model, args.attribute, values, args.rounds, measure, "ms per update", warm_up)
    results = {
        "attribute": args.attribute,
        "median_update_ms": {k: float(np.median(v)) for k, v in rounds.items()},
        "rounds": rounds,
        "updates_per_round": args.updates,
        "kwargs": json.loads(args.kwargs),
        **run_stamp(args.seed),
    }
    for key, median in results["median_update_ms"].items():
        print(f"median {args.attribute}={key}: {median:.2f} ms per update")
    label = args.label or f"{args.attribute}, {args.threads} threads, {args.kwargs}"
    write_labelled(results, label, args.out)


if __name__ == "__main__":
    main()
