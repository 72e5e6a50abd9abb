"""
Does ``torch.compile`` pay for DualSMC at the paper's floor-positioning sizes (one env)? A probe, not a package option.

    python benchmarks/compile_probe.py [--threads 1] [--out benchmarks/results/compile_probe.json]

Times, in one process, (a) one plan (``predict``'s planner, under ``torch.inference_mode``) eager and with the whole
``SMCPlanner.plan`` compiled, and (b) the forward and backward pass of the RL losses (T, Q, π, α) eager and compiled.
Both compiled versions draw from the global RNG (``generator=None``): a ``torch.Generator`` argument cannot be traced
(``fullgraph`` fails on ``torch.randn(..., generator=g)``), which is why the package does not compile them.
"""

import argparse
import time
from pathlib import Path
from typing import Any

import torch as th
from _results import paper_sizes_model, run_stamp, timed, write_labelled


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "compile_probe.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    model = paper_sizes_model(1, args.seed, {"discriminator_negatives": 16})
    model.predict(model.get_env().reset())
    summary = model._summary
    model.policy.set_training_mode(True)
    data = model.replay_buffer.sample(64)

    def plan() -> None:
        with th.inference_mode():
            model._plan(summary, False)

    def rl_losses() -> None:
        model._rl_losses(data, {}, None).backward()

    results: dict[str, Any] = {"plan_eager_ms": timed(plan, args.repeats, 5), "rl_eager_ms": timed(rl_losses, 50, 5)}
    eager_plan, eager_rl = model.planner.plan, model._rl_losses
    for name, fn, target, attribute, eager in (
        ("plan", plan, model.planner, "plan", eager_plan),
        ("rl", rl_losses, model, "_rl_losses", eager_rl),
    ):
        setattr(target, attribute, th.compile(eager, dynamic=False))
        start = time.perf_counter()
        fn()
        fn()
        results[f"{name}_compile_s"] = time.perf_counter() - start
        results[f"{name}_compiled_ms"] = timed(fn, args.repeats if name == "plan" else 50, 5)
        setattr(target, attribute, eager)
    results.update(run_stamp(args.seed))
    write_labelled(results, args.label, args.out)


if __name__ == "__main__":
    main()
