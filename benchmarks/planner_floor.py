"""
The compute floor of acting and of a gradient update at the paper's floor-positioning sizes (K = 100, N = 30, M = 3,
H = 10, batch 64), one env.

    python benchmarks/planner_floor.py [--threads 1] [--repeats 200] [--bf16 auto|on|off] [--kwargs JSON] [--label NAME]
        [--out benchmarks/results/planner_floor.json]

Issue 3 asks for acting ≤ 4 ms per step and ``learn`` ≥ 40 env steps/s. This script asks what the arithmetic alone
costs on this CPU, independently of how well the rest of the code is written. For one plan, one acting step
(``predict``: filter update + plan) and one gradient update it measures:

1. the floating-point operations (``torch.utils.flop_counter.FlopCounterMode``);
2. with the core's peak matmul throughput (a 1024³ product, float32, and bfloat16 with ``--bf16``), the time at peak;
3. every matrix product it issues (``linear``, ``addmm``, ``baddbmm``, ``mm``, ``bmm``, backward passes included;
   recorded with a ``TorchDispatchMode``: op, shapes, dtype), replayed back to back as isolated calls on fresh tensors
   of the same shapes, in float32, in bfloat16 (``--bf16``; by default only where the CPU has AMX) and in the dtype
   each ran in: the time of the products alone, with no other op, no Python and no autograd between them;
4. the time of the thing itself, in the same process.

(2) is the floor at peak; (3) is the floor of these matrix products as the BLAS executes them at these shapes.
"""

import argparse
import json
from pathlib import Path
from typing import Any

import torch as th
from _results import paper_sizes_model, run_stamp, timed, write_labelled  # benchmarks/_results.py (on sys.path)
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

from sb3_dualsmc.dualsmc.dualsmc import cpu_has_amx_bf16

#: The matrix products recorded, by their aten name, and the function that replays each
MATMULS = {
    "aten.mm.default": th.mm,
    "aten.addmm.default": th.addmm,
    "aten.bmm.default": th.bmm,
    "aten.baddbmm.default": th.baddbmm,
    "aten.linear.default": th.nn.functional.linear,
}


class RecordMatmuls(TorchDispatchMode):
    """Records (op name, argument shapes, dtype) of every matrix product dispatched inside the mode."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[str, list[tuple[int, ...]], th.dtype]] = []

    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        if str(func) in MATMULS:
            tensors = [a for a in args if isinstance(a, th.Tensor)]
            self.calls.append((str(func), [tuple(t.shape) for t in tensors], tensors[1].dtype))
        return func(*args, **(kwargs or {}))


def replay(calls: list[tuple[str, list[tuple[int, ...]], th.dtype]], dtype: th.dtype | None, repeats: int) -> float:
    """Median milliseconds of the recorded matrix products issued back to back on fresh tensors of ``dtype`` (None:
    each in the dtype it ran in)."""
    prepared = [(MATMULS[name], [th.randn(shape, dtype=dtype or ran) for shape in shapes]) for name, shapes, ran in calls]

    def run() -> None:
        for fn, args in prepared:
            fn(*args)

    return timed(run, repeats, warmup=5)


def peak_gflops(dtype: th.dtype, size: int = 1024) -> float:
    a, b = th.randn(size, size, dtype=dtype), th.randn(size, size, dtype=dtype)
    ms = timed(lambda: th.mm(a, b), 20, warmup=3)
    return 2 * size**3 / (ms * 1e-3) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--bf16",
        choices=["auto", "on", "off"],
        default="auto",
        help="also the bfloat16 peak and replays (auto: where the CPU has AMX; elsewhere bf16 is emulated, ~1 GFLOP/s, "
        "and its replays take minutes)",
    )
    parser.add_argument(
        "--kwargs",
        default='{"discriminator_negatives": 16}',
        help="DualSMC arguments as JSON (default: the zoo entry's 16 + 16 negatives in Z's loss)",
    )
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "planner_floor.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    kwargs = json.loads(args.kwargs)
    model = paper_sizes_model(1, args.seed, kwargs)
    obs = model.get_env().reset()
    state = model.predict(obs)[1]
    summary = model._summary

    def plan() -> None:
        with th.inference_mode():
            model._plan(summary, False)

    def act() -> None:
        nonlocal state
        _, state = model.predict(obs, state=state)

    def train() -> None:
        model.train(1, 64)

    bf16 = args.bf16 == "on" or (args.bf16 == "auto" and cpu_has_amx_bf16())
    results: dict[str, Any] = {"peak_gflops_fp32": peak_gflops(th.float32)}
    if bf16:
        results["peak_gflops_bf16"] = peak_gflops(th.bfloat16)
    for name, fn in (("plan", plan), ("acting", act), ("update", train)):
        with FlopCounterMode(display=False) as counter:
            fn()
        with RecordMatmuls() as recorder:
            fn()
        calls = recorder.calls
        flops = counter.get_total_flops()
        results[f"{name}_gflop"] = flops / 1e9
        results[f"{name}_matmul_calls"] = len(calls)
        results[f"{name}_matmul_shapes"] = sorted({f"{op.split('.')[1]} {shapes} {dtype}" for op, shapes, dtype in calls})
        results[f"{name}_floor_at_fp32_peak_ms"] = flops / (results["peak_gflops_fp32"] * 1e9) * 1e3
        results[f"{name}_matmuls_replayed_as_run_ms"] = replay(calls, None, args.repeats)
        results[f"{name}_matmuls_replayed_fp32_ms"] = replay(calls, th.float32, args.repeats)
        if bf16:
            results[f"{name}_floor_at_bf16_peak_ms"] = flops / (results["peak_gflops_bf16"] * 1e9) * 1e3
            results[f"{name}_matmuls_replayed_bf16_ms"] = replay(calls, th.bfloat16, args.repeats)
        results[f"{name}_ms"] = timed(fn, args.repeats if name != "update" else args.repeats // 4)
    results["kwargs"] = kwargs
    results.update(run_stamp(args.seed))
    write_labelled(results, args.label, args.out)


if __name__ == "__main__":
    main()
