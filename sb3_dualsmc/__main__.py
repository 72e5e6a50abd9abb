"""
Command line of sb3_dualsmc.

    python -m sb3_dualsmc demo [--timesteps N] [--episodes E] [--seed S]

``demo`` trains DualSMC briefly on FloorPositioning-v0 with the paper's network and filter sizes, then evaluates it
on held-out episodes and prints the success rate and the mean number of steps of successful episodes.
"""

import argparse
import sys
import time


def demo(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_dualsmc demo", description="Train and evaluate DualSMC briefly")
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--timesteps", type=int, default=3000, help="environment steps of training")
    parser.add_argument("--episodes", type=int, default=20, help="held-out evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from sb3_dualsmc import DualSMC
    from sb3_dualsmc.common.evaluation import evaluate_pomdp

    model = DualSMC("MlpPolicy", args.env, learning_starts=500, seed=args.seed, verbose=0)
    start = time.perf_counter()
    model.learn(args.timesteps)
    train_time = time.perf_counter() - start
    print(
        f"trained DualSMC on {args.env} for {args.timesteps} steps in {train_time:.1f} s "
        f"({args.timesteps / train_time:.1f} env steps/s)"
    )

    result = evaluate_pomdp(model, args.env, n_episodes=args.episodes)
    print(
        f"evaluation over {args.episodes} held-out episodes: success rate {100 * result.success_rate:.1f} %, "
        f"mean steps (successful episodes) {result.mean_steps:.1f}, filter RMSE {result.mean_rmse:.3f}"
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
