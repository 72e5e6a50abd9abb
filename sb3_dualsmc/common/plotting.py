"""Figures: one test episode of the floor-positioning domain drawn like the paper's "qualitative results" figure."""

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np


def record_episode(model: Any, env_id: str | Any = "FloorPositioning-v0", seed: int = 0, deterministic: bool = False) -> dict:
    """
    Run one episode with a DualSMC model and keep, per step, the true state, the weighted particles, the belief mean,
    the planner's trajectories and the observation.

    :param env_id: a Gymnasium id, or a function that makes the environment
    :return: a dict of lists: ``states`` (D,), ``particles`` (K, D), ``weights`` (K,), ``means`` (D,), ``plans``
        (N, H + 1, M, D), ``observations``, plus ``success`` and ``length``
    """
    env = gym.make(env_id) if isinstance(env_id, str) else env_id()
    obs, info = env.reset(seed=seed)
    record: dict[str, Any] = {
        "states": [info["state"]],
        "particles": [],
        "weights": [],
        "means": [],
        "plans": [],
        "observations": [],
    }
    model.record_plans = True
    state, start, done, success = None, np.ones(1, dtype=bool), False, False
    try:
        while not done:
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=deterministic)
            start = np.zeros(1, dtype=bool)
            summary, plan = model.last_summary, model.last_plan
            record["particles"].append(summary.particles[0].cpu().numpy())
            record["weights"].append(summary.log_weights[0].exp().cpu().numpy())
            record["means"].append(summary.mean[0].cpu().numpy())
            record["plans"].append(plan.trajectories[0].cpu().numpy())
            record["observations"].append(obs)
            obs, _, terminated, truncated, info = env.step(action)
            record["states"].append(info["state"])
            success = success or bool(info.get("is_success", False))
            done = terminated or truncated
    finally:
        model.record_plans = False
        env.close()
    record["success"], record["length"] = success, len(record["means"])
    return record


def plot_floor_episode(record: dict, path: str | Path, n_panels: int = 6, env_id: str = "FloorPositioning-v0") -> Path:
    """
    Draw ``n_panels`` time steps of a recorded episode: the building, the weighted particles, the true path so far
    (blue), the belief mean (orange cross) and the planner's surviving trajectories (thin green lines, the
    highest-weight particle of each).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    scale = env.render_scale
    length = record["length"]
    steps = np.unique(np.linspace(0, length - 1, n_panels).round().astype(int))
    fig, axes = plt.subplots(int(np.ceil(len(steps) / 3)), 3, figsize=(13, 2.4 * np.ceil(len(steps) / 3)), squeeze=False)
    states = np.asarray(record["states"])
    for ax, t in zip(axes.flat, steps, strict=False):
        env.state = np.asarray(states[t], dtype=np.float32)
        env.set_render_particles(record["particles"][t], record["weights"][t])
        image = env.render()
        ax.imshow(image, extent=(0, image.shape[1] / scale, 0, image.shape[0] / scale))
        ax.plot(states[: t + 1, 0], states[: t + 1, 1], color="tab:blue", lw=1.5)
        for trajectory in record["plans"][t]:
            ax.plot(trajectory[:, 0, 0], trajectory[:, 0, 1], color="tab:green", lw=0.5, alpha=0.6)
        ax.plot(*record["means"][t], marker="x", color="tab:orange", ms=8, mew=2)
        ax.set(title=f"t = {t}", xticks=[], yticks=[])
    for ax in list(axes.flat)[len(steps) :]:
        ax.axis("off")
    outcome = "reached the true target" if record["success"] else "did not reach the true target"
    return _save(fig, f"DualSMC, one held-out episode: {outcome} in {length} steps", path)


def plot_light_dark_episode(record: dict, path: str | Path, n_frames: int = 5) -> Path:
    """
    One LightDark3D-v0 episode: top-down (walls, goal, traps, the lit upper part) with the true path and the belief
    particles at ``n_frames`` time steps (coloured by time), and the robot's first-person frames at those steps.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dualsmc_envs import light_dark as ld
    from matplotlib.patches import Rectangle

    length = record["length"]
    steps = np.unique(np.linspace(0, length - 1, n_frames).round().astype(int))
    fig = plt.figure(figsize=(3 * len(steps), 7.5))
    top = fig.add_subplot(2, 1, 1)
    top.add_patch(Rectangle((-ld.HALF_WIDTH, ld.LIGHT_Y), 2 * ld.HALF_WIDTH, ld.HALF_HEIGHT - ld.LIGHT_Y, color="lightblue"))
    for x0, x1, y0, y1 in ld.WALLS:
        top.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="dimgray"))
    g = ld.GOAL_HALF_SIZE
    top.add_patch(Rectangle(tuple(ld.GOAL_CENTER - g), 2 * g, 2 * g, color="orange"))
    for center in ld.TRAP_CENTERS:
        t = ld.TRAP_HALF_SIZE
        top.add_patch(Rectangle(tuple(center - t), 2 * t, 2 * t, color="firebrick", alpha=0.6))
    states = np.asarray(record["states"])
    top.plot(states[:, 0], states[:, 1], color="tab:blue", lw=2, label="true path")
    colors = plt.cm.viridis(np.linspace(0, 1, len(steps)))
    for color, t in zip(colors, steps, strict=True):
        particles, weights = record["particles"][t], record["weights"][t]
        top.scatter(particles[:, 0], particles[:, 1], s=4 + 60 * weights / weights.max(), color=color, alpha=0.6)
        top.plot(*record["means"][t][:2], marker="x", color=color, ms=9, mew=2, label=f"belief, t = {t}")
    top.set(xlim=(-ld.HALF_WIDTH, ld.HALF_WIDTH), ylim=(-ld.HALF_HEIGHT, ld.HALF_HEIGHT), aspect="equal", xticks=[], yticks=[])
    top.legend(loc="upper left", fontsize=7, ncol=2)
    for i, t in enumerate(steps):
        ax = fig.add_subplot(2, len(steps), len(steps) + i + 1)
        ax.imshow(np.asarray(record["observations"][t]["image"]).transpose(1, 2, 0))
        ax.set(title=f"robot's view, t = {t}", xticks=[], yticks=[])
    outcome = "reached the goal" if record["success"] else "did not reach the goal"
    return _save(fig, f"DualSMC on LightDark3D-v0, one held-out episode: {outcome} in {length} steps", path)


def _save(fig: Any, title: str, path: str | Path) -> Path:
    """Title, lay out, write and close a figure."""
    import matplotlib.pyplot as plt

    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
