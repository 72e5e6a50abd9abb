"""
How often undirected exploration meets LightDark3D-v0's goal and its traps: the reward a learner can find before it
has learned anything.

    python benchmarks/light_dark_exploration.py [--episodes 300] [--out benchmarks/results/light_dark_exploration.json]

Runs ``--episodes`` episodes (seeds 0, 1, ...; images off, so only the dynamics and rewards) of each of:

* ``uniform``: uniformly random actions (SB3's actions before ``learning_starts``, DualSMC's exploration episodes);
* ``uniform+ou``: the same plus Ornstein-Uhlenbeck noise (σ = 0.5, θ = 0.15, SB3's ``OrnsteinUhlenbeckActionNoise``, the
  floor config's ``noise_type``), clipped to the action bounds;
* ``ou``: the noise alone on a zero action (what the noise adds to a policy that has collapsed to going straight);

and prints (and writes as JSON) the share of episodes that end at the goal (+100), in a trap (−100) or at the step
limit, and the mean episode length.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from _results import machine  # benchmarks/_results.py (the script's folder is on sys.path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "light_dark_exploration.json"))
    args = parser.parse_args()

    import dualsmc_envs  # noqa: F401  (registers LightDark3D-v0)
    import gymnasium as gym
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    results: dict = {}
    for policy in ("uniform", "uniform+ou", "ou"):
        rng = np.random.default_rng(0)
        env = gym.make("LightDark3D-v0", render_images=False)
        goal = trap = 0
        lengths = []
        for episode in range(args.episodes):
            env.reset(seed=episode)
            np.random.seed(episode)  # OrnsteinUhlenbeckActionNoise draws from numpy's global generator
            noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.5 * np.ones(1), theta=0.15)
            steps, reward = 0, 0.0
            terminated = truncated = False
            while not (terminated or truncated):
                action = rng.uniform(-1, 1, 1) if policy.startswith("uniform") else np.zeros(1)
                if policy.endswith("ou"):
                    action = action + noise()
                _, reward, terminated, truncated, _ = env.step(np.clip(action, -1, 1).astype(np.float32))
                steps += 1
            goal += reward >= 100
            trap += reward <= -100
            lengths.append(steps)
        env.close()
        results[policy] = {
            "goal": goal / args.episodes,
            "trap": trap / args.episodes,
            "time_limit": 1 - (goal + trap) / args.episodes,
            "mean_length": float(np.mean(lengths)),
        }
        r = results[policy]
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
