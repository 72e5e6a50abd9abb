"""
Python allocations left behind per gradient update, at the paper's floor-positioning sizes.

    python benchmarks/memory_per_update.py [--updates 1000 3000] [--warmup 300] [--threads 1] [--kwargs JSON]
        [--label NAME] [--out benchmarks/results/memory_per_update.json]

The resident-memory traces of ``speed.py --long-steps`` cannot see a leak of tens of bytes per update (the allocator's
pools move RSS by megabytes). This script asks ``tracemalloc`` instead: after ``--warmup`` updates it takes a snapshot,
then runs updates and takes one after each of the ``--updates`` counts (cumulative, in the same process, each after a
``gc.collect()``). A snapshot's difference from the first is what is live then and was not before: a fixed part (the
last update's batch, optimizer and autograd caches, pools that grew once) and, if anything leaks, a part that grows
with the number of updates. The slope between the first and the last count is the growth per update (bytes); the
largest differences by traceback at the last count say where the fixed part lives. ``tracemalloc`` sees Python's
allocations (objects, and tensors' Python wrappers), not the tensors' storage from torch's C++ allocator: those are
counted by the gc census also recorded (objects gc tracks, tensors among them and their bytes, before and after; the
objects also at each count, so that a container left per update shows as a slope). Objects on the
interpreter's free lists (floats, tuples, dicts, ... kept for reuse) still count as allocated for ``tracemalloc``, at
the line that first made them: a fixed part that fills once, then stops growing.
"""

import argparse
import gc
import json
import tracemalloc
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th

# benchmarks/_results.py (the script's folder is on sys.path)
from _results import paper_sizes_model, run_stamp, write_labelled

ROOT = Path(__file__).resolve().parents[1]


def gc_census() -> tuple[int, int, int]:
    """
    After ``gc.collect()``: the number of objects the garbage collector tracks (containers, tensors, modules, ...; not
    ints, strings or objects on the interpreter's free lists), how many of them are tensors, and those tensors' bytes
    (storage sizes, views counted each). An update that leaves a container or a tensor behind raises the first two.
    """
    gc.collect()
    objects = gc.get_objects()
    with warnings.catch_warnings():  # isinstance on torch.distributed's deprecated reduce_op warns
        warnings.simplefilter("ignore", FutureWarning)
        tensors = [obj for obj in objects if isinstance(obj, th.Tensor)]
    size = sum(t.untyped_storage().nbytes() for t in tensors if t.layout == th.strided)
    return len(objects), len(tensors), size


def package_frame(traceback: tracemalloc.Traceback) -> tracemalloc.Frame:
    """The most recent frame of a traceback in ``sb3_dualsmc`` (where the package asked for the memory), else the most
    recent frame."""
    ours = [frame for frame in traceback if "sb3_dualsmc" in frame.filename]
    return ours[-1] if ours else traceback[-1]


def allocation_growth(
    run_updates: Callable[[int], None], warmup: int, counts: list[int], top: int = 5, frames: int = 25
) -> dict[str, Any]:
    """
    What ``run_updates(n)`` (n more updates) leaves live, traced by ``tracemalloc``: after ``warmup`` updates a first
    snapshot, then one after each of the cumulative ``counts`` (sorted, at least two), each after ``gc.collect()``.

    :return: ``bytes_more_after`` (count -> bytes live then and not at the first snapshot), ``bytes_per_update`` (the
        slope between the first and the last count), ``gc_census_before_after`` (:func:`gc_census` before the first
        snapshot and after the last), ``gc_objects_after`` (count -> the objects gc tracks then) and ``largest`` (the
        ``top`` largest growths by traceback at the last count: bytes, blocks, ``at`` (the package's line,
        :func:`package_frame`) and the last six frames)
    :param frames: frames of each allocation's traceback that ``tracemalloc`` keeps (1 is fastest; 25 says where)
    """
    if len(counts) < 2 or counts[0] <= 0 or sorted(counts) != list(counts):
        raise ValueError(f"counts must be at least two increasing positive update counts, got {counts}")
    run_updates(warmup)
    census_before = gc_census()  # (before tracing: the census's own list is not the model's)
    tracemalloc.start(frames)
    try:
        ignore = [tracemalloc.Filter(False, tracemalloc.__file__)]
        first = tracemalloc.take_snapshot().filter_traces(ignore)
        done, differences, objects, snapshot = 0, {}, {}, None
        for n in counts:
            run_updates(n - done)
            done, snapshot = n, None  # (the last count's snapshot is not counted at this one)
            gc.collect()
            objects[n] = len(gc.get_objects())  # (the list is freed before the snapshot)
            snapshot = tracemalloc.take_snapshot().filter_traces(ignore)
            differences[n] = sum(d.size_diff for d in snapshot.compare_to(first, "filename"))
    finally:
        tracemalloc.stop()
    slope = (differences[counts[-1]] - differences[counts[0]]) / (counts[-1] - counts[0])
    largest = [
        {
            "bytes": d.size_diff,
            "blocks": d.count_diff,
            "at": str(package_frame(d.traceback)),
            "traceback": "\n".join(d.traceback.format(limit=6)),
        }
        for d in snapshot.compare_to(first, "traceback")[:top]
        if d.size_diff > 0
    ]
    del first, snapshot  # (the snapshots' own objects are not the model's)
    census_after = gc_census()  # (a few objects more than census_before are this function's own: its results)
    return {
        "bytes_more_after": differences,
        "bytes_per_update": slope,
        "gc_census_before_after": [list(census_before), list(census_after)],
        "gc_objects_after": objects,
        "largest": largest,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, nargs="+", default=[1000, 3000], help="cumulative update counts")
    parser.add_argument("--warmup", type=int, default=300, help="updates before the first snapshot")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kwargs", default='{"discriminator_negatives": 8}', help="DualSMC arguments, as JSON")
    parser.add_argument("--top", type=int, default=5, help="tracebacks printed")
    parser.add_argument("--label", default=None)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "memory_per_update.json"))
    args = parser.parse_args()
    counts = sorted(args.updates)
    th.set_num_threads(args.threads)
    kwargs = json.loads(args.kwargs)
    model = paper_sizes_model(1, args.seed, kwargs)

    def run_updates(n: int) -> None:
        model.train(gradient_steps=n, batch_size=model.batch_size)

    growth = allocation_growth(run_updates, args.warmup, counts, args.top)
    objects_before = growth["gc_census_before_after"][0][0]
    for n, difference in growth["bytes_more_after"].items():
        more_objects = growth["gc_objects_after"][n] - objects_before
        print(f"after {n} updates: {difference} bytes and {more_objects} gc-tracked objects more than after the warm-up")
    for d in growth["largest"]:
        print(f"+{d['bytes']} B in {d['blocks']} blocks, at\n{d['traceback']}")
    results = {
        **run_stamp(args.seed),
        "kwargs": kwargs,
        "warmup_updates": args.warmup,
        "bytes_more_after": {str(n): b for n, b in growth["bytes_more_after"].items()},
        "bytes_per_update": round(growth["bytes_per_update"], 2),
        "gc_census_before_after": growth["gc_census_before_after"],
        "gc_objects_after": {str(n): k for n, k in growth["gc_objects_after"].items()},
        "largest_by_traceback": [{k: d[k] for k in ("bytes", "blocks", "at")} for d in growth["largest"]],
    }
    write_labelled(results, args.label or f"updates {counts}, {args.kwargs}", args.out)


if __name__ == "__main__":
    main()
