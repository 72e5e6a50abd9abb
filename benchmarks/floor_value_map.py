"""
How far is a floor-positioning critic from the task's optimal values? Compares a saved DualSMC model's critic Q (on the
true state, as trained) with the optimal Q* of the true dynamics, on a grid of states over both floors.

    python benchmarks/floor_value_map.py --models RUN/model_190000.zip ... [--out benchmarks/results/floor_value_map.json]

Q* comes from value iteration over the environment's own ``move`` and ``reward_and_done`` (the exact geometry: walls,
stubs, refused moves) on a 0.025 grid, with 64 actions (32 unit directions and the same scaled to the action box's
edge), next states snapped to the grid: an approximation of the continuous task, close enough to rank directions.
For each state band of V* = max_a Q* (near the target, mid-way, far: the far states lie beside the false target) it
prints the mean V* and the critic's mean max_a Q, their correlation, and the **steps lost** by acting greedily on
the critic: log(V*(s) / Q*(s, argmax_a Q(s, a))) / log(1/γ), i.e. how many steps later the greedy action arrives
than the best one (0: the critic's direction is optimal). The planner acts on the critic's ranking of a few of π's
actions, so where the ranking is wrong or flat the agent wanders: this is what makes long episodes.
"""

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GRID = 0.025
N_X, N_Y = round(2.0 / GRID) + 1, round(1.0 / GRID)  # x on the lattice 0 … 2, y at half-steps (never on the middle wall)
BANDS = ((60.0, 101.0), (25.0, 60.0), (1.0, 25.0))
WIDTHS = (12, 7, 9, 11, 7, 12, 10, 10)


def grid_states() -> np.ndarray:
    """States on a ``GRID`` lattice over the building, shape (N_X · N_Y, 2) float32, state ix · N_Y + iy."""
    x, y = np.meshgrid(np.arange(N_X) * GRID, GRID / 2 + np.arange(N_Y) * GRID, indexing="ij")
    return np.stack([x, y], -1).reshape(-1, 2).astype(np.float32)


def grid_actions() -> np.ndarray:
    """32 unit directions and the same directions scaled to the edge of the [-1, 1]^2 box, shape (64, 2)."""
    angles = np.linspace(-np.pi, np.pi, 32, endpoint=False)
    unit = np.stack([np.cos(angles), np.sin(angles)], -1)
    return np.concatenate([unit, unit / np.abs(unit).max(-1, keepdims=True)]).astype(np.float32)


def optimal_q(states: np.ndarray, actions: np.ndarray, gamma: float, iterations: int = 500) -> np.ndarray:
    """Q*(s, a) of the true dynamics by value iteration on the grid, shape (S, A)."""
    from dualsmc_envs.floor_positioning import FloorPositioningEnv

    def snap(points: np.ndarray) -> np.ndarray:
        """Index of the nearest grid state (see :func:`grid_states`)."""
        ix = np.clip(np.round(points[:, 0] / GRID), 0, N_X - 1).astype(int)
        iy = np.clip(np.round((points[:, 1] - GRID / 2) / GRID), 0, N_Y - 1).astype(int)
        return ix * N_Y + iy

    successors, rewards, dones = [], [], []
    for a in actions:
        nxt = FloorPositioningEnv.move(states, np.broadcast_to(a, states.shape))
        r, d = FloorPositioningEnv.reward_and_done(nxt)
        successors.append(snap(nxt))
        rewards.append(r)
        dones.append(d)
    successors, rewards, dones = np.stack(successors, 1), np.stack(rewards, 1), np.stack(dones, 1)
    v = np.zeros(len(states))
    for _ in range(iterations):
        q = rewards + np.where(dones, 0.0, gamma * v[successors])
        new_v = q.max(1)
        if np.abs(new_v - v).max() < 1e-9:
            break
        v = new_v
    return q


def critic_q(model, states: np.ndarray, actions: np.ndarray):
    import torch as th

    with th.no_grad():
        s = th.as_tensor(states).repeat_interleave(len(actions), 0).unsqueeze(1)
        a = th.as_tensor(actions).repeat(len(states), 1).unsqueeze(1)
        return model.policy.critic.min_q(s, a).view(len(states), len(actions)).numpy()


def compare(q: np.ndarray, q_star: np.ndarray, gamma: float) -> list[dict]:
    v_star = q_star.max(1)
    greedy = q.argmax(1)
    q_star_greedy = q_star[np.arange(len(q)), greedy]
    with np.errstate(divide="ignore", invalid="ignore"):
        lost = np.log(v_star / np.maximum(q_star_greedy, 1e-12)) / np.log(1.0 / gamma)
    rows = []
    for lo, hi in BANDS:
        m = (v_star >= lo) & (v_star < hi)
        rows.append(
            {
                "v_star_band": [lo, hi],
                "states": int(m.sum()),
                "mean_v_star": float(v_star[m].mean()),
                "mean_max_q": float(q.max(1)[m].mean()),
                "correlation": float(np.corrcoef(v_star[m], q.max(1)[m])[0, 1]),
                "mean_steps_lost": float(np.minimum(lost[m], 200.0).mean()),
                "share_greedy_within_1_step": float((lost[m] <= 1.0).mean()),
                "q_spread_over_actions": float((q.max(1) - np.median(q, 1))[m].mean()),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "floor_value_map.json"))
    args = parser.parse_args()

    import torch as th

    th.set_num_threads(args.threads)
    import dualsmc_envs  # noqa: F401

    from sb3_dualsmc import DualSMC

    states, actions = grid_states(), grid_actions()
    report: dict = {"grid": GRID, "actions": len(actions), "models": {}}
    q_star_cache: dict[float, np.ndarray] = {}
    for path in args.models:
        model = DualSMC.load(path, device="cpu")
        gamma = float(model.gamma)
        if gamma not in q_star_cache:
            q_star_cache[gamma] = optimal_q(states, actions, gamma)
        rows = compare(critic_q(model, states, actions), q_star_cache[gamma], gamma)
        report["models"][path] = {"gamma": gamma, "bands": rows}
        print(path)
        header = ("V* band", "states", "mean V*", "mean maxQ", "corr", "steps lost", "<=1 step", "Q spread")
        cells = [f"{h:>{w}}" for h, w in zip(header, WIDTHS, strict=True)]
        print("  " + f"{header[0]:<{WIDTHS[0]}}" + "".join(cells[1:]))
        for r in rows:
            band = f"[{r['v_star_band'][0]:.0f}, {r['v_star_band'][1]:.0f})"
            print(
                f"  {band:<12}{r['states']:>7}{r['mean_v_star']:>9.1f}{r['mean_max_q']:>11.1f}{r['correlation']:>7.2f}"
                f"{r['mean_steps_lost']:>12.2f}{100 * r['share_greedy_within_1_step']:>9.0f}%"
                f"{r['q_spread_over_actions']:>10.2f}"
            )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"Wrote {args.out}")


if __name__ == "__main__":
    main()
