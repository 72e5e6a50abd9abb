"""
How well a saved DualSMC agent's transition model T predicts one env step: random actions from seeded episodes, the
true state before and after each step (``info["state"]``), against T's mean displacement and its reward head.

    python benchmarks/transition_probe.py --models PATH [PATH ...] [--env FloorPositioning-v0] [--steps 2000] \
        [--out benchmarks/results/transition_probe.json]

Per model it prints the slope c of T's mean displacement regressed on the true one (least squares through 0; 1 for a
T that models one step), the ratio of their mean lengths, the RMS error of T's mean displacement, T's mean predicted
std, and the mean reward against the reward head's. Written for session 19's fix: with ``n_steps`` = 3 the transition
model had learned the displacement and return of a 3-step window.
"""

import argparse
import json
from pathlib import Path

import numpy as np
from _results import RESULTS_DIR, machine


def probe(model, env_id: str, n_steps: int, seed: int) -> dict[str, float]:
    """T against ``n_steps`` env steps of uniform random actions (episodes seeded from ``seed``)."""
    import gymnasium as gym
    import torch as th

    env = gym.make(env_id)
    env.action_space.seed(seed)
    _, info = env.reset(seed=seed)
    states, actions, next_states, rewards = [], [], [], []
    for _ in range(n_steps):
        action = env.action_space.sample()
        state = np.asarray(info["state"], dtype=np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        states.append(state)
        actions.append(model.policy.scale_action(action))
        next_states.append(np.asarray(info["state"], dtype=np.float32))
        rewards.append(reward)
        if terminated or truncated:
            _, info = env.reset()
    s, a, s2 = (th.as_tensor(np.stack(x), dtype=th.float32) for x in (states, actions, next_states))
    with th.inference_mode():
        mean, log_std, reward_hat = model.policy.transition_model(s, a)
    true_step, predicted = (s2 - s).numpy(), mean.numpy()
    return {
        "slope": float((true_step * predicted).sum() / (true_step**2).sum()),
        "length_ratio": float(np.linalg.norm(predicted, axis=1).mean() / np.linalg.norm(true_step, axis=1).mean()),
        "true_step_length": float(np.linalg.norm(true_step, axis=1).mean()),
        "rms_error": float(np.sqrt(((predicted - true_step) ** 2).sum(-1).mean())),
        "predicted_std": float(log_std.exp().mean()),
        "mean_reward": float(np.mean(rewards)),
        "mean_predicted_reward": float(reward_hat.mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", required=True)
    parser.add_argument("--env", default="FloorPositioning-v0")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(RESULTS_DIR / "transition_probe.json"))
    args = parser.parse_args()

    import dualsmc_envs  # noqa: F401  (registers the envs)
    import torch as th

    from sb3_dualsmc import DualSMC

    th.set_num_threads(args.threads)
    results = {"machine": machine(), "env": args.env, "steps": args.steps, "seed": args.seed, "models": {}}
    for path in args.models:
        model = DualSMC.load(path, device="cpu")
        row = {"n_steps": int(model.n_steps), **probe(model, args.env, args.steps, args.seed)}
        results["models"][path] = row
        print(f"{path} (n_steps {row['n_steps']}): " + ", ".join(f"{k} {v:.4g}" for k, v in row.items() if k != "n_steps"))
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
