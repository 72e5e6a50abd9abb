"""
``learn`` speed of DualSMC under two settings that cannot be switched inside one process (e.g. ``tune_allocator``,
a setting of the process's allocator), in alternating fresh processes, at the paper's floor-positioning sizes
(K = 100, N = 30, M = 3, H = 10, batch 64).

    python benchmarks/speed_processes.py --kwargs-a '{"tune_allocator": false}' --kwargs-b '{"tune_allocator": true}'
        [--pairs 4] [--learn-steps 240] [--n-envs 1] [--threads 2] [--label NAME]
        [--out benchmarks/results/speed_processes.json]

This machine's speed drifts by tens of percent within minutes (docs/results.md, "Speed"), so the two settings run in
alternation, A B A B ..., ``--pairs`` times, each in a new process: the model (its buffer filled by random actions),
ten warm-up updates, then the median of 40 gradient updates with the page faults they cause, the median of 100
acting steps, and ``learn`` env steps per second over ``--learn-steps`` steps (one update per env step). The
medians over the pairs are reported per setting, with every process's figures. Both settings get
``--base-kwargs`` (default ``{"discriminator_negatives": 16}``) under their own.
"""

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

# benchmarks/_results.py (the script's folder is on sys.path)
from _results import machine, paper_sizes_model, timed, write_labelled


def measure(kwargs: dict, n_envs: int, threads: int, learn_steps: int, seed: int) -> dict[str, float]:
    """One process's figures (run in the child)."""
    import torch as th  # in the child only: the parent just starts processes

    th.set_num_threads(threads)
    model = paper_sizes_model(n_envs, seed, kwargs)  # its learn() applies the process-wide settings (tune_allocator)
    env = model.get_env()
    obs = env.reset()
    state = model.predict(obs)[1]
    for _ in range(10):
        model.train(1, model.batch_size)

    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    update_ms = timed(lambda: model.train(1, model.batch_size), 40, warmup=0)
    faults_per_update = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults) / 40
    acting_ms = timed(lambda: model.predict(obs, state=state), 100, warmup=0)
    model.learning_starts = 0
    start = time.perf_counter()
    model.learn(learn_steps, reset_num_timesteps=False)
    return {
        "learn_steps_per_s": learn_steps / (time.perf_counter() - start),
        "update_ms": update_ms,
        "faults_per_update": faults_per_update,
        "acting_ms": acting_ms,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kwargs-a", required=True, help="setting A: DualSMC arguments as JSON")
    parser.add_argument("--kwargs-b", required=True, help="setting B: DualSMC arguments as JSON")
    parser.add_argument("--base-kwargs", default='{"discriminator_negatives": 16}', help="arguments of both, as JSON")
    parser.add_argument("--pairs", type=int, default=4)
    parser.add_argument("--learn-steps", type=int, default=240)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--label", default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "speed_processes.json"))
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)  # internal: measure one setting and print it
    args = parser.parse_args()
    base = json.loads(args.base_kwargs)
    if args.child is not None:
        print(json.dumps(measure({**base, **json.loads(args.child)}, args.n_envs, args.threads, args.learn_steps, args.seed)))
        return

    settings = {"A": args.kwargs_a, "B": args.kwargs_b}
    runs: dict[str, list[dict[str, float]]] = {"A": [], "B": []}
    for pair in range(args.pairs):
        for name, kwargs in settings.items():
            command = [sys.executable, __file__, *sys.argv[1:], "--child", kwargs]
            output = subprocess.run(command, capture_output=True, text=True, check=True).stdout
            runs[name].append(json.loads(output.strip().splitlines()[-1]))
            figures = ", ".join(f"{key} {value:.1f}" for key, value in runs[name][-1].items())
            print(f"pair {pair + 1}, {name} {kwargs}: {figures}", flush=True)
    results = {
        "settings": {name: {**base, **json.loads(kwargs)} for name, kwargs in settings.items()},
        "median": {name: {key: float(np.median([r[key] for r in rs])) for key in rs[0]} for name, rs in runs.items()},
        "runs": runs,
        "n_envs": args.n_envs,
        "threads": args.threads,
        "learn_steps": args.learn_steps,
        "machine": machine(),
        "seed": args.seed,
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    label = args.label or f"{args.kwargs_a} vs {args.kwargs_b}, {args.n_envs} envs, {args.threads} threads"
    write_labelled(results, label, args.out)


if __name__ == "__main__":
    main()
