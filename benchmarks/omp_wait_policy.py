"""
``learn``'s rate under OpenMP's wait policy and torch's thread count, on a quiet machine and beside a busy process.

    python benchmarks/omp_wait_policy.py [--steps 200] [--timeout 300] [--out benchmarks/results/omp_wait_policy.json]

``OMP_WAIT_POLICY`` is read when the OpenMP runtime starts, so each configuration runs in a fresh child process: DualSMC
at the paper's floor sizes (one env, ``discriminator_negatives=16``), 50 untimed ``learn`` steps, then ``--steps`` timed
ones and 30 timed gradient updates. Configurations: 1 or 2 torch threads × the runtime's default policy or
``PASSIVE``, first alone, then beside a neighbour process that keeps one core busy (one thread of 256 × 256 matmuls,
as another training run would). A child that does not finish within ``--timeout`` seconds is recorded as such.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from _results import run_stamp, write_labelled

CHILD = """
import sys, time
sys.path.insert(0, {bench!r})
import torch as th
from _results import paper_sizes_model, timed
th.set_num_threads({threads})
model = paper_sizes_model(1, 0, {{"discriminator_negatives": 16}})
model.learning_starts = 0
model.learn(50, reset_num_timesteps=False)
start = time.perf_counter()
model.learn({steps}, reset_num_timesteps=False)
rate = {steps} / (time.perf_counter() - start)
print(rate, timed(lambda: model.train(1, 64), 30))
"""

NEIGHBOUR = "import torch as th\nth.set_num_threads(1)\na = th.randn(256, 256)\nwhile True:\n    a = (a @ a).tanh()\n"


def run_child(threads: int, policy: str | None, steps: int, timeout: float) -> dict[str, float | str]:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if policy is not None:
        env["OMP_WAIT_POLICY"] = policy
    code = CHILD.format(bench=str(Path(__file__).parent), threads=threads, steps=steps)
    command = [sys.executable, "-c", code]
    try:
        out = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout, check=True)
    except subprocess.TimeoutExpired:
        return {"result": f"did not finish in {timeout:.0f} s"}
    rate, update_ms = (float(x) for x in out.stdout.split()[-2:])
    return {"learn_steps_per_s": round(rate, 1), "update_ms": round(update_ms, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--timeout", type=float, default=300)
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "omp_wait_policy.json"))
    args = parser.parse_args()
    results: dict[str, object] = {}
    for neighbour in (False, True):
        busy = subprocess.Popen([sys.executable, "-c", NEIGHBOUR]) if neighbour else None
        time.sleep(2 if neighbour else 0)
        try:
            for threads in (1, 2):
                for policy in (None, "PASSIVE"):
                    key = f"{'beside a busy process' if neighbour else 'quiet'}, {threads} thread(s), {policy or 'default'}"
                    results[key] = run_child(threads, policy, args.steps, args.timeout)
                    print(key, json.dumps(results[key]), flush=True)
        finally:
            if busy is not None:
                busy.kill()
    results.update({k: v for k, v in run_stamp(0).items() if k != "threads"})  # each key names its child's threads
    write_labelled(results, args.label, args.out)


if __name__ == "__main__":
    main()
