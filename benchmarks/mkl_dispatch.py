"""
Which of Intel MKL's code paths PyTorch's float32 matrix products take on this CPU, and what MKL's AVX2 path would
change, at the shapes of DualSMC's update and plan (paper's floor-positioning sizes): a probe, not a package option.

    python benchmarks/mkl_dispatch.py [--pairs 5] [--threads 1] [--label NAME] [--out benchmarks/results/mkl_dispatch.json]

PyTorch's x86-64 wheels link MKL, which picks its kernels by CPU vendor: on a non-Intel CPU (this AMD EPYC) it runs
its generic code path ("Intel(R) Architecture processors" in ``MKL_VERBOSE=1``'s banner) although the CPU has AVX2
and FMA. A two-line shared library that answers MKL's ``mkl_serv_intel_cpu_true()`` and ``mkl_serv_intel_cpu()``
with 1, preloaded with ``LD_PRELOAD``, makes it dispatch by instruction set alone ("Intel(R) AVX2 enabled
processors"; with the first function alone the narrow products already take the faster kernels, but the banner still
names the generic path). The setting belongs to the process, so the two run in alternating fresh processes, generic
then AVX2, ``--pairs`` times; each times every shape below (median of 300 products after 20), and MKL's banner is
recorded for each. The library is built here with ``cc``.
The end-to-end check of ``learn`` used ``benchmarks/speed_interleaved.py`` under the same ``LD_PRELOAD``
(docs/results.md, session 35).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _results import machine, timed, write_labelled  # benchmarks/_results.py (on sys.path)

#: (rows, inner, columns) of float32 products in DualSMC's update and plan at the paper's sizes (8 + 8 negatives):
#: Z's and P's 256-wide hidden layers, forward and backward, the plan's 90 rows, and the narrow products of the 2-D
#: state input and the 1- and 2-wide outputs
SHAPES = [
    (512, 256, 256),
    (1088, 256, 256),
    (256, 1088, 256),
    (64, 256, 256),
    (90, 256, 256),
    (256, 1088, 2),
    (512, 256, 2),
    (1088, 2, 256),
    (1088, 1, 256),
    (90, 256, 1),
]

SHIM = "int mkl_serv_intel_cpu_true(void) { return 1; }\nint mkl_serv_intel_cpu(void) { return 1; }\n"


def child(threads: int) -> None:
    """Time every shape in this process; print MKL's code path and the medians (µs) as JSON."""
    import torch as th

    th.set_num_threads(threads)
    times = {}
    for rows, inner, cols in SHAPES:
        a, b = th.randn(rows, inner), th.randn(inner, cols)
        times[f"{rows}x{inner}x{cols}"] = round(timed(lambda a=a, b=b: a @ b, 300, warmup=20) * 1e3, 1)  # ms → µs
    print(json.dumps(times))


def mkl_path(env: dict[str, str]) -> str:
    """MKL's banner line: which code path it dispatched to."""
    code = "import torch; torch.randn(256, 1088) @ torch.randn(1088, 2)"  # (a 4 × 4 product reports the generic path)
    out = subprocess.run([sys.executable, "-c", code], env={**env, "MKL_VERBOSE": "1"}, capture_output=True, text=True)
    lines = [line for line in out.stdout.splitlines() if "oneMKL" in line or "Intel(R) Math Kernel" in line]
    return lines[0].split(" for ", 1)[-1] if lines else "(no MKL banner: not an MKL build?)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--label", default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "mkl_dispatch.json"))
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.threads)
        return

    with tempfile.TemporaryDirectory() as tmp:
        source, shim = Path(tmp) / "shim.c", Path(tmp) / "libmkl_avx2_dispatch.so"
        source.write_text(SHIM)
        subprocess.run(["cc", "-shared", "-fPIC", "-O2", "-o", str(shim), str(source)], check=True)
        envs = {"generic": dict(os.environ), "avx2": {**os.environ, "LD_PRELOAD": str(shim)}}
        paths = {name: mkl_path(env) for name, env in envs.items()}
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in envs}
        command = [sys.executable, __file__, "--child", "--threads", str(args.threads)]
        for pair in range(args.pairs):
            for name, env in envs.items():
                output = subprocess.run(command, env=env, capture_output=True, text=True, check=True).stdout
                runs[name].append(json.loads(output.strip().splitlines()[-1]))
            print(f"pair {pair + 1} of {args.pairs} done", flush=True)
    median = {name: {shape: float(np.median([r[shape] for r in rs])) for shape in rs[0]} for name, rs in runs.items()}
    for name in envs:
        print(f"{name}: {paths[name]}")
    print(f"{'shape':>14} {'generic µs':>11} {'AVX2 µs':>9} {'ratio':>6}")
    for shape in median["generic"]:
        g, a = median["generic"][shape], median["avx2"][shape]
        print(f"{shape:>14} {g:11.1f} {a:9.1f} {g / a:6.2f}")
    results = {
        "mkl_code_path": paths,
        "median_us": median,
        "runs": runs,
        "threads": args.threads,
        "pairs": args.pairs,
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    write_labelled(results, args.label or f"{args.threads} thread(s)", args.out)


if __name__ == "__main__":
    main()
