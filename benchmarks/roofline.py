"""
The arithmetic of one env step at the paper's floor-positioning sizes (K = 100, N = 30, M = 3, H = 10, batch 64)
against this machine's matrix products: how much of an acting step and of a gradient update is bound by the matrix
products alone, and so an upper bound on one env's ``learn`` speed that no removal of overhead can pass.

    python benchmarks/roofline.py [--threads 1 2] [--kwargs JSON] [--label NAME] [--out benchmarks/results/roofline.json]

1. **Counted.** The torch profiler (``with_flops``) records every matrix product (``mm``, ``addmm``, ``bmm``,
   ``baddbmm``) of one ``predict`` (the filter update and the plan), of one plan alone, and of one gradient update
   (``train(1, 64)``), with its shapes: the floating-point operations per env step (2 per multiply-add).
2. **Each product at its best.** Every recorded shape is timed alone, warm, at each thread count, in the fastest of
   its layouts (each operand row- or column-major, and the product computed directly or transposed, Cᵀ = Bᵀ Aᵀ):
   the time the products would take if each ran as fast as BLAS runs it in isolation and nothing else cost anything.
   Summed with their counts: the **product floor** of acting and of the update. Beside it, the peak of a large
   (2048 × 256) × (256 × 256) product, and the floor at that peak (FLOPs ÷ peak).
3. **Measured.** ``predict`` and one update as ``speed.py`` times them (medians), so that the share of each above
   its floor is the overhead (elementwise work, the optimizer, Python, autograd) that the other levers attack.

The ceiling printed for ``learn`` is 1000 ÷ (acting floor + update floor) env steps per second at one update per env
step: the speed with every non-product cost removed and every product at its isolated best. Bias terms of ``addmm``
and ``baddbmm`` are left out of the floor (memory-bound, small). Results are printed and merged into the JSON file
under ``--label`` with the machine.
"""

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

import torch as th
from _results import RESULTS_DIR, paper_sizes_model, run_stamp, timed, write_labelled

#: The profiler's names of the matrix products counted.
PRODUCTS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def recorded_products(fn: Any, calls: int = 10) -> tuple[float, list[tuple[tuple[int, ...], tuple[int, ...], float]]]:
    """
    The matrix products of one call of ``fn``: (FLOPs per call, [(A's shape, B's shape, calls per fn call)]), A @ B
    being the product (for ``addmm``/``baddbmm`` the two matrix operands; batched shapes keep their batch).
    """
    from torch.profiler import ProfilerActivity, profile

    for _ in range(3):
        fn()
    with profile(activities=[ProfilerActivity.CPU], with_flops=True, record_shapes=True) as prof:
        for _ in range(calls):
            fn()
    flops, shapes = 0.0, []
    for event in prof.key_averages(group_by_input_shape=True):
        if event.key not in PRODUCTS or not event.input_shapes:
            continue
        flops += event.flops / calls
        operands = event.input_shapes[1:3] if event.key in ("aten::addmm", "aten::baddbmm") else event.input_shapes[:2]
        shapes.append((tuple(operands[0]), tuple(operands[1]), event.count / calls))
    return flops, shapes


def _layouts(shape: tuple[int, ...]) -> list[th.Tensor]:
    """A random tensor of ``shape``, row-major and column-major (a transposed view of its last two dimensions)."""
    row = th.randn(*shape)
    col = th.randn(*shape[:-2], shape[-1], shape[-2]).transpose(-1, -2)
    return [row, col]


def best_product_ms(a_shape: tuple[int, ...], b_shape: tuple[int, ...], repeats: int = 100) -> float:
    """Median milliseconds of A @ B in the fastest of its layouts: each operand row- or column-major, computed as
    A @ B or as (Bᵀ @ Aᵀ)ᵀ."""
    best = float("inf")
    for a in _layouts(a_shape):
        for b in _layouts(b_shape):
            best = min(best, timed(lambda a=a, b=b: th.matmul(a, b), repeats))
            at, bt = a.transpose(-1, -2), b.transpose(-1, -2)
            best = min(best, timed(lambda at=at, bt=bt: th.matmul(bt, at), repeats))
    return best


def floor_ms(shapes: list[tuple[tuple[int, ...], tuple[int, ...], float]], cache: dict[Any, float]) -> float:
    """The product floor: each recorded product at its best time, times its count, summed (ms per call)."""
    total = 0.0
    for a_shape, b_shape, count in shapes:
        key = (a_shape, b_shape, th.get_num_threads())
        if key not in cache:
            cache[key] = best_product_ms(a_shape, b_shape)
        total += cache[key] * count
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts measured")
    parser.add_argument("--kwargs", default='{"discriminator_negatives": 16}', help="DualSMC arguments as JSON")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(RESULTS_DIR / "roofline.json"))
    args = parser.parse_args()
    kwargs = json.loads(args.kwargs)

    th.set_num_threads(args.threads[0])
    model = paper_sizes_model(1, args.seed, kwargs)
    env = model.get_env()
    obs = env.reset()
    state = model.predict(obs)[1]

    def act() -> None:
        nonlocal state
        _, state = model.predict(obs, state=state)

    summary = model._summary
    parts = {"acting": act, "plan": lambda: model._plan(summary, False), "update": lambda: model.train(1, 64)}
    rows: dict[int, dict[str, float]] = {}
    for threads in args.threads:  # measured first: a profiled process runs slower afterwards
        th.set_num_threads(threads)
        rows[threads] = {
            f"{name}_measured_ms": statistics.median(timed(fn, 30 if name == "update" else 100) for _ in range(3))
            for name, fn in parts.items()
        }
    counted = {name: recorded_products(fn) for name, fn in parts.items()}
    results: dict[str, Any] = {name + "_mflop": round(flops / 1e6, 1) for name, (flops, _) in counted.items()}
    results["mflop_per_env_step"] = round((counted["acting"][0] + counted["update"][0]) / 1e6, 1)
    cache: dict[Any, float] = {}
    peak_a, peak_b = th.randn(2048, 256), th.randn(256, 256)
    for threads, row in rows.items():
        th.set_num_threads(threads)
        peak = 2 * 2048 * 256 * 256 / timed(lambda: peak_a @ peak_b, 200) / 1e6  # GFLOP/s
        row["peak_gflops"] = peak
        for name, (flops, shapes) in counted.items():
            row[f"{name}_floor_ms"] = floor_ms(shapes, cache)
            row[f"{name}_at_peak_ms"] = flops / peak / 1e6
        row["learn_ceiling_steps_per_s"] = 1e3 / (row["acting_floor_ms"] + row["update_floor_ms"])
        row["learn_at_measured_steps_per_s"] = 1e3 / (row["acting_measured_ms"] + row["update_measured_ms"])
        results[f"threads_{threads}"] = {key: round(value, 2) for key, value in row.items()}
    results.update(run_stamp(args.seed))
    results["threads"] = args.threads
    results["kwargs"] = kwargs
    write_labelled(results, args.label, Path(args.out))


if __name__ == "__main__":
    main()
