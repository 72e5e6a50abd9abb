"""
How much do a ModifiedReacher-v0 episode's readings say about the hidden target? The exact Bayes posterior over the
target (a grid over Reacher's target disc, uniform prior, the env's own likelihood r ~ N(‖fingertip − target‖, σ²)
with the fingertip known from the observed joints) along held-out episodes, against the trained agent's belief.

    MUJOCO_GL=egl python benchmarks/reacher_exact_posterior.py --run-dir runs/reacher_observed/dualsmc_seed0 \
        [--episodes 50] [--label NAME] [--expert | --expert-on-posterior] [--true-likelihood] [--proposer-fraction F] \
        [--resample-jitter H] [--exact-filter]
    MUJOCO_GL=egl python benchmarks/reacher_exact_posterior.py --run-dir runs/reacher_smcp/smcp_full_seed0 \
        --planner-target posterior-mean|posterior-sample|true

The agent acts through ``predict`` (sampling) on its own belief; ``--expert`` instead replays the filter probe's
expert (torques towards the true target, reacher_filter_probe.expert_action), with the agent's filter tracking it;
``--expert-on-posterior`` aims the same expert at the exact posterior's mean (what knowing only the readings costs).
``--true-likelihood`` swaps Z inside the agent's filter for the env's likelihood (the same K particles, proposer,
resampling and T), ``--proposer-fraction`` and ``--resample-jitter`` change the share of proposals at each
resampling and its regularisation: which part of the filter loses what the readings hold. ``--exact-filter`` has the
agent plan on the exact posterior itself (what the agent's π, Q and planner make of a perfect filter).
``--planner-target`` loads a planner trained on the true state (a ``smcp_full`` run) and gives it the true state with
the target replaced by the exact posterior's mean through o_t (``posterior-mean``: a certainty-equivalent agent with a
perfect filter and the fully observed agent's π, Q and planner), by one draw from the posterior (``posterior-sample``)
or not replaced (``true``: the same planner on the same episodes, fully observed): the difference is what the
full-observation planner loses from knowing the target only through the readings. Per time step,
mean over episodes: the target error of the exact posterior's mean and its spread, the agent's belief mean's error,
the exact posterior's log density at the agent's belief mean relative to its maximum (how implausible the agent's
belief is given everything observed), and the fingertip's distance to the target. If the exact posterior is sharp
where the agent's belief is off, the filter loses information the readings hold; if the exact posterior is as wide
as the belief's error, the agent's motion leaves the target ambiguous. Grid spacing 2 mm; seed 0 for the draws.
Writes ``benchmarks/results/reacher_exact_posterior_LABEL.json``.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
STEPS = (0, 1, 3, 5, 10, 15, 25, 49)
GRID = 0.002


def grid_targets() -> np.ndarray:
    """Grid points (n, 2) inside Reacher's target disc (Reacher-v5 samples the target uniformly in it)."""
    from dualsmc_envs.modified_reacher import TARGET_RADIUS

    axis = np.arange(-TARGET_RADIUS, TARGET_RADIUS + GRID / 2, GRID)
    xs, ys = np.meshgrid(axis, axis, indexing="ij")
    points = np.stack([xs.ravel(), ys.ravel()], -1)
    return points[np.linalg.norm(points, axis=-1) <= TARGET_RADIUS]


def exact_belief(model, state, targets: np.ndarray, log_post: np.ndarray, rng: np.random.Generator) -> tuple:
    """The agent's belief state with its particles' targets drawn from the grid posterior ``log_post`` (jittered
    within a grid cell) and uniform weights; the other components are set from o_t by the filter's update."""
    k = model.particle_filter.n_particles
    if state is None:  # the first step: a belief shaped as predict's, from the model's own prior
        z_model = model.policy.observation_model
        hidden = np.zeros((1, z_model.lstm_layers, z_model.lstm_hidden_size), dtype=np.float32)
        particles = np.zeros((1, k, model.state_space.shape[0]), dtype=np.float32)
        state = (particles, np.zeros((1, k), dtype=np.float32), hidden, hidden.copy(), np.zeros(1, dtype=np.int64))
    weights = np.exp(log_post - log_post.max())
    draw = rng.choice(len(targets), size=k, p=weights / weights.sum())
    particles = np.array(state[0], copy=True)
    particles[0, :, 6:8] = targets[draw] + rng.uniform(-GRID / 2, GRID / 2, size=(k, 2))
    log_weights = np.full((1, k), -np.log(k), dtype=np.float32)
    return (particles, log_weights, *state[2:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", default="runs/reacher_observed/dualsmc_seed0")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed-offset", type=int, default=10_000_000, help="held-out episode seeds")
    parser.add_argument("--expert", action="store_true", help="act with the probe's expert instead of the agent")
    parser.add_argument(
        "--expert-on-posterior",
        action="store_true",
        help="the expert aims at the exact posterior's mean instead of the true target (a partially observed expert)",
    )
    parser.add_argument(
        "--true-likelihood", action="store_true", help="the agent's filter weighs its particles by the env's likelihood, not Z"
    )
    parser.add_argument(
        "--proposer-fraction",
        type=float,
        default=None,
        help="the agent filter's (K − K')/K for this probe (default: the run's)",
    )
    parser.add_argument(
        "--resample-jitter", type=float, default=None, help="the agent filter's resample_jitter h (default: the run's)"
    )
    parser.add_argument(
        "--exact-filter",
        action="store_true",
        help="the agent plans on the exact posterior: before each step its K particles are redrawn from the grid "
        "posterior through o_{t-1} and weighed by the env's likelihood of o_t (implies --true-likelihood)",
    )
    parser.add_argument(
        "--planner-target",
        choices=["posterior-mean", "posterior-sample", "true"],
        default=None,
        help="act with a planner trained on the true state (--run-dir of a smcp_full run), given the true state with "
        "the target replaced by the exact posterior's mean, a posterior draw, or the true target",
    )
    parser.add_argument("--label", default="agent")
    args = parser.parse_args()
    if args.planner_target and (args.expert or args.expert_on_posterior or args.exact_filter or args.true_likelihood):
        parser.error("--planner-target acts with the loaded planner; it excludes the expert and filter options")
    th.set_num_threads(1)
    import dualsmc_envs  # noqa: F401  (registers the domain)
    import gymnasium as gym
    from _results import load_run  # benchmarks/_results.py (on sys.path)
    from dualsmc_envs.modified_reacher import ModifiedReacherEnv
    from reacher_comparison import TrueLikelihood  # benchmarks/ (the script's folder is on sys.path)
    from reacher_filter_probe import expert_action

    model = load_run(args.run_dir)
    model.record_plans = True
    if args.planner_target and not model.full_observation:
        raise SystemExit(f"--planner-target needs a run trained with full_observation=True, {args.run_dir} is not")
    env = gym.make("ModifiedReacher-v0")
    sigma = float(env.unwrapped.obs_noise_std)
    if args.proposer_fraction is not None:
        model.set_hyperparameters(proposer_fraction=args.proposer_fraction)
    if args.resample_jitter is not None:
        model.set_hyperparameters(resample_jitter=args.resample_jitter)
    if args.true_likelihood or args.exact_filter:
        model.particle_filter.observation_model = TrueLikelihood(model.particle_filter.observation_model, sigma)
    targets = grid_targets()
    n_steps = env.spec.max_episode_steps
    shape = (args.episodes, n_steps)
    exact_error, exact_spread, agent_error, implausibility, tip_distance = (np.full(shape, np.nan) for _ in range(5))
    control = []
    returns, rng, start = [], np.random.default_rng(0), time.perf_counter()
    for episode in range(args.episodes):
        obs, info = env.reset(seed=args.seed_offset + episode)
        state, first, log_post, total = None, np.ones(1, dtype=bool), np.zeros(len(targets)), 0.0
        for t in range(n_steps):
            if args.exact_filter:
                state, first[:] = exact_belief(model, state, targets, log_post, rng), False
            if not args.planner_target:
                action, state = model.predict(obs, state=state, episode_start=first)  # the agent's filter tracks o_t
            first[:] = False
            tip = ModifiedReacherEnv.fingertip_position(info["state"])
            distance = np.linalg.norm(targets - tip, axis=-1)
            log_post += -0.5 * ((obs[6] - distance) / sigma) ** 2  # the env's likelihood of the reading r_t
            weights = np.exp(log_post - log_post.max())
            weights /= weights.sum()
            mean = weights @ targets
            if args.planner_target:  # the fully observed planner, the target replaced by the posterior's
                assumed = np.array(info["state"], dtype=np.float32, copy=True)
                if args.planner_target == "posterior-mean":
                    assumed[6:8] = mean
                elif args.planner_target == "posterior-sample":
                    assumed[6:8] = targets[rng.choice(len(targets), p=weights)]
                action, state = model.predict(assumed, state=state, episode_start=np.array([t == 0]))
            if args.expert or args.expert_on_posterior:  # the expert's torques towards the true target or the mean
                aim = np.array(info["state"], copy=True)
                if args.expert_on_posterior:
                    aim[6:8] = mean
                action = expert_action(aim, t, rng)
            true = info["state"][6:8]
            belief = assumed[6:8] if args.planner_target else model.last_summary.mean[0, 6:8].numpy()
            exact_error[episode, t] = np.linalg.norm(mean - true)
            exact_spread[episode, t] = np.sqrt(weights @ ((targets - mean) ** 2).sum(-1))
            agent_error[episode, t] = np.linalg.norm(belief - true)
            nearest = np.argmin(np.linalg.norm(targets - belief, axis=-1))  # the grid point of the agent's belief
            implausibility[episode, t] = log_post[nearest] - log_post.max()
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            tip_distance[episode, t] = info["distance"]  # after the step: what reward_dist charges
            control.append(float(info["reward_ctrl"]))
            if terminated or truncated:
                break
        returns.append(total)
    rows = {
        "exact_posterior_error_m": np.nanmean(exact_error, 0).tolist(),
        "exact_posterior_spread_m": np.nanmean(exact_spread, 0).tolist(),
        "agent_belief_error_m": np.nanmean(agent_error, 0).tolist(),
        "agent_belief_log_density_below_max": np.nanmedian(implausibility, 0).tolist(),
        "fingertip_target_distance_m": np.nanmean(tip_distance, 0).tolist(),
    }
    if args.planner_target:
        actor = f"full-observation planner, target: {args.planner_target}"
        agent_filter = "none: the true state" if args.planner_target == "true" else "exact posterior"
    else:
        actor = "expert on the exact posterior" if args.expert_on_posterior else "expert" if args.expert else "agent"
        agent_filter = "exact posterior" if args.exact_filter else "true likelihood" if args.true_likelihood else "Z"
    result = {
        "run_dir": args.run_dir,
        "actor": actor,
        "agent_filter": agent_filter,
        "proposer_fraction": getattr(model.particle_filter, "n_proposed", 0) / model.particle_filter.n_particles,
        "resample_jitter": model.resample_jitter,
        "episodes": args.episodes,
        "obs_noise_std": sigma,
        "grid_m": GRID,
        "mean_return": float(np.mean(returns)),
        "mean_control_return": float(np.sum(control) / args.episodes),
        "seconds": round(time.perf_counter() - start, 1),
        "per_step": rows,
    }
    print(
        f"{result['actor']} acting, the agent's filter weighing by {result['agent_filter']} with proposer fraction "
        f"{result['proposer_fraction']}, jitter {result['resample_jitter']}, {args.episodes} held-out episodes: "
        f"return {result['mean_return']:.2f} "
        f"(control part {result['mean_control_return']:.2f})"
    )
    print("| step | " + " | ".join(str(t) for t in STEPS) + " | mean |")
    print("|---" * (len(STEPS) + 2) + "|")
    names = {
        "exact_posterior_error_m": "exact posterior: error of its mean (m)",
        "exact_posterior_spread_m": "exact posterior: spread (m)",
        "agent_belief_error_m": "agent's belief: error of its mean (m)",
        "agent_belief_log_density_below_max": "log posterior at the agent's belief mean − max (median)",
        "fingertip_target_distance_m": "fingertip to target after the step (m)",
    }
    for key, name in names.items():
        values = rows[key]
        print(f"| {name} | " + " | ".join(f"{values[t]:.3f}" for t in STEPS) + f" | {np.mean(values):.3f} |")
    out = ROOT / "benchmarks" / "results" / f"reacher_exact_posterior_{args.label}.json"
    out.write_text(json.dumps(result, indent=1))
    print(f"{result['seconds']:.0f} s; wrote {out}")


if __name__ == "__main__":
    main()
