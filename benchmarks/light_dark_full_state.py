"""
Is LightDark3D-v0's sparse reward learnable at all within a short budget once the state is known? Trains an agent on
the fully observed env (``FullyObserved``: the observation is the true 5-D state, images off) and counts how the
training episodes end, per block of env steps: the RL half of the problem without the filter.

    python benchmarks/light_dark_full_state.py --algo sac --gamma 0.95 --steps 60000 [--seed 0]
    python benchmarks/light_dark_full_state.py --algo dualsmc --gamma 0.95 --steps 60000   # full_observation=True
    python benchmarks/light_dark_full_state.py --algo dualsmc --kwargs '{"target_entropy": 0.0}' --out OUT.json
    python benchmarks/light_dark_full_state.py --algo sac --gamma 0.99 --learning-starts 10000 --save runs/x.zip

``sac``: SB3's SAC (128 x 128 networks, ``learning_starts`` from ``--learning-starts`` (2,000), batch 128, lr 3e-4,
otherwise SB3's defaults). ``dualsmc``: DualSMC with ``full_observation=True`` and the zoo's column B planner and
learner settings (N = 10, H = 10, batch 128, lr 3e-4, ``--learning-starts`` random steps first), its networks' hidden
sizes from column B.
Prints one line per ``--block`` env steps (episodes ended, at the goal, in a trap) and writes them as JSON
(default ``benchmarks/results/light_dark_full_state_<algo>_gamma<γ>_seed<S>.json``).
"""

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import torch as th
from _results import machine  # benchmarks/_results.py (the script's folder is on sys.path)
from stable_baselines3.common.callbacks import BaseCallback

ROOT = Path(__file__).resolve().parents[1]


class EpisodeOutcomes(BaseCallback):
    """
    Counts the training episodes that end at the goal (``info["is_success"]``) and in a trap (``info["in_trap"]``), per
    block of ``block`` env steps.

    :param block: env steps per reported block
    """

    def __init__(self, block: int) -> None:
        super().__init__()
        self.block = block
        self.blocks: list[dict] = []
        self._episodes = self._goals = self._traps = 0
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done:
                self._episodes += 1
                self._goals += bool(info.get("is_success", False))
                self._traps += bool(info.get("in_trap", False))
        if self.num_timesteps % self.block == 0:
            row = {
                "env_steps": int(self.num_timesteps),
                "episodes": self._episodes,
                "goal": self._goals,
                "trap": self._traps,
                "seconds": round(time.perf_counter() - self._start, 1),
            }
            self.blocks.append(row)
            print(json.dumps(row), flush=True)
            self._episodes = self._goals = self._traps = 0
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["sac", "dualsmc"], required=True)
    parser.add_argument("--gamma", type=float, default=0.95)
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--block", type=int, default=5_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--learning-starts", type=int, default=2000, help="env steps of random actions first")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--kwargs", default="{}", help="DualSMC arguments overriding the ones above, as JSON (zoo keys: noise_type, ...)"
    )
    parser.add_argument("--out", default=None)
    parser.add_argument("--save", default=None, help="save the trained model there (a .zip path), for inspection")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    import dualsmc_envs  # noqa: F401  (registers LightDark3D-v0)
    from dualsmc_envs import FullyObserved
    from stable_baselines3 import SAC

    from sb3_dualsmc import DualSMC, zoo

    env = FullyObserved(gym.make("LightDark3D-v0", render_images=False))
    common = {
        "gamma": args.gamma,
        "learning_rate": 3e-4,
        "batch_size": 128,
        "learning_starts": args.learning_starts,
        "seed": args.seed,
        "verbose": 0,
    }
    if args.algo == "sac":
        model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [128, 128]}, **common)
    else:
        entry = zoo.config_entry(zoo.ALGO, "LightDark3D-v0", ROOT / "zoo_configs")
        column_b = {
            **{key: entry[key] for key in ("n_trajectories", "planning_horizon", "planner_resample_every", "buffer_size")},
            "policy_kwargs": {"net_arch": {"transition": [128, 128, 128], "critic": [128, 128], "actor": [128, 128]}},
        }
        kwargs = zoo.constructor_kwargs({**common, **column_b, **json.loads(args.kwargs)}, n_actions=1)
        model = DualSMC("MlpPolicy", env, full_observation=True, **kwargs)
    outcomes = EpisodeOutcomes(args.block)
    start = time.perf_counter()
    model.learn(args.steps, callback=outcomes)
    seconds = time.perf_counter() - start
    if args.save:
        model.save(args.save)
    record = {
        "algo": args.algo,
        "gamma": args.gamma,
        "learning_starts": args.learning_starts,
        "kwargs": json.loads(args.kwargs),
        "seed": args.seed,
        "env_steps": args.steps,
        "train_seconds": round(seconds, 1),
        "blocks": outcomes.blocks,
        "machine": machine(),
    }
    out = (
        Path(args.out)
        if args.out
        else ROOT / "benchmarks" / "results" / (f"light_dark_full_state_{args.algo}_gamma{args.gamma}_seed{args.seed}.json")
    )
    out.write_text(json.dumps(record, indent=1) + "\n")
    goals = sum(b["goal"] for b in outcomes.blocks)
    print(f"{args.algo} γ={args.gamma} seed {args.seed}: {goals} goals in {args.steps} steps, {seconds:.0f} s -> {out}")


if __name__ == "__main__":
    main()
