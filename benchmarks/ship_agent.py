"""
Put a trained DualSMC model into the package's shipped agents (``sb3_dualsmc/trained_agents``, the RL Zoo's layout),
small enough to ship: the networks and the learned entropy coefficient, without the optimizer's moment estimates
(which only matter to continue training) and with a one-transition replay buffer setting.

    python benchmarks/ship_agent.py --model runs/main_seed0/model.zip --env FloorPositioning-v0 [--results JSON]
        [--evaluation JSON]

Writes ``trained_agents/dualsmc/<env>_1/<env>.zip`` and ``<env>_1/<env>/config.yml`` (the hyperparameters, as the
zoo's ``train`` writes them), plus ``<env>_1/README.md`` with where the model came from and, with ``--results``, its
held-out figures.
"""

import argparse
import json
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True)
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--results", help="the training run's curve JSON (benchmarks/floor_positioning.py --out)")
    parser.add_argument("--evaluation", help="the held-out evaluation's JSON (python -m sb3_dualsmc evaluate --json)")
    args = parser.parse_args()

    import torch as th

    from sb3_dualsmc import DualSMC, zoo

    model = DualSMC.load(args.model, buffer_size=1)
    # a fresh optimizer: the same parameters and hyperparameters, no moment estimates (a third of the file each)
    model.policy.optimizer = type(model.policy.optimizer)(
        model.policy.optimizer.param_groups[0]["params"], **model.policy.optimizer.defaults
    )
    if model.ent_coef_optimizer is not None:
        model.ent_coef_optimizer = th.optim.Adam([model.log_ent_coef], lr=model.ent_coef_optimizer.defaults["lr"])
    run_dir = zoo.TRAINED_AGENTS_DIR / zoo.ALGO / f"{args.env}_1"
    (run_dir / args.env).mkdir(parents=True, exist_ok=True)
    path = run_dir / f"{args.env}.zip"
    model.save(path)
    config = zoo.config_entry(zoo.ALGO, args.env, ROOT / "zoo_configs")
    record = json.loads(Path(args.results).read_text()) if args.results else {}
    # attributes the run changed (floor_positioning.py --change-on-resume, --schedule), by the step they were changed at
    bookkeeping = ("env_steps", "scheduled")
    changes = {c["env_steps"]: {k: v for k, v in c.items() if k not in bookkeeping} for c in record.get("changes", [])}
    # only hyperparameters (older runs also recorded derived attributes, e.g. target_entropy_value)
    for changed in changes.values():
        config.update({k: v for k, v in changed.items() if k in DualSMC.SETTABLE_HYPERPARAMETERS})
    # the config holds the agent's final hyperparameters: the schedule that led there is applied, not kept
    config.pop("callback", None)
    config["n_timesteps"] = float(model.num_timesteps)
    (run_dir / args.env / "config.yml").write_text(yaml.dump(dict(sorted(config.items()))))
    lines = [
        f"# DualSMC on {args.env}",
        "",
        f"Trained with `benchmarks/floor_positioning.py` for {model.num_timesteps} env steps (zoo_configs/dualsmc.yml).",
    ]
    if args.results:
        lines.append(f"Hyperparameters: `{json.dumps(record['hyperparameters'])}`, seed {record['seed']}.")
        for steps, changed in changes.items():
            lines.append(f"Changed at {steps} env steps: `{json.dumps(changed)}`.")
        final = record.get("final")
        if final:
            for mode in ("stochastic", "deterministic"):
                r = final[mode]
                lines.append(
                    f"- {r['n_episodes']} held-out episodes, {mode}: success {100 * r['success_rate']:.1f} %, "
                    f"steps {r['mean_steps']:.1f}, false target {100 * r['false_target_rate']:.1f} %, "
                    f"filter RMSE {r['mean_rmse']:.3f}"
                )
            lines.append(f"- training wall-clock: {final['train_seconds'] / 3600:.2f} h (2-core CPU machine)")
    if args.evaluation:
        report = json.loads(Path(args.evaluation).read_text())
        lines.append(f"Held-out evaluation (`python -m sb3_dualsmc evaluate --episodes {report['episodes']}`):")
        for mode, r in report["results"].items():
            steps = f"{r['mean_steps']:.1f}" if r["mean_steps"] is not None else "-"
            lines.append(
                f"- {mode}: success {100 * r['success_rate']:.1f} %, steps {steps}, false target "
                f"{100 * r['false_target_rate']:.1f} %, filter RMSE {r['mean_rmse']:.3f}"
            )
    (run_dir / "README.md").write_text("\n".join(lines) + "\n")
    print(f"shipped {path} ({path.stat().st_size / 2**20:.1f} MB)")


if __name__ == "__main__":
    main()
