"""
Command line of sb3_dualsmc (also installed as ``sb3-dualsmc``).

    python -m sb3_dualsmc demo [--timesteps N] [--episodes E] [--seed S]
    python -m sb3_dualsmc train [--algo dualsmc] [--env FloorPositioning-v0] [-n STEPS] [--seed S] [-f logs] [...]
    python -m sb3_dualsmc enjoy [--algo dualsmc] [--env FloorPositioning-v0] [-f logs] [--no-render] [...]
    python -m sb3_dualsmc evaluate [--env FloorPositioning-v0] [--model PATH | -f logs [--load-best]] [--episodes 1000]
    python -m sb3_dualsmc multi-seed [--n-seeds 5] [--episodes 1000] [train options ...]
    python -m sb3_dualsmc check-configs

``demo`` trains DualSMC briefly on FloorPositioning-v0 with the paper's network and filter sizes, then evaluates it
on held-out episodes and prints the success rate and the mean number of steps of successful episodes.

``train`` and ``enjoy`` are the RL Zoo's own (``rl_zoo3.train``, ``rl_zoo3.enjoy``: same options, ``-h`` lists them)
with DualSMC added to its algorithms (``--algo dualsmc``) and the package's ``zoo_configs/<algo>.yml`` as the default
``--conf-file``; the zoo's algorithms (``sac``, ``ppo_lstm``, ...) run through the same commands. ``evaluate`` runs
the held-out protocol (success rate, steps of successful episodes, false targets, filter RMSE) on a saved model, acting
stochastically and deterministically. ``multi-seed`` trains S seeds of one configuration, evaluates each and prints
mean ± std over the seeds. ``check-configs`` builds the model of every zoo_configs entry.
"""

import argparse
import os
import sys
import time


def demo(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_dualsmc demo", description="Train and evaluate DualSMC briefly")
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--timesteps", type=int, default=3000, help="environment steps of training")
    parser.add_argument("--episodes", type=int, default=20, help="held-out evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--shipped-episodes", type=int, default=100, help="held-out episodes of the shipped agent (0: skip)")
    parser.add_argument(
        "--figure", default="logs/demo_episode.png", help="where to draw a held-out episode of the shipped agent"
    )
    parser.add_argument(
        "--num-threads",
        type=int,
        default=1,
        help="torch threads (-1: torch's default). One env at these sizes runs as fast on one thread as on two, and far "
        "faster beside another busy process (docs/results.md, 'Speed')",
    )
    args = parser.parse_args(argv)

    import numpy as np
    import torch as th
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)

    from sb3_dualsmc import DualSMC
    from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET, evaluate_pomdp

    # the paper's sizes; 16 + 16 discriminator negatives (an unbiased subsample of the paper's K + K) for speed; the
    # exploration noise of zoo_configs/dualsmc.yml
    model = DualSMC("MlpPolicy", args.env, learning_starts=500, discriminator_negatives=16, seed=args.seed, verbose=0)
    n_actions = model.action_space.shape[0]
    model.action_noise = OrnsteinUhlenbeckActionNoise(mean=np.zeros(n_actions), sigma=0.5 * np.ones(n_actions))
    start = time.perf_counter()
    model.learn(args.timesteps)
    train_time = time.perf_counter() - start
    print(
        f"trained DualSMC on {args.env} for {args.timesteps} steps in {train_time:.1f} s "
        f"({args.timesteps / train_time:.1f} env steps/s, {th.get_num_threads()} torch thread(s))"
    )

    result = evaluate_pomdp(model, args.env, n_episodes=args.episodes)
    print(
        f"evaluation over {args.episodes} held-out episodes: success rate {100 * result.success_rate:.1f} %, "
        f"mean steps (successful episodes) {result.mean_steps:.1f}, filter RMSE {result.mean_rmse:.3f}"
    )

    from sb3_dualsmc import zoo

    shipped = zoo.shipped_agent(zoo.ALGO, args.env)
    if shipped is None or args.shipped_episodes <= 0:
        return 0
    # what the full training reaches, without hours of training: the agent shipped with the package
    agent = zoo.load_for_inference(DualSMC, str(shipped))
    result = evaluate_pomdp(agent, args.env, n_episodes=args.shipped_episodes)
    print(
        f"the shipped agent ({shipped.name}, {agent.num_timesteps} training steps) over {args.shipped_episodes} held-out "
        f"episodes: success rate {100 * result.success_rate:.1f} %, mean steps (successful episodes) "
        f"{result.mean_steps:.1f}, filter RMSE {result.mean_rmse:.3f}"
    )
    if args.env == "FloorPositioning-v0" and args.figure:
        from pathlib import Path

        from sb3_dualsmc.common.plotting import plot_floor_episode, record_episode

        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        for i in range(20):  # the first of the held-out episodes that it solves (its success rate is printed above)
            record = record_episode(agent, args.env, seed=HELD_OUT_SEED_OFFSET + i)
            if record["success"]:
                break
        path = plot_floor_episode(record, args.figure)
        if record["success"]:
            print(
                f"the first held-out episode that the shipped agent solves (episode {i + 1} of the held-out set, the "
                f"true target in {record['length']} steps) is drawn in {path}"
            )
        else:
            print(f"the shipped agent solved none of the first 20 held-out episodes; the 20th is drawn in {path}")
    return 0


def _prog(command: str) -> str:
    """The program name in usage and error lines: ``sb3-dualsmc train`` or ``python -m sb3_dualsmc train``."""
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if name in ("", "__main__.py", "-m", "-c"):
        name = "python -m sb3_dualsmc"
    return f"{name} {command}"


def train(argv: list[str]) -> int:
    from sb3_dualsmc import zoo

    zoo.train(argv, prog=_prog("train"))
    return 0


def enjoy(argv: list[str]) -> int:
    from sb3_dualsmc import zoo

    zoo.enjoy(argv, prog=_prog("enjoy"))
    return 0


def evaluate(argv: list[str]) -> int:
    from sb3_dualsmc import zoo

    zoo.evaluate(argv, prog=_prog("evaluate"))
    return 0


def multi_seed(argv: list[str]) -> int:
    from sb3_dualsmc import zoo

    zoo.multi_seed(argv, prog=_prog("multi-seed"))
    return 0


def check_configs(argv: list[str]) -> int:
    from sb3_dualsmc import zoo

    return zoo.check_configs_command(argv, prog=_prog("check-configs"))


COMMANDS = {
    "demo": demo,
    "train": train,
    "enjoy": enjoy,
    "evaluate": evaluate,
    "multi-seed": multi_seed,
    "check-configs": check_configs,
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        print(__doc__)
        print(f"commands: {', '.join(COMMANDS)}")
        return 2
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
