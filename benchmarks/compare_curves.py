"""
Two groups of learning curves (``floor_positioning.py`` JSON files, one per seed) side by side: is a speed lever's
curve "unchanged within seed noise"?

    python benchmarks/compare_curves.py --a benchmarks/results/floor_fourier_noz_seed0.json floor_1env_seed1.json \
        --b floor_8envs_seed0.json floor_8envs_seed1.json floor_8envs_seed2.json --labels "1 env" "8 envs" \
        [--every 10000] [--up-to 90000] [--eval-episodes 50] [--out benchmarks/results/curves_1env_vs_8envs.json]

At each common curve point (every ``--every`` env steps up to ``--up-to``) it prints each run's success, each
group's mean and standard deviation over its seeds, and the difference of the means with its standard error
(from the seeds' spread, and from the binomial noise of the validation episodes per point; the runs must share
their validation episodes, checked unless ``--allow-different-episodes``, and the points' recorded episode counts
are used). Over all points it
gives each run's mean success (the area under its curve) and a permutation test of the two groups' mean areas:
the share of the ways of splitting the runs into groups of those sizes whose difference is at least as large as the
observed one (exact, every split enumerated). With two or three seeds a group this is a coarse test: it can only
say that a difference is not shown, not that there is none. Relative paths that do not exist as given are looked up
in benchmarks/results/.
"""

import argparse
import itertools
import json
import math
from pathlib import Path

import numpy as np
from _results import load_result  # benchmarks/_results.py (the script's folder is on sys.path)


def load_curve(record: dict) -> dict[int, float]:
    """env steps -> success rate of one run's curve (its result record)."""
    return {int(point["env_steps"]): float(point["success_rate"]) for point in record["curve"]}


def validation_episodes(
    records: dict[str, dict], steps: list[int], default_episodes: int, allow_different: bool = False
) -> dict[int, int]:
    """
    Check that every run's curve points (``records``: path -> result record) were measured on the same validation
    episodes, and return the number of episodes behind each point (env steps -> n). The episodes are seeds
    ``curve_seed_offset + i`` (runs that do not record the offset used the held-out seeds, as ``floor_positioning.py``
    assumes on resuming them); the points' ``eval_episodes`` (recorded since session 26) must agree, and
    ``default_episodes`` stands in where none is recorded. Runs on different episodes are not paired: their
    difference carries the episodes' sampling noise as well as the seeds'. That is refused, naming the runs, unless
    ``allow_different`` (then printed as a warning).
    """
    from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET

    offsets = {path: record.get("curve_seed_offset", HELD_OUT_SEED_OFFSET) for path, record in records.items()}
    if len(set(offsets.values())) > 1:
        message = f"the runs' curves were measured on different validation episodes (curve_seed_offset): {offsets}"
        if not allow_different:
            raise SystemExit(f"{message}; --allow-different-episodes compares them anyway")
        print(f"warning: {message}")
    episodes = {}
    for s in steps:
        recorded = {
            path: int(point.get("eval_episodes", default_episodes))
            for path, record in records.items()
            for point in record["curve"]
            if int(point["env_steps"]) == s
        }
        if len(set(recorded.values())) > 1:
            raise SystemExit(f"the runs' points at {s} env steps were measured on different numbers of episodes: {recorded}")
        episodes[s] = next(iter(recorded.values()))
    return episodes


def permutation_p_value(a: list[float], b: list[float]) -> float:
    """Exact two-sided permutation test of mean(a) − mean(b) over every split of the pooled values."""
    pooled, n_a = np.array(a + b), len(a)
    observed = abs(np.mean(a) - np.mean(b))
    splits = list(itertools.combinations(range(len(pooled)), n_a))
    extreme = 0
    for idx in splits:
        mask = np.zeros(len(pooled), dtype=bool)
        mask[list(idx)] = True
        extreme += abs(pooled[mask].mean() - pooled[~mask].mean()) >= observed - 1e-12
    return extreme / len(splits)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--a", nargs="+", required=True, help="curve JSON files of group A (one per seed)")
    parser.add_argument("--b", nargs="+", required=True, help="curve JSON files of group B")
    parser.add_argument("--labels", nargs=2, default=["A", "B"])
    parser.add_argument("--every", type=int, default=10_000)
    parser.add_argument("--up-to", type=int, default=90_000)
    parser.add_argument(
        "--eval-episodes", type=int, default=50, help="episodes behind each curve point, where the curve does not record it"
    )
    parser.add_argument(
        "--allow-different-episodes",
        action="store_true",
        help="compare runs whose curves were measured on different validation episodes (refused by default)",
    )
    parser.add_argument("--out", default=None)
    args = parser.parse_args()

    records = {path: load_result(path) for path in [*args.a, *args.b]}
    groups = {
        label: [load_curve(records[p]) for p in paths] for label, paths in zip(args.labels, (args.a, args.b), strict=True)
    }
    steps = [s for s in range(args.every, args.up_to + 1, args.every) if all(s in c for g in groups.values() for c in g)]
    if not steps:
        raise SystemExit("no curve point common to every run at the requested steps")
    episodes = validation_episodes(records, steps, args.eval_episodes, args.allow_different_episodes)
    rows = []
    header = f"{'env steps':>9} | " + " | ".join(f"{label} (runs; mean ± sd)" for label in groups) + " | B − A ± se"
    print(header)
    for s in steps:
        row: dict = {"env_steps": s}
        cells = []
        for label, curves in groups.items():
            values = [100 * c[s] for c in curves]
            row[label] = values
            cells.append(f"{'/'.join(f'{v:.0f}' for v in values)}; {np.mean(values):.1f} ± {np.std(values, ddof=1):.1f}")
        a_vals, b_vals = (np.array(row[label]) for label in groups)
        # standard error of the difference of the means: seed spread (ddof 1) or, if larger, the episodes' binomial noise
        n_ep = episodes[s]
        binomial = [np.sqrt(np.mean(v) / 100 * (1 - np.mean(v) / 100) / (n_ep * len(v))) * 100 for v in (a_vals, b_vals)]
        seeds = [np.std(v, ddof=1) / np.sqrt(len(v)) for v in (a_vals, b_vals)]
        se = float(np.hypot(max(seeds[0], binomial[0]), max(seeds[1], binomial[1])))
        row["difference"], row["se"] = float(b_vals.mean() - a_vals.mean()), se
        rows.append(row)
        print(f"{s:>9} | " + " | ".join(cells) + f" | {row['difference']:+.1f} ± {se:.1f}")
    areas = {label: [float(np.mean([100 * c[s] for s in steps])) for c in curves] for label, curves in groups.items()}
    (la, a_area), (lb, b_area) = areas.items()
    p_value = permutation_p_value(a_area, b_area)
    runs = {label: ", ".join(f"{v:.1f}" for v in values) for label, values in areas.items()}
    # the observed split alone, and with equal group sizes its mirror too, are as extreme as the observation
    smallest = (2 if len(a_area) == len(b_area) else 1) / math.comb(len(a_area) + len(b_area), len(a_area))
    print(
        f"mean success over {steps[0]}-{steps[-1]}: {la} {runs[la]} (mean {np.mean(a_area):.1f}); "
        f"{lb} {runs[lb]} (mean {np.mean(b_area):.1f}); permutation p = {p_value:.2f} "
        f"(the smallest possible with these group sizes: {smallest:.2f})"
    )
    if args.out:
        record = {"a": args.a, "b": args.b, "labels": args.labels, "points": rows, "areas": areas, "p_value": p_value}
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
        print(f"written {args.out}")


if __name__ == "__main__":
    main()
