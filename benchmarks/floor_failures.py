"""
Why do floor-positioning episodes fail? Run held-out episodes one at a time with a saved DualSMC model and sort
every failed one into a cause, by what the robot had seen and what the filter believed when it failed.

    python benchmarks/floor_failures.py --model PATH [--episodes 200] [--deterministic] [--mirror-only] \
        [--out benchmarks/results/floor_failures.json]

The floor is revealed only where a wall stub lies on a horizontal ray, i.e. when the robot's y is inside a stub's y
range (the 0.1-high strips along the outer and middle walls); in the middle bands both floors look alike.
Causes of a failure (the first false-target entry, or the time limit):

* ``unrevealed``: the robot never entered a revealing strip before it failed (it committed without looking);
* ``filter_wrong``: it had entered one, but the belief put most weight on the wrong floor when it failed;
* ``policy_wrong``: it had entered one and the belief was on the right floor, yet the agent went the wrong way;
* ``timeout``: no false target, 200 steps without reaching the true one.

It also probes the filter where the floors look alike (:func:`mirror_test`): a filter that knows nothing there must
weight a state and its mirror on the other floor equally, and propose both floors.
"""

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def revealing(states: np.ndarray) -> np.ndarray:
    """True where the observation at (x, y) differs between the floors (y inside a stub's open y range)."""
    from dualsmc_envs.floor_positioning import STUBS

    y = states[..., 1]
    return np.any([(y > lo) & (y < hi) for _, lo, hi in STUBS], axis=0)


def classify(record: dict) -> dict:
    """The outcome of one recorded episode (see :func:`sb3_dualsmc.common.plotting.record_episode`) and its cause."""
    from dualsmc_envs.floor_positioning import FALSE_TARGETS, MIDDLE_WALL_Y, TARGET_RADIUS

    states = np.asarray(record["states"], dtype=np.float64)  # s_0 .. s_T
    floor = int(states[0, 1] > MIDDLE_WALL_Y)
    # belief weight on the upper floor after each observation o_t (t = 0 .. T-1)
    particles, weights = np.asarray(record["particles"]), np.asarray(record["weights"])
    upper = (weights * (particles[..., 1] > MIDDLE_WALL_Y)).sum(-1)
    on_true_floor = upper if floor == 1 else 1.0 - upper
    hit_false = np.linalg.norm(states[1:] - FALSE_TARGETS[floor], axis=-1) <= TARGET_RADIUS
    seen = np.cumsum(revealing(states[:-1])) > 0  # entered a revealing strip at or before step t
    out = {"floor": floor, "length": record["length"], "success": bool(record["success"])}
    if record["success"]:
        out["cause"] = None
        return out
    t = int(np.argmax(hit_false)) if hit_false.any() else len(hit_false) - 1
    out["failed_at"] = t + 1
    out["belief_on_true_floor"] = round(float(on_true_floor[t]), 3)
    out["revealed_before"] = bool(seen[t])
    first_seen = int(np.argmax(seen)) if seen[t] else None
    out["belief_on_true_floor_after_reveal"] = None if first_seen is None else round(float(on_true_floor[first_seen]), 3)
    if not hit_false.any():
        out["cause"] = "timeout"
    elif not seen[t]:
        out["cause"] = "unrevealed"
    elif on_true_floor[t] < 0.5:
        out["cause"] = "filter_wrong"
    else:
        out["cause"] = "policy_wrong"
    return out


def mirror_test(model, n_states: int = 2000, steps: int = 8, seed: int = 0) -> dict:
    """
    Z and P on states of the lower ambiguous band and their mirrors (y + 0.5), which produce the same observations.

    :return: ``log_z_gap``: mean |log Z(o, s) − log Z(o, s + 0.5)| after one observation; ``accumulated_gap_over_4``:
        the share of observation sequences (``steps`` steps of random motion inside the band, the LSTM carried) after
        which the summed log-weight ratio of the pair exceeds 4 in magnitude (a 55:1 preference with no evidence);
        ``proposer_one_floor``: the share of observations for which over 90 % of P's proposals lie on one floor
    """
    import torch as th
    from dualsmc_envs.floor_positioning import FloorPositioningEnv

    rng = np.random.default_rng(seed)
    z_model, proposer = model.policy.observation_model, model.policy.proposer
    shift = np.array([0.0, 0.5], dtype=np.float32)
    with th.inference_mode():
        x = np.stack([rng.uniform(0.1, 1.9, n_states), rng.uniform(0.12, 0.38, n_states)], 1).astype(np.float32)
        hidden = z_model.initial_hidden(n_states, model.device)
        gaps, upper = [], None
        for t in range(steps):
            obs = FloorPositioningEnv.observe(x) + rng.normal(0, 0.01, (n_states, 4)).astype(np.float32)
            obs_t = th.as_tensor(obs, device=model.device)
            features, hidden = z_model.encode(obs_t, hidden)
            pair = th.as_tensor(np.stack([x, x + shift], 1), device=model.device)
            log_z = th.nn.functional.logsigmoid(z_model.logits(features, pair)).cpu().numpy()
            gaps.append(log_z[:, 0] - log_z[:, 1])
            if t == 0 and proposer is not None:  # P's share of upper-floor proposals for the first observations
                upper = (proposer(obs_t, 100)[..., 1] > 0.5).float().mean(1).cpu().numpy()
            action = rng.uniform(-1, 1, (n_states, 2)).astype(np.float32)
            x = FloorPositioningEnv.move(x, action)
            x[:, 1] = np.clip(x[:, 1], 0.11, 0.39)
    return {
        "log_z_gap": round(float(np.abs(gaps[0]).mean()), 3),
        "accumulated_gap_over_4": round(float((np.abs(np.sum(gaps, axis=0)) > 4).mean()), 3),
        "proposer_one_floor": None if upper is None else round(float(((upper < 0.1) | (upper > 0.9)).mean()), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--deterministic", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--mirror-only", action="store_true", help="only the mirror test of Z and P (seconds)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "floor_failures.json"))
    args = parser.parse_args()

    import torch as th

    th.set_num_threads(args.threads)
    from sb3_dualsmc import DualSMC
    from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET
    from sb3_dualsmc.common.plotting import record_episode

    model = DualSMC.load(args.model, device="cpu")
    if args.mirror_only:
        print(json.dumps({"model": args.model, "mirror_test": mirror_test(model)}))
        return
    episodes = []
    for i in range(args.episodes):
        record = record_episode(model, "FloorPositioning-v0", seed=HELD_OUT_SEED_OFFSET + i, deterministic=args.deterministic)
        episodes.append({"seed_index": i, **classify(record)})
    failed = [e for e in episodes if not e["success"]]
    causes = {c: sum(e["cause"] == c for e in failed) for c in ("unrevealed", "filter_wrong", "policy_wrong", "timeout")}
    summary = {
        "model": args.model,
        "episodes": args.episodes,
        "deterministic": args.deterministic,
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "failures": len(failed),
        "causes": causes,
        "failures_by_floor": {f: sum(e["floor"] == f for e in failed) for f in (0, 1)},
        "mirror_test": mirror_test(model),
    }
    print(json.dumps(summary, indent=1))
    Path(args.out).write_text(json.dumps({**summary, "episode_details": episodes}, indent=1))


if __name__ == "__main__":
    main()
