"""
Held-out success of a floor-positioning agent split by the floor it starts on (a diagnostic of issue 3).

    python benchmarks/floor_by_floor.py --model PATH [--algo dualsmc|sac|ppo_lstm] [--episodes 100] [--deterministic]
        [--label NAME] [--out benchmarks/results/floor_by_floor.json]

``--algo sac`` or ``ppo_lstm`` loads a baseline of ``benchmarks/baselines_floor.py`` (SAC with the frame stack of its
zoo entry, through the same ``predict`` wrapper as there).

Runs :func:`sb3_dualsmc.common.evaluation.evaluate_pomdp` on the first ``--episodes`` held-out episodes and reports
success and mean steps separately for the episodes that start on the lower floor (y < 0.5, true target on the right)
and on the upper floor (y > 0.5, true target on the left). An agent that has learned only one floor's way to its target
scores about 50 % overall while solving one floor every time and the other never; this is how the oscillating learning
curves of docs/results.md were read.
"""

import argparse
from pathlib import Path

import dualsmc_envs  # noqa: F401  (registers FloorPositioning-v0)
import gymnasium as gym
import numpy as np
import torch as th
from _results import write_labelled  # benchmarks/_results.py (the script's folder is on sys.path)

from sb3_dualsmc import DualSMC
from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET, evaluate_pomdp

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True)
    parser.add_argument("--algo", choices=["dualsmc", "sac", "ppo_lstm"], default="dualsmc")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--deterministic", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--label", default=None, help="JSON label (default: the model path)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "floor_by_floor.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    if args.algo == "dualsmc":
        model = DualSMC.load(args.model, buffer_size=10)
    else:
        from rl_zoo3.utils import ALGOS

        from sb3_dualsmc import zoo
        from sb3_dualsmc.common.evaluation import FrameStackAgent

        model = ALGOS[args.algo].load(args.model, buffer_size=10) if args.algo == "sac" else ALGOS[args.algo].load(args.model)
        frame_stack = int(zoo.config_entry(args.algo, "FloorPositioning-v0", ROOT / "zoo_configs").get("frame_stack", 1))
        model = FrameStackAgent(model, frame_stack) if frame_stack > 1 else model
    result = evaluate_pomdp(model, "FloorPositioning-v0", args.episodes, deterministic=args.deterministic, batch_size=100)
    env = gym.make("FloorPositioning-v0")
    upper = np.array([env.reset(seed=HELD_OUT_SEED_OFFSET + i)[1]["state"][1] > 0.5 for i in range(args.episodes)])
    success = np.asarray(result.episode_successes)
    lengths = np.asarray(result.episode_lengths)
    figures = {"model": args.model, "algo": args.algo, "episodes": args.episodes, "deterministic": args.deterministic}
    figures["success"] = float(success.mean())
    for name, mask in (("lower", ~upper), ("upper", upper)):
        figures[f"{name}_episodes"] = int(mask.sum())
        figures[f"{name}_success"] = float(success[mask].mean())
        solved = mask & success
        figures[f"{name}_steps"] = float(lengths[solved].mean()) if solved.any() else float("nan")
    figures["false_target_rate"] = result.false_target_rate
    figures["mean_rmse"] = result.mean_rmse
    write_labelled(figures, args.label or args.model, args.out)


if __name__ == "__main__":
    main()
