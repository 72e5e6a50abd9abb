"""
Start a saved floor-positioning agent at the corners where session 4's time-outs lingered and watch it: how many of its
moves the walls refuse (the robot stays put), whether it reaches the true target, and what T predicted for the moves
that were refused (a T that knows the walls predicts no displacement for them).

    python benchmarks/floor_corner_probe.py --model PATH [--steps 60] [--seeds 3] \
        [--out benchmarks/results/floor_corner_probe.json]

The agent acts through ``predict`` from a fresh belief, as in an episode; only the start state is chosen
(``reset(options={"state": ...})``).
"""

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: (x, y) starts: upper floor beside the middle wall, right of the stub at x = 1.2; lower floor below the stub at x = 0.4
STARTS = ((1.9, 0.51), (1.5, 0.55), (0.42, 0.48), (0.6, 0.45))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "floor_corner_probe.json"))
    args = parser.parse_args()

    import gymnasium as gym
    import torch as th

    th.set_num_threads(args.threads)
    from dualsmc_envs.floor_positioning import STEP_SIZE

    from sb3_dualsmc import DualSMC

    model = DualSMC.load(args.model, device="cpu")
    env = gym.make("FloorPositioning-v0")
    rows = []
    for start in STARTS:
        for seed in range(args.seeds):
            obs, info = env.reset(seed=seed, options={"state": start})
            state, episode_start = None, np.array([True])
            refused, predicted, intended, success, length = 0, [], [], False, 0
            for _ in range(args.steps):
                length += 1
                action, state = model.predict(obs[None], state=state, episode_start=episode_start)
                episode_start = np.array([False])
                before = info["state"].copy()
                obs, _, terminated, _, info = env.step(action[0])
                if np.allclose(info["state"], before):
                    refused += 1
                    with th.no_grad():
                        mean, _, _ = model.policy.transition_model(
                            th.as_tensor(before)[None], th.as_tensor(action[0], dtype=th.float32)[None]
                        )
                    predicted.append(float(mean.norm()))
                    intended.append(float(STEP_SIZE * np.linalg.norm(np.clip(action[0], -1, 1))))
                if terminated:
                    success = True
                    break
            rows.append(
                {
                    "start": list(start),
                    "seed": seed,
                    "success": success,
                    "steps": length,
                    "refused_moves": refused,
                    "t_displacement_for_refused_moves_mean": float(np.mean(predicted)) if predicted else None,
                    "intended_displacement_for_refused_moves_mean": float(np.mean(intended)) if intended else None,
                    "end": [round(float(v), 3) for v in info["state"]],
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"model": args.model, "steps": args.steps, "runs": rows}, indent=1))
    print(f"Wrote {args.out}")


if __name__ == "__main__":
    main()
