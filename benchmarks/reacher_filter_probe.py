"""
Does DualSMC's filter find the hidden target of ModifiedReacher-v0? Filters trained without the planner on the same
expert trajectories, then their target error ‖belief mean of the target − true target‖ against the time step on
held-out episodes (the Reacher counterpart of ``filter_comparison.py``).

    python benchmarks/reacher_filter_probe.py [--steps 10000] [--episodes 50] [--seed 0] [--threads 1]
        [--variants adversarial adversarial_observed ...] [--kwargs '{"batch_size": 64}']

The expert sees the true state and pushes the fingertip towards the target (Jacobian-transpose torques with joint
damping, N(0, 0.3²) action noise). Each variant is DualSMC's zoo entry for the env (column C) with a change, trained
with DualSMC's own losses on ``--steps`` expert transitions; then its belief tracks ``--episodes`` held-out expert
episodes. Variants: the proposer loss (adversarial, density) with and without ``observed_state_dims`` (the joints
taken as observed). Writes benchmarks/results/reacher_filter_probe.json and .png.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th
from _results import plot_per_step  # benchmarks/ (the script's folder is on sys.path)
from filter_comparison import make_scripted_class  # benchmarks/ (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {
    "adversarial": {"observed_state_dims": ()},
    "adversarial_observed": {},
    "density": {"observed_state_dims": (), "proposer_loss": "density"},
    "density_observed": {"proposer_loss": "density"},
}
#: Gains of the expert's torques: proportional to J^T (target − fingertip), damping on the joint velocities.
KP, KD, NOISE = 50.0, 0.1, 0.3


def expert_action(state: np.ndarray, t: int, rng: np.random.Generator) -> np.ndarray:
    """Torques that pull the fingertip towards the (true) target, plus Gaussian noise, clipped to [-1, 1] (any step t)."""
    from dualsmc_envs.modified_reacher import LINK_LENGTHS

    c0, c1, s0, s1, dq0, dq1, tx, ty = (float(v) for v in state)
    l0, l1 = LINK_LENGTHS
    c01, s01 = c0 * c1 - s0 * s1, s0 * c1 + c0 * s1
    tip = np.array([l0 * c0 + l1 * c01, l0 * s0 + l1 * s01])
    jacobian = np.array([[-l0 * s0 - l1 * s01, -l1 * s01], [l0 * c0 + l1 * c01, l1 * c01]])
    torque = KP * jacobian.T @ (np.array([tx, ty]) - tip) - KD * np.array([dq0, dq1])
    return np.clip(torque + NOISE * rng.standard_normal(2), -1, 1).astype(np.float32)


def track(model, n_episodes: int, seed_offset: int) -> dict[str, list[float]]:
    """Per time step over held-out expert episodes: the target error of the belief mean and the belief's spread."""
    import gymnasium as gym

    env = gym.make("ModifiedReacher-v0")
    rng = np.random.default_rng(seed_offset)
    errors, spreads = [], []
    filt = model.particle_filter
    with th.inference_mode():
        for i in range(n_episodes):
            obs, info = env.reset(seed=seed_offset + i)
            belief, done, row_e, row_s = filt.initial_belief(1, model.device), False, [], []
            while not done:
                obs_t = th.as_tensor(obs, dtype=th.float32).view(1, -1)
                belief, summary = filt.update(belief, obs_t)
                mean, weights = summary.mean[0, 6:8].numpy(), summary.log_weights[0].exp().numpy()
                row_e.append(float(np.linalg.norm(mean - info["state"][6:8])))
                deviation = summary.particles[0, :, 6:8].numpy() - mean
                row_s.append(float(np.sqrt((weights * (deviation**2).sum(-1)).sum())))
                action = expert_action(info["state"], len(row_e) - 1, rng)
                belief = filt.predict(filt.resample(belief, obs_t), th.as_tensor(action).view(1, -1))
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            errors.append(row_e)
            spreads.append(row_s)
    return {"target_error": np.mean(errors, 0).tolist(), "spread": np.mean(spreads, 0).tolist()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "reacher_filter_probe.json"))
    parser.add_argument("--kwargs", default="{}", help="DualSMC arguments for every variant (e.g. a smaller batch)")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    import dualsmc_envs  # noqa: F401  (registers the domains)

    from sb3_dualsmc import zoo

    entry = zoo.algorithm_entry("dualsmc", "ModifiedReacher-v0", ROOT / "zoo_configs")
    entry.update(learning_starts=500, **json.loads(args.kwargs))
    config = zoo.constructor_kwargs(entry, n_actions=2)
    out = Path(args.out)
    results = json.loads(out.read_text()) if out.exists() else {}
    results.update({"steps": args.steps, "episodes": args.episodes, "seed": args.seed, "config": entry})
    results.setdefault("variants", {})
    scripted = make_scripted_class(expert_action)
    for name in args.variants:
        model = scripted("MlpPolicy", "ModifiedReacher-v0", seed=args.seed, **{**config, **VARIANTS[name]})
        start = time.perf_counter()
        model.learn(args.steps)
        seconds = time.perf_counter() - start
        tracked = track(model, args.episodes, seed_offset=10_000_000)
        error = tracked["target_error"]
        results["variants"][name] = {**tracked, "train_seconds": round(seconds, 1), "options": VARIANTS[name]}
        print(
            f"{name:>22}: target error at step 0 {error[0]:.3f}, 5 {error[5]:.3f}, 10 {error[10]:.3f}, 25 {error[25]:.3f}, "
            f"49 {error[49]:.3f} m; spread at 49 {tracked['spread'][49]:.3f} m ({seconds:.0f} s training)",
            flush=True,
        )
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1))

    curves = {name: r["target_error"] for name, r in results["variants"].items()}
    plot_per_step(curves, "target error of the belief mean (m)", "Filters on expert Reacher episodes", out.with_suffix(".png"))
    print(f"written {out} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
