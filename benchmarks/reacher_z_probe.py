"""
What the trained DualSMC agent's filter knows about the hidden target of ModifiedReacher-v0, on the agent's own
held-out episodes: at a few time steps, Z's logit of the true state with its target moved by an offset (radius in m,
averaged over 16 directions), the logit of the belief mean, and where the proposer's samples land relative to the
true target and to the belief mean.

    MUJOCO_GL=egl python benchmarks/reacher_z_probe.py --run-dir runs/reacher_observed/dualsmc_seed0 [--episodes 50]

``--buffer`` adds the same scores on the run's replay buffer (the data Z is trained on): its oldest and newest
``--buffer-window`` transitions and a uniform sample, each with the stored belief mean (the belief the agent had when
it acted). Prints the tables and writes ``benchmarks/results/reacher_z_probe.json``. A Z that tells the target apart scores the
true target (offset 0) highest, falling with the offset; a belief that sits at ~0.06 m from the target while Z's
logit is flat out to 0.06 m says that Z, not the resampling, limits the belief.
"""

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "ModifiedReacher-v0"
TARGET = slice(6, 8)  # the target's (x, y) in ModifiedReacher-v0's state
RADII = (0.0, 0.01, 0.02, 0.04, 0.06, 0.1, 0.15)
DIRECTIONS = 16


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", default="runs/reacher_observed/dualsmc_seed0")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--steps", type=int, nargs="+", default=[1, 5, 15, 30, 49])
    parser.add_argument("--seed-offset", type=int, default=10_000_000, help="held-out episode seeds")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "reacher_z_probe.json"))
    parser.add_argument("--buffer", action="store_true", help="also score the run's replay buffer (replay_buffer.pkl)")
    parser.add_argument("--buffer-window", type=int, default=2000, help="transitions at each end of the buffer")
    args = parser.parse_args()
    th.set_num_threads(1)
    import dualsmc_envs  # noqa: F401  (registers the domain)
    import gymnasium as gym
    from _results import load_run  # benchmarks/ (the script's folder is on sys.path)

    model = load_run(args.run_dir)
    model.record_plans = True  # keeps each predict's belief summary (with the LSTM state before o_t)
    pf = model.particle_filter
    angles = np.linspace(0, 2 * np.pi, DIRECTIONS, endpoint=False)
    ring = th.tensor(np.stack([np.cos(angles), np.sin(angles)], -1), dtype=th.float32)  # (16, 2)
    offsets = th.cat([radius * ring for radius in RADII])  # (len(RADII) · 16, 2), radius-major
    per_step: dict[int, dict[str, list]] = {
        t: {"logit": [], "mean_logit": [], "prop_to_target": [], "prop_to_mean": []} for t in args.steps
    }
    env = gym.make(ENV_ID)
    generator = th.Generator().manual_seed(0)
    for episode in range(args.episodes):
        obs, info = env.reset(seed=args.seed_offset + episode)
        state, start = None, np.ones(1, dtype=bool)
        for t in range(max(args.steps) + 1):
            action, state = model.predict(obs, state=state, episode_start=start)
            start[:] = False
            if t in per_step:
                summary = model.last_summary
                with th.inference_mode():
                    obs_t = model._obs_tensor(obs[None])
                    features, _ = pf.observation_model.encode(obs_t, summary.hidden_in)
                    true = th.as_tensor(info["state"], dtype=th.float32)
                    candidates = true.repeat(len(RADII) * DIRECTIONS, 1)
                    candidates[:, TARGET] += offsets
                    logits = pf.observation_model.logits(features, candidates.unsqueeze(0))[0].view(len(RADII), DIRECTIONS)
                    mean_logit = pf.observation_model.logits(features, summary.mean.unsqueeze(1))[0, 0]
                    proposals = pf.proposer(obs_t, 100, generator)[0, :, TARGET]
                record = per_step[t]
                record["logit"].append(logits.mean(1).tolist())
                record["mean_logit"].append(float(mean_logit))
                record["prop_to_target"].append(float((proposals - true[TARGET]).norm(dim=-1).mean()))
                record["prop_to_mean"].append(float((proposals - summary.mean[0, TARGET]).norm(dim=-1).mean()))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    result = {"run_dir": args.run_dir, "episodes": args.episodes, "radii_m": list(RADII), "steps": {}}
    header = " | ".join(f"logit at {r:.2f} m" for r in RADII)
    print(f"| step | {header} | logit at belief mean | proposals' distance to target | to belief mean |")
    print("|" + "---|" * (len(RADII) + 4))
    for t, record in per_step.items():
        logit = np.mean(record["logit"], 0)
        row = {
            "logit_by_radius": logit.tolist(),
            "belief_mean_logit": float(np.mean(record["mean_logit"])),
            "proposals_to_target_m": float(np.mean(record["prop_to_target"])),
            "proposals_to_belief_mean_m": float(np.mean(record["prop_to_mean"])),
        }
        result["steps"][str(t)] = row
        cells = " | ".join(f"{v:.2f}" for v in logit)
        print(
            f"| {t} | {cells} | {row['belief_mean_logit']:.2f} | {row['proposals_to_target_m']:.3f} | "
            f"{row['proposals_to_belief_mean_m']:.3f} |"
        )
    if args.buffer:
        result["buffer"] = buffer_scores(model, Path(args.run_dir) / "replay_buffer.pkl", args.buffer_window)
    Path(args.out).write_text(json.dumps(result, indent=1))


def buffer_scores(model: Any, path: Path, window: int) -> dict[str, dict[str, float]]:
    """Z's logit of the true state and of the stored belief mean on the oldest, the newest and a uniform sample of
    ``window`` transitions of the replay buffer (the transitions Z is trained on, uniformly)."""
    model.load_replay_buffer(path)
    buffer = model.replay_buffer
    size = buffer.buffer_size if buffer.full else buffer.pos
    if buffer.full:  # the oldest transition sits at pos once the buffer has wrapped
        order = (np.arange(size) + buffer.pos) % size
    else:
        order = np.arange(size)
    rng = np.random.default_rng(0)
    parts = {
        "oldest": order[:window],
        "newest": order[-window:],
        "uniform": np.sort(rng.choice(size, size=min(window, size), replace=False)),
    }
    z_model = model.particle_filter.observation_model
    scores = {}
    print(f"\n| replay buffer ({size} transitions) | true state | stored belief mean | mean above true | target error (m) |")
    print("|---|---|---|---|---|")
    for name, index in parts.items():
        data = buffer._get_samples(index)
        with th.inference_mode():
            features, _ = z_model.encode(data.observations, (data.hidden_h, data.hidden_c))
            true = z_model.logits(features, data.states.unsqueeze(1))[:, 0]
            mean = z_model.logits(features, data.belief_mean.unsqueeze(1))[:, 0]
            error = (data.belief_mean[:, TARGET] - data.states[:, TARGET]).norm(dim=-1)
        scores[name] = {
            "true_logit": float(true.mean()),
            "belief_mean_logit": float(mean.mean()),
            "belief_mean_above_true": float((mean > true).float().mean()),
            "target_error_m": float(error.mean()),
        }
        row = scores[name]
        print(
            f"| {name} {len(index)} | {row['true_logit']:.2f} | {row['belief_mean_logit']:.2f} | "
            f"{100 * row['belief_mean_above_true']:.0f} % | {row['target_error_m']:.3f} |"
        )
    return scores


if __name__ == "__main__":
    main()
