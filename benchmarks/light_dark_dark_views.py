"""
How much does LightDark3D-v0's dark tell the four start platforms apart? A probe of the environment (no agent).

    MUJOCO_GL=egl python benchmarks/light_dark_dark_views.py [--headings 45 90 135] [--out-dir benchmarks/results]

For each start platform (its centre) and each heading (degrees, 90 = north, towards the light), the noise-free
first-person view (``first_person``: nothing beyond ``dark_depth`` in the dark), and for every pair of platforms at the
same heading the number of pixels whose colour differs by more than three standard deviations of the dark's pixel
noise in some channel (``3 * dark_noise_std``): pixels a single noisy frame tells apart. Also the pixels of the traps'
red (R > 100, G < 60, B < 60), since the traps next to the inner platforms are within the torch's range. Writes
``light_dark_dark_views.json`` and a PNG grid of the views (rows: headings, columns: platforms).

Zero differing pixels at every heading would mean the dark, at the start, does not reveal the platform (the paper's
intent: the robot must go up to the decals to localise); many mean one frame suffices.
"""

import argparse
import itertools
import json
import math
import os
from pathlib import Path

import numpy as np
from _results import RESULTS_DIR, machine  # benchmarks/_results.py (the script's folder is on sys.path)

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--headings", type=float, nargs="+", default=[45.0, 90.0, 135.0], help="degrees, 90 = north")
    parser.add_argument("--out-dir", default=str(RESULTS_DIR))
    args = parser.parse_args()

    import gymnasium as gym
    import matplotlib
    from dualsmc_envs import light_dark as ld  # importing the package registers LightDark3D-v0

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = gym.make("LightDark3D-v0").unwrapped
    env.reset(seed=0)
    threshold = 3.0 * env.dark_noise_std
    centres = ld.PLATFORM_CENTERS
    views: dict[float, list[np.ndarray]] = {}
    results: dict = {"machine": machine("mujoco"), "threshold": threshold, "dark_depth": env.dark_depth, "headings": {}}
    for heading in args.headings:
        theta = math.radians(heading)
        images = [env.first_person(np.array([x, y, math.cos(theta), math.sin(theta)])).astype(np.int16) for x, y in centres]
        views[heading] = images
        red = [int(((im[..., 0] > 100) & (im[..., 1] < 60) & (im[..., 2] < 60)).sum()) for im in images]
        pairs = {
            f"{a}-{b}": int((np.abs(images[a] - images[b]).max(-1) > threshold).sum())
            for a, b in itertools.combinations(range(len(images)), 2)
        }
        results["headings"][str(heading)] = {"trap_red_pixels": red, "pixels_differing_by_3_sigma": pairs}
        print(f"heading {heading:5.1f}°: trap-red pixels per platform {red}; pixels differing by > 3σ per pair {pairs}")
    env.close()

    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "light_dark_dark_views.json").write_text(json.dumps(results, indent=1) + "\n")
    fig, axes = plt.subplots(len(args.headings), len(centres), figsize=(2.2 * len(centres), 2.3 * len(args.headings)))
    axes = np.atleast_2d(axes)
    for row, heading in enumerate(args.headings):
        for col, image in enumerate(views[heading]):
            axes[row, col].imshow(image.astype(np.uint8))
            axes[row, col].set(xticks=[], yticks=[], title=f"platform {col}, {heading:.0f}°")
    fig.suptitle("LightDark3D-v0: noise-free first-person views from the four start platforms")
    fig.tight_layout()
    fig.savefig(out_dir / "light_dark_dark_views.png", dpi=80)
    print(f"written to {out_dir / 'light_dark_dark_views.json'} and {out_dir / 'light_dark_dark_views.png'}")


if __name__ == "__main__":
    main()
