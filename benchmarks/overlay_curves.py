"""
Learning curves of several runs in one picture, against training wall-clock and against env steps: e.g. DualSMC
(``floor_positioning.py``) against RecurrentPPO (``baselines_floor.py --curve-episodes``) on the same domain.

    python benchmarks/overlay_curves.py --runs "DualSMC (2)=lightdark_s16_fourier_seed2.json" \
        "RecurrentPPO (4)=baseline_lightdark_ppo_lstm_g099_seed4.json" [--threshold 0.8] \
        [--title "LightDark3D-v0"] [--out benchmarks/results/lightdark_curves.png]

Each file is a result JSON with a ``curve`` of points (``env_steps``, ``train_seconds``, ``success_rate``). Runs whose
labels share the text before " (" share a colour. It prints, per run, its points, its last point's validation success,
and when it first reached ``--threshold`` validation success (training seconds and env steps), and writes that table
as JSON beside the PNG. Compare runs whose curves used the same validation episodes (the record's
``curve_seed_offset``, printed) and the same number of episodes per point. Relative paths that do not exist as given
are looked up in benchmarks/results/.
"""

import argparse
import json
from pathlib import Path
from typing import Any

from _results import RESULTS_DIR, load_result  # benchmarks/_results.py (the script's folder is on sys.path)


def load_record(path: str) -> dict[str, Any]:
    record = load_result(path)
    if not record.get("curve"):
        raise ValueError(f"{path} has no learning curve ('curve' is missing or empty)")
    return record


def first_reaching(curve: list[dict[str, Any]], threshold: float) -> dict[str, Any] | None:
    """The first curve point whose validation success is at least ``threshold`` (None if none is)."""
    return next((p for p in curve if p["success_rate"] >= threshold), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="+", required=True, help="LABEL=PATH pairs, one per run")
    parser.add_argument("--threshold", type=float, default=0.8, help="validation success whose first crossing is reported")
    parser.add_argument("--title", default="")
    parser.add_argument("--out", default=str(RESULTS_DIR / "curves_overlay.png"))
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = []
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"--runs takes LABEL=PATH pairs, got {item!r}")
        runs.append((label, load_record(path)))
    groups = {label: label.split(" (")[0] for label, _ in runs}  # "DualSMC (2)" -> "DualSMC"
    colours = {group: f"C{i}" for i, group in enumerate(dict.fromkeys(groups.values()))}

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    table = []
    for label, record in runs:
        curve = record["curve"]
        colour = colours[groups[label]]
        success = [100 * p["success_rate"] for p in curve]
        axes[0].plot([p["train_seconds"] / 60 for p in curve], success, marker="o", ms=3, color=colour, label=label)
        axes[1].plot([p["env_steps"] for p in curve], success, marker="o", ms=3, color=colour, label=label)
        reached = first_reaching(curve, args.threshold)
        row = {
            "run": label,
            "points": len(curve),
            "curve_seed_offset": record.get("curve_seed_offset"),
            "last_env_steps": curve[-1]["env_steps"],
            "last_train_seconds": curve[-1]["train_seconds"],
            "last_success": curve[-1]["success_rate"],
            "first_reached_seconds": reached["train_seconds"] if reached else None,
            "first_reached_env_steps": reached["env_steps"] if reached else None,
        }
        table.append(row)
        when = f"{reached['train_seconds']:.0f} s, {reached['env_steps']} env steps" if reached else "never"
        last = f"{100 * row['last_success']:.0f} % at {row['last_env_steps']} env steps / {row['last_train_seconds']:.0f} s"
        print(
            f"{label}: {len(curve)} points (validation seeds from {row['curve_seed_offset']}), last {last}; "
            f"first >= {100 * args.threshold:.0f} %: {when}"
        )
    axes[0].set(xlabel="training wall-clock (min)", ylabel="validation success (%)", ylim=(0, 100))
    axes[1].set(xlabel="env steps", ylabel="validation success (%)", ylim=(0, 100), xscale="log")
    axes[1].legend(fontsize=8, loc="upper left")
    fig.suptitle(args.title)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    out.with_suffix(".json").write_text(json.dumps({"threshold": args.threshold, "runs": table}, indent=1) + "\n")
    print(f"written to {out} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
