"""
How often undirected exploration meets LightDark3D-v0's goal and its traps: the reward a learner can find before it
has learned anything.

    python benchmarks/light_dark_exploration.py [--episodes 2000] [--out benchmarks/results/light_dark_exploration.json]

Runs ``--episodes`` episodes (seeds 0, 1, ...; images off, so only the dynamics and rewards) of each of:

* ``uniform``: uniformly random actions (SB3's actions before ``learning_starts``, DualSMC's exploration episodes);
* ``uniform+ou``: the same plus Ornstein-Uhlenbeck noise (σ = 0.5, θ = 0.15, SB3's ``OrnsteinUhlenbeckActionNoise``, the
  floor config's ``noise_type``), clipped to the action bounds;
* ``ou``: the noise alone on a zero action (what the noise adds to a policy that has collapsed to going straight);

through the held-out protocol's episode loop (``evaluate_pomdp``, 50 episodes side by side), and prints (and
writes as JSON) the share of episodes that end at the goal (+100), in a trap (−100) or at the step
limit, and the mean episode length.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from _results import machine  # benchmarks/_results.py (the script's folder is on sys.path)
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise, VectorizedActionNoise


class RandomExplorer:
    """
    Undirected exploration acting through ``predict``: uniform actions and/or Ornstein-Uhlenbeck noise (σ = 0.5,
    θ = 0.15, one process per episode slot, restarted with each episode), clipped to [-1, 1].

    :param uniform: draw the base action uniformly from [-1, 1] (else the base action is 0: going straight)
    :param noise: add the OU noise
    :param seed: seed of the uniform draws and of the noise
    """

    def __init__(self, uniform: bool, noise: bool, seed: int = 0) -> None:
        self.uniform, self.noise = uniform, noise
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.processes = None

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        n = len(episode_start)
        action = self.rng.uniform(-1, 1, (n, 1)) if self.uniform else np.zeros((n, 1))
        if self.noise:
            if self.processes is None:
                np.random.seed(self.seed)  # OrnsteinUhlenbeckActionNoise draws from numpy's global generator
                self.processes = VectorizedActionNoise(OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.5 * np.ones(1)), n)
            self.processes.reset(np.flatnonzero(episode_start))
            action = action + self.processes()
        return np.clip(action, -1, 1).astype(np.float32), state


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "light_dark_exploration.json"))
    args = parser.parse_args()

    import dualsmc_envs  # noqa: F401  (registers LightDark3D-v0)
    import gymnasium as gym

    from sb3_dualsmc.common.evaluation import evaluate_pomdp

    results: dict = {}
    for policy, uniform, noise in (("uniform", True, False), ("uniform+ou", True, True), ("ou", False, True)):
        result = evaluate_pomdp(
            RandomExplorer(uniform, noise),
            lambda: gym.make("LightDark3D-v0", render_images=False),
            n_episodes=args.episodes,
            seed_offset=0,
        )
        r = results[policy] = {
            "goal": result.success_rate,
            "trap": result.false_target_rate,
            "time_limit": 1
            - result.success_rate
            - result.false_target_rate,  # an episode ends at the goal, a trap or the limit
            "mean_length": float(np.mean(result.episode_lengths)),
        }
        print(
            f"{policy:>10}: goal {r['goal']:.1%}, trap {r['trap']:.1%}, time limit {r['time_limit']:.1%}, "
            f"mean length {r['mean_length']:.0f}"
        )
    record = {
        "episodes": args.episodes,
        "results": results,
        "machine": machine("mujoco"),
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
