"""
What reduced precision would buy the planner's dominant matrix product on this CPU, and what it costs in accuracy.

    python benchmarks/matmul_precision.py [--threads 1] [--repeats 2000] [--rounds 10] [--rows 90 100 300] [--label NAME]
        [--out benchmarks/results/matmul_precision.json]

At the paper's floor sizes (N = 30 trajectories × M = 3 particles = 90 rows) most of a plan's floating-point work is a
(rows × 256) · (256 × 256) linear layer of π, T and Q (``benchmarks/planner_floor.py``). This times that one layer,
``torch.inference_mode``, in interleaved rounds (the median of the rounds' medians), for each precision torch's CPU
kernels offer:

- ``float32``: ``nn.functional.linear`` (what the planner runs where the CPU has no AMX);
- ``bfloat16``: weights and input in bfloat16 (the planner's path on AMX CPUs; emulated, slow, without AMX/AVX-512);
- ``int8 per-tensor`` / ``int8 per-channel``: FBGEMM's dynamically quantised linear (``quantized.linear_dynamic``:
  the input quantised to uint8 at each call with ``reduce_range`` (7 bits: AVX2's ``vpmaddubsw`` sums pairs of
  products in int16, which saturate with the full 8 bits), int8 weights packed once, int32 accumulation, float output);
- ``float16 weights``: FBGEMM's ``linear_dynamic_fp16`` (weights stored in float16, float32 arithmetic).

For each: the median microseconds per call and the error relative to float32, max |y − y₃₂| / max |y₃₂|, on random
weights of the network initialisation's scale and standard normal inputs. Printed and written to ``--out`` under
``--label`` (default: the machine).
"""

import argparse
import statistics
import warnings

import torch as th
from _results import machine, run_stamp, timed, write_labelled  # benchmarks/_results.py (on sys.path)

IN_FEATURES = OUT_FEATURES = 256


def precisions(weight: th.Tensor, bias: th.Tensor) -> dict:
    """The layer ``x ↦ x Wᵀ + b`` in each precision, as functions of a float32 ``x``."""
    scale = weight.abs().max().item() / 127
    per_tensor = th.ops.quantized.linear_prepack(th.quantize_per_tensor(weight, scale, 0, th.qint8), bias)
    scales = weight.abs().amax(dim=1).double() / 127
    zero_points = th.zeros(OUT_FEATURES, dtype=th.long)
    per_channel = th.ops.quantized.linear_prepack(th.quantize_per_channel(weight, scales, zero_points, 0, th.qint8), bias)
    fp16 = th.ops.quantized.linear_prepack_fp16(weight, bias)
    weight_bf16, bias_bf16 = weight.bfloat16(), bias.bfloat16()
    return {
        "float32": lambda x: th.nn.functional.linear(x, weight, bias),
        "bfloat16": lambda x: th.nn.functional.linear(x.bfloat16(), weight_bf16, bias_bf16).float(),
        "int8 per-tensor": lambda x: th.ops.quantized.linear_dynamic(x, per_tensor, True),
        "int8 per-channel": lambda x: th.ops.quantized.linear_dynamic(x, per_channel, True),
        "float16 weights": lambda x: th.ops.quantized.linear_dynamic_fp16(x, fp16),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=10, help="interleaved rounds the repeats are split into")
    parser.add_argument("--rows", type=int, nargs="+", default=[90, 100, 300], help="rows of the input (90 = N·M)")
    parser.add_argument("--label", default=None, help="the key the figures are stored under (default: the machine)")
    parser.add_argument("--out", default="benchmarks/results/matmul_precision.json")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", category=UserWarning)  # torch.ao's deprecation notices
    th.set_num_threads(args.threads)
    th.manual_seed(0)
    layer = th.nn.Linear(IN_FEATURES, OUT_FEATURES)  # PyTorch's default initialisation, as the networks'
    weight, bias = layer.weight.detach(), layer.bias.detach()
    results = {**run_stamp(0), "engine": th.backends.quantized.engine}
    with th.inference_mode():
        functions = precisions(weight, bias)
        for rows in args.rows:
            x = th.randn(rows, IN_FEATURES)
            exact = functions["float32"](x)
            # interleaved rounds, so that the machine's drift falls on every precision alike
            rounds: dict[str, list[float]] = {name: [] for name in functions}
            for _ in range(args.rounds):
                for name, fn in functions.items():
                    rounds[name].append(1e3 * timed(lambda fn=fn, x=x: fn(x), args.repeats // args.rounds, warmup=20))
            for name, fn in functions.items():
                error = ((fn(x) - exact).abs().max() / exact.abs().max()).item()
                micros = statistics.median(rounds[name])
                results[f"{rows} rows, {name}"] = {"us": round(micros, 1), "relative_error": float(f"{error:.3g}")}
    write_labelled(results, args.label or machine(), args.out)


if __name__ == "__main__":
    main()
