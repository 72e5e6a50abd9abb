"""
Command line of sb3_dualsmc.

    python -m sb3_dualsmc demo [--timesteps N] [--episodes E] [--seed S]

``demo`` trains DualSMC briefly on FloorPositioning-v0 with the paper's network and filter sizes, then evaluates it
on held-out episodes and prints the success rate and the mean number of steps of successful episodes.
"""

import argparse
import sys
import time

import gymnasium as gym
import numpy as np


def demo(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_dualsmc demo", description="Train and evaluate DualSMC briefly")
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--timesteps", type=int, default=3000, help="environment steps of training")
    parser.add_argument("--episodes", type=int, default=20, help="held-out evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from sb3_dualsmc import DualSMC

    model = DualSMC("MlpPolicy", args.env, learning_starts=500, seed=args.seed, verbose=0)
    start = time.perf_counter()
    model.learn(args.timesteps)
    train_time = time.perf_counter() - start
    print(
        f"trained DualSMC on {args.env} for {args.timesteps} steps in {train_time:.1f} s "
        f"({args.timesteps / train_time:.1f} env steps/s)"
    )

    env = gym.make(args.env)
    successes, lengths = [], []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=1_000_000 + episode)  # held-out seeds, disjoint from training
        state, start_episode, done, steps, success = None, np.ones(1, dtype=bool), False, 0, False
        while not done:
            action, state = model.predict(obs, state=state, episode_start=start_episode, deterministic=False)
            start_episode = np.zeros(1, dtype=bool)
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            success = success or bool(info.get("is_success", False))
            done = terminated or truncated
        successes.append(success)
        if success:
            lengths.append(steps)
    rate = 100.0 * float(np.mean(successes))
    mean_steps = float(np.mean(lengths)) if lengths else float("nan")
    print(
        f"evaluation over {args.episodes} held-out episodes: success rate {rate:.1f} %, "
        f"mean steps (successful episodes) {mean_steps:.1f}"
    )
    return 0


COMMANDS = {"demo": demo}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        print(__doc__)
        print(f"commands: {', '.join(COMMANDS)}")
        return 2
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
