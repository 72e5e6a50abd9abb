"""
Choose among saved checkpoints on validation episodes (seeds disjoint from the 1,000 held-out test episodes), so that
the chosen one's held-out figures are not inflated by the choice.

    python benchmarks/select_checkpoint.py --models RUN/model_100000.zip RUN/model_105000.zip ... [--episodes 200]
        [--mode stochastic] [--planner-entropy-coef auto|FLOAT] [--set JSON] [--seed-offset N]
        [--out benchmarks/results/floor_selection.json]

Prints, per checkpoint, validation success, mean steps of the successes and false-target rate, and names the best:
the highest success, ties broken by fewer steps. ``--set '{"resample_jitter": 0.46}'`` acts with other settable
hyperparameters (``DualSMC.SETTABLE_HYPERPARAMETERS``) than the checkpoints' own, through ``set_hyperparameters``:
an evaluation-time probe of a setting on trained models.
"""

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", required=True)
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--mode", choices=["stochastic", "deterministic"], default="stochastic")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--planner-entropy-coef",
        default=None,
        help="act with this weight of -log pi in the planner instead of the model's own (\"auto\": the critic's alpha)",
    )
    parser.add_argument("--set", default=None, help="JSON object of hyperparameters to act with (set_hyperparameters)")
    parser.add_argument(
        "--seed-offset", type=int, default=None, help="seed of the first episode (default: the validation seeds)"
    )
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "floor_selection.json"))
    args = parser.parse_args()
    overrides = json.loads(args.set) if args.set else {}
    if not isinstance(overrides, dict):
        parser.error(f"--set must be a JSON object, got {args.set!r}")
    if args.planner_entropy_coef is not None:  # a shorthand for --set '{"planner_entropy_coef": ...}'
        coef = args.planner_entropy_coef
        overrides = {"planner_entropy_coef": coef if coef == "auto" else float(coef), **overrides}

    import torch as th

    th.set_num_threads(args.threads)
    from sb3_dualsmc import DualSMC
    from sb3_dualsmc.common.evaluation import VALIDATION_SEED_OFFSET, evaluate_pomdp

    seed_offset = VALIDATION_SEED_OFFSET if args.seed_offset is None else args.seed_offset
    rows = []
    for path in args.models:
        model = DualSMC.load(path, device="cpu")
        if overrides:
            model.set_hyperparameters(**overrides)
        result = evaluate_pomdp(
            model,
            args.env,
            n_episodes=args.episodes,
            deterministic=args.mode == "deterministic",
            seed_offset=seed_offset,
        )
        row = {
            "model": path,
            "success_rate": result.success_rate,
            "mean_steps": result.mean_steps,
            "false_target_rate": result.false_target_rate,
            "mean_rmse": result.mean_rmse,
            "planner_alpha": float(model._planner_alpha()),  # the weight of -log pi in the planner's advantage
        }
        rows.append(row)
        print(
            f"{path}: success {100 * row['success_rate']:.1f} %, steps {row['mean_steps']:.1f}, "
            f"false target {100 * row['false_target_rate']:.1f} %, planner alpha {row['planner_alpha']:.3f}",
            flush=True,
        )
    best = max(rows, key=lambda r: (r["success_rate"], -r["mean_steps"]))
    print(f"best on {args.episodes} validation episodes ({args.mode}): {best['model']}")
    record = {"env": args.env, "episodes": args.episodes, "mode": args.mode, "seed_offset": seed_offset}
    if args.planner_entropy_coef is not None:
        record["planner_entropy_coef"] = args.planner_entropy_coef
    if overrides:
        record["set"] = overrides
    Path(args.out).write_text(json.dumps({**record, "checkpoints": rows, "best": best["model"]}, indent=1))


if __name__ == "__main__":
    main()
