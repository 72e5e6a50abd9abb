"""
The paper's Figure "different particle filters": each filter trained without the planner on the same expert
trajectories, then its RMSE ‖belief mean − true state‖ against the time step on held-out episodes.

    python benchmarks/filter_comparison.py [--steps 6000] [--episodes 50] [--seed 0] [--threads 1]

The expert (it sees the true state) first moves to its floor's outer strip, where the wall stubs tell the floors
apart, then heads to the true target, with Gaussian action noise. Every filter is trained with DualSMC's own losses
on the transitions the expert collects (the planner is not used), then tracks the expert's held-out episodes.
Filters: the adversarial PF (the paper's), the regressive PF (ℓ2), the density PF (DPF-style), the PF without a
proposer, and the LSTM filter. Writes benchmarks/results/filter_comparison.json and .png.
"""

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch as th
from _results import plot_per_step  # benchmarks/ (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {
    "adversarial PF": {"proposer_loss": "adversarial"},
    "regressive PF (l2)": {"proposer_loss": "l2"},
    "regressive PF (density)": {"proposer_loss": "density"},
    "PF without proposer": {"proposer_loss": "none"},
    "LSTM filter": {"filter_type": "lstm"},
}


def expert_action(state: np.ndarray, t: int, rng: np.random.Generator, noise: float = 0.3) -> np.ndarray:
    """Localise (first 8 steps: towards the floor's outer strip), then head for the floor's true target."""
    x, y = state
    upper = y > 0.5
    if t < 8:
        goal = np.array([x, 0.95 if upper else 0.05])
    else:
        goal = np.array([0.0, 0.75]) if upper else np.array([2.0, 0.25])
    direction = (goal - state) / 0.05
    return np.clip(direction + noise * rng.standard_normal(2), -1, 1).astype(np.float32)


def make_scripted_class(expert: Callable[[np.ndarray, int, np.random.Generator], np.ndarray] = expert_action):
    """
    A DualSMC class whose collected actions come from ``expert(true state, step of the episode, rng)``.

    Also used by ``reacher_filter_probe.py`` with its own expert.
    """
    from sb3_dualsmc import DualSMC

    class ScriptedDualSMC(DualSMC):
        """DualSMC whose collected actions come from the expert (the filter and the networks train as usual)."""

        def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
            if not hasattr(self, "_rng"):
                self._rng = np.random.default_rng(self.seed)
                self._episode_t = np.zeros(n_envs, dtype=int)
            actions = np.stack([expert(s, t, self._rng) for s, t in zip(self._last_states, self._episode_t, strict=True)])
            return actions, actions

        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
            super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
            self._episode_t = np.where(dones, 0, self._episode_t + 1)

    return ScriptedDualSMC


def track(model, n_episodes: int, seed_offset: int) -> list[float]:
    """RMSE of the filter's belief mean at each time step (after the weight update), over held-out expert episodes."""
    import gymnasium as gym

    env = gym.make("FloorPositioning-v0")
    rng = np.random.default_rng(seed_offset)
    sums: list[float] = []
    counts: list[int] = []
    filt = model.particle_filter
    with th.inference_mode():
        for i in range(n_episodes):
            obs, info = env.reset(seed=seed_offset + i)
            state, done, t = info["state"], False, 0
            belief = filt.initial_belief(1, model.device)
            while not done:
                obs_t = th.as_tensor(obs, dtype=th.float32).view(1, -1)
                belief, summary = filt.update(belief, obs_t)
                error = float(np.linalg.norm(summary.mean[0].numpy() - state))
                if len(sums) <= t:
                    sums.append(0.0)
                    counts.append(0)
                sums[t] += error**2
                counts[t] += 1
                action = expert_action(state, t, rng)
                belief = filt.resample(belief, obs_t)
                belief = filt.predict(belief, th.as_tensor(action).view(1, -1))
                obs, _, terminated, truncated, info = env.step(action)
                state, done, t = info["state"], terminated or truncated, t + 1
    return [float(np.sqrt(s / c)) for s, c in zip(sums, counts, strict=True)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "filter_comparison.json"))
    parser.add_argument("--kwargs", default='{"discriminator_negatives": 16}', help="DualSMC arguments for every filter")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    scripted = make_scripted_class()
    from sb3_dualsmc import zoo

    entry = zoo.algorithm_entry("dualsmc", "FloorPositioning-v0", ROOT / "zoo_configs")
    entry.update(learning_starts=200, **json.loads(args.kwargs))
    config = zoo.constructor_kwargs(entry, n_actions=2)  # the zoo's noise_type / policy_kwargs strings turned into objects
    results: dict = {"steps": args.steps, "episodes": args.episodes, "seed": args.seed, "config": entry, "filters": {}}
    for name, variant in VARIANTS.items():
        model = scripted("MlpPolicy", "FloorPositioning-v0", seed=args.seed, **{**config, **variant})
        start = time.perf_counter()
        model.learn(args.steps)
        seconds = time.perf_counter() - start
        rmse = track(model, args.episodes, seed_offset=10_000_000)
        results["filters"][name] = {
            "rmse_per_step": rmse,
            "mean_rmse_first_50": float(np.mean(rmse[:50])),
            "train_seconds": round(seconds, 1),
            "variant": variant,
        }
        print(
            f"{name:>26}: RMSE over the first 50 steps {np.mean(rmse[:50]):.3f}, at step 0 {rmse[0]:.3f}, "
            f"step 10 {rmse[min(10, len(rmse) - 1)]:.3f}, step 30 {rmse[min(30, len(rmse) - 1)]:.3f} "
            f"({seconds:.0f} s training)",
            flush=True,
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1))

    curves = {name: r["rmse_per_step"][:60] for name, r in results["filters"].items()}
    plot_per_step(curves, "RMSE of the belief mean", "Filters trained on expert trajectories", out.with_suffix(".png"))
    print(f"written {out} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
