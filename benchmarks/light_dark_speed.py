"""
Environment steps per second of LightDark3D-v0 on one CPU core (no torch).

    MUJOCO_GL=egl python benchmarks/light_dark_speed.py [--cpu N] [--steps 3000] [--repeats 3] [--label NAME]
                                                        [--out benchmarks/results/light_dark_speed.json]

Pins the process (and so the software renderer's threads, which start with the GL context) to one core before the
first environment is built, then measures ``gym.make("LightDark3D-v0")`` stepping (resets included, as in training):

* ``random``: uniformly random actions (mostly in the dark part near the platforms);
* ``route``: a scripted route up into the light, along the decals and down into the cave (about half of its steps
  in the light, where more of the maze is in view and rendering costs more);
* ``no_render``: random actions with ``render_images=False`` (no image rendered: the dynamics, rewards and Python
  overhead alone);

and the median time of one first-person render in the light and in the dark, and of one top-down ``render()``.
Each rate is the median over ``--repeats`` runs. The load average is recorded: the number depends on what else runs.
Results are printed and merged into the JSON file under ``--label``.
"""

import argparse
import math
import os
import time
from pathlib import Path

from _results import machine, timed, write_labelled  # benchmarks/_results.py (the script's folder is on sys.path)

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cpu", type=int, default=None, help="core to pin to (default: the last allowed one)")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "light_dark_speed.json"))
    args = parser.parse_args()

    cpu = max(os.sched_getaffinity(0)) if args.cpu is None else args.cpu
    os.sched_setaffinity(0, {cpu})

    import dualsmc_envs.light_dark as ld
    import gymnasium as gym
    import numpy as np

    ld.register()

    def route_action(env: ld.LightDark3DEnv, waypoints: list, index: list) -> float:
        while index[0] < len(waypoints) - 1 and np.linalg.norm(env.position - waypoints[index[0]]) < 0.25:
            index[0] += 1
        d = np.asarray(waypoints[index[0]]) - env.position
        err = math.atan2(d[1], d[0]) - math.atan2(env.heading[1], env.heading[0])
        return float(np.clip(((err + math.pi) % (2 * math.pi) - math.pi) / ld.MAX_TURN, -1, 1))

    def steps_per_second(policy: str, render_images: bool = True) -> tuple[float, float]:
        env = gym.make("LightDark3D-v0", render_images=render_images)
        rng = np.random.default_rng(0)
        base = env.unwrapped
        rates, lit = [], 0
        for repeat in range(args.repeats):
            _, info = env.reset(seed=repeat)
            waypoints, index = [(ld.PLATFORM_CENTERS[info["platform"]][0], 2.3), (0.0, 2.3), (0.0, 0.0)], [0]
            env.step(np.zeros(1, dtype=np.float32))  # warm-up
            start = time.perf_counter()
            for _ in range(args.steps):
                a = rng.uniform(-1, 1) if policy == "random" else route_action(base, waypoints, index)
                _, _, terminated, truncated, info = env.step(np.array([a], dtype=np.float32))
                lit += info["lit"]
                if terminated or truncated:
                    _, info = env.reset()
                    waypoints, index = [(ld.PLATFORM_CENTERS[info["platform"]][0], 2.3), (0.0, 2.3), (0.0, 0.0)], [0]
            rates.append(args.steps / (time.perf_counter() - start))
        env.close()
        return float(np.median(rates)), lit / (args.steps * args.repeats)

    load_before = os.getloadavg()
    results: dict = {}
    for name, policy, render_images in (("random", "random", True), ("route", "route", True), ("no_render", "random", False)):
        rate, lit = steps_per_second(policy, render_images)
        results[f"{name}_steps_per_s"] = rate
        results[f"{name}_lit_fraction"] = lit

    env = ld.LightDark3DEnv(render_mode="rgb_array")
    env.reset(seed=0)
    views = {"lit": np.array([-2.0, 0.6, 0.0, 1.0]), "dark": np.array([-2.0, -2.0, 0.0, 1.0])}
    for name, state in views.items():
        results[f"observation_{name}_ms"] = timed(lambda state=state: env.observe_image(state), 300, warmup=1)
    results["top_down_render_ms"] = timed(env.render, 100, warmup=1)
    try:
        from OpenGL import GL

        env._gl.make_current()
        results["gl_renderer"] = GL.glGetString(GL.GL_RENDERER).decode()
    except Exception as exc:  # informative only
        results["gl_renderer"] = f"unknown ({type(exc).__name__})"
    env.close()

    results["steps"] = args.steps
    results["repeats"] = args.repeats
    results["cpu"] = cpu
    results["load_average_before_after"] = [round(load_before[0], 2), round(os.getloadavg()[0], 2)]
    results["machine"] = machine("mujoco")
    results["date"] = time.strftime("%Y-%m-%d %H:%M")
    write_labelled(results, args.label, args.out, width=28)


if __name__ == "__main__":
    main()
