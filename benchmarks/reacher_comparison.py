"""
The paper's modified-Reacher comparison (REFERENCE.md section 7): DualSMC on ModifiedReacher-v0 against the SMCP
planner given the true state (DualSMC with ``full_observation=True``: the top-M particles are the state itself)
and against SAC and RecurrentPPO on the same observation, each with its zoo_configs entry (column C for DualSMC).

    python benchmarks/reacher_comparison.py --methods dualsmc smcp_full sac ppo_lstm --seeds 0 1 2 --episodes 5000 \
        [--chunk-episodes 100] [--threads 1] [--runs-dir runs/reacher]
    python benchmarks/reacher_comparison.py --report-only     # curves PNG/JSON and the table from the runs so far
    python benchmarks/reacher_comparison.py --plot-particles  # the belief over the target along one episode

Each (method, seed) trains in chunks of ``--chunk-episodes`` episodes (50 steps each) and is resumable: the model
(and, off-policy, the replay buffer) is checkpointed after every chunk in ``--runs-dir/<method>_seed<S>``, with the
return of every training episode so far. ``--report-only`` writes ``benchmarks/results/reacher_curves.json`` and
``.png`` (mean return per episode, averaged over 100-episode windows, mean ± std over seeds) and the table of final
returns to ``benchmarks/results/reacher_table.md``: over the last 100 training episodes, and of each final model on
``--eval-episodes`` held-out episodes (seeds disjoint from training) acting through ``predict``, sampling and not.
``--plot-particles`` draws ``benchmarks/results/reacher_particles.png`` from the DualSMC run of ``--seeds[0]``.
``--kwargs JSON`` changes the zoo entry's keys for new runs (e.g. ``'{"policy_kwargs": {"lstm_layers": 0}}'``),
recorded in the run's record.json. ``--results-name NAME`` writes ``NAME_curves.*``, ``NAME_table.md`` and
``NAME_particles.*`` instead (a set of runs that must not overwrite the figures of another).
"""

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
ENV_ID = "ModifiedReacher-v0"
EPISODE_STEPS = 50
#: How ``predict(deterministic=True)`` seeds its noise (session 19: per filter step), kept with cached held-out returns
DETERMINISTIC_SEEDING = "filter_steps"
METHODS = {
    "dualsmc": "DualSMC (adversarial PF)",
    "smcp_full": "SMCP, full observation",
    "dualsmc_true_likelihood": "DualSMC, the env's likelihood in place of Z (oracle filter)",
    "sac": "SAC",
    "ppo_lstm": "RecurrentPPO",
}
WINDOW = 100


def _config(algo: str) -> dict[str, Any]:
    from sb3_dualsmc import zoo

    config = zoo.config_entry(algo, ENV_ID, ROOT / "zoo_configs")
    config.pop("n_timesteps")
    return config


def _algo(method: str) -> str:
    """The zoo algorithm of a method: SMCP with full observation is DualSMC planning on the true state."""
    return "dualsmc" if method in ("dualsmc", "smcp_full", "dualsmc_true_likelihood") else method


class TrueLikelihood(th.nn.Module):
    """
    Stands in for DualSMC's Z inside its particle filter (not in Z's training, which goes on unused): the env's own
    likelihood of the distance reading, log Z(o_t, s) = −(r_t − ‖fingertip(s) − target(s)‖)² / 2σ² (up to a
    constant), as a logit whose log-sigmoid is that log-likelihood. The LSTM state's shape and everything else of the
    filter (particles, proposer, resampling, T) stay the model's. A diagnostic: what the rest of DualSMC makes of a
    perfect observation model.
    """

    def __init__(self, z_model: th.nn.Module, sigma: float) -> None:
        super().__init__()
        self.z_model, self.sigma = z_model, sigma

    def __getattr__(self, name: str) -> Any:
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.z_model, name)

    def image_feature(self, obs: Any) -> None:
        return None

    def encode(self, obs: th.Tensor, hidden: Any, *extra: Any) -> tuple[th.Tensor, Any]:
        return obs, hidden  # the "feature" is the observation itself

    def logits(self, obs: th.Tensor, states: th.Tensor) -> th.Tensor:
        from dualsmc_envs.modified_reacher import ModifiedReacherEnv

        # the env's own noise-free reading of each particle (its kinematics), observation component 6
        distance = th.as_tensor(ModifiedReacherEnv.observe(states.cpu().numpy())[..., 6], device=states.device)
        log_likelihood = -0.5 * ((obs[:, 6:7] - distance) / self.sigma) ** 2
        p = 0.5 * log_likelihood.exp()  # logit(p) has log σ(logit) = log p = log-likelihood − log 2
        return p.log() - (-p).log1p()


def _prepare(method: str, model: Any) -> Any:
    """A method's change to a built or loaded model: the oracle filter's likelihood in place of Z."""
    if method == "dualsmc_true_likelihood":
        import dualsmc_envs.modified_reacher as reacher

        filt = model.particle_filter
        filt.observation_model = TrueLikelihood(filt.observation_model, reacher.OBS_NOISE_STD)
    return model


def _algo_class(method: str) -> Any:
    from sb3_dualsmc import zoo

    return zoo.register()[_algo(method)]  # the zoo's algorithm table, with DualSMC in it


def _wrapper(method: str) -> Any:
    from dualsmc_envs import FullyObserved

    return FullyObserved if method == "smcp_full" else None


def _make_model(method: str, seed: int, overrides: dict[str, Any] | None = None) -> Any:
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_dualsmc import zoo

    config = _config(_algo(method))
    for key, value in (overrides or {}).items():  # --kwargs: policy_kwargs merged key by key, the rest replaced
        if key == "policy_kwargs":
            value = {**zoo.constructor_kwargs(config, 1).get("policy_kwargs", {}), **value}
        config[key] = value
    policy, n_envs = config.pop("policy"), int(config.pop("n_envs", 1))
    env = make_vec_env(ENV_ID, n_envs=n_envs, seed=seed, wrapper_class=_wrapper(method))
    if method == "smcp_full":
        config["full_observation"] = True
    kwargs = zoo.constructor_kwargs(config, env.action_space.shape[0])
    return _prepare(method, _algo_class(method)(policy, env, seed=seed, verbose=0, **kwargs))


def train(method: str, seed: int, args: argparse.Namespace) -> None:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    run_dir = Path(args.runs_dir) / f"{method}_seed{seed}"
    from _results import load_for_resume, lock_run_dir, save_checkpoint  # benchmarks/_results.py (on sys.path)

    lock_run_dir(run_dir)  # makes it; held until the process exits
    ckpt, buffer_path, record_path = run_dir / "model.zip", run_dir / "replay_buffer.pkl", run_dir / "record.json"
    if ckpt.exists():
        record = json.loads(record_path.read_text())
        n_envs = int(_config(_algo(method)).get("n_envs", 1))
        seed_now = seed + 1000 * len(record["returns"])
        env = make_vec_env(ENV_ID, n_envs=n_envs, seed=seed_now, wrapper_class=_wrapper(method))
        model = _prepare(method, load_for_resume(_algo_class(method), ckpt, env, seed_now))
        if buffer_path.exists():
            model.load_replay_buffer(buffer_path)
    else:
        model = _make_model(method, seed, args.kwargs)
        record = {"method": method, "seed": seed, "returns": [], "train_seconds": 0.0}
        if args.kwargs:
            record["kwargs"] = args.kwargs
    static = list(getattr(model, "static_state_dims", None) or ())
    if static and "static_state_dims" not in record:  # from the start, or from a resume of an older checkpoint
        record["static_state_dims"] = {"dims": static, "from_episode": len(record["returns"])}
    observed = [list(pair) for pair in getattr(model, "observed_state_dims", None) or ()]
    if observed and "observed_state_dims" not in record:
        record["observed_state_dims"] = {"pairs": observed, "from_episode": len(record["returns"])}

    class Returns(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    record["returns"].append(float(info["episode"]["r"]))
            return True

    while len(record["returns"]) < args.episodes:
        n = min(args.chunk_episodes, args.episodes - len(record["returns"]))
        start = time.perf_counter()
        model.learn(n * EPISODE_STEPS, reset_num_timesteps=False, callback=Returns())
        record["train_seconds"] = round(record["train_seconds"] + time.perf_counter() - start, 1)
        save_checkpoint(model, ckpt, buffer_path, json.dumps(record), record_path)
        recent = record["returns"][-WINDOW:]
        print(
            f"{method} seed {seed}: {len(record['returns'])} episodes, last {len(recent)}: {np.mean(recent):.2f}", flush=True
        )


def held_out_returns(method: str, run_dir: Path, record: dict[str, Any], episodes: int) -> dict[str, float]:
    """
    Mean return of the run's final model on ``episodes`` held-out episodes (seeds from HELD_OUT_SEED_OFFSET, disjoint
    from training), acting through ``predict`` with and without sampling; cached in the run's record.json for the
    number of training episodes it was computed at.
    """
    cached = record.get("held_out")
    # (results cached before session 19 acted deterministically with one seed at every step: recomputed)
    if (
        cached
        and cached["at_episodes"] == len(record["returns"])
        and cached["episodes"] == episodes
        and cached.get("deterministic_seed") == DETERMINISTIC_SEEDING
    ):
        return cached
    import gymnasium as gym

    from sb3_dualsmc.common.evaluation import evaluate_pomdp

    load_kwargs = {"buffer_size": 1} if method != "ppo_lstm" else {}  # off-policy: no replay buffer needed to act
    model = _prepare(method, _algo_class(method).load(run_dir / "model.zip", device="cpu", **load_kwargs))
    wrapper = _wrapper(method)

    def make_env() -> gym.Env:
        env = gym.make(ENV_ID)
        return wrapper(env) if wrapper is not None else env

    result = {"at_episodes": len(record["returns"]), "episodes": episodes, "deterministic_seed": DETERMINISTIC_SEEDING}
    for mode, deterministic in (("stochastic", False), ("deterministic", True)):
        result[mode] = evaluate_pomdp(model, make_env, n_episodes=episodes, deterministic=deterministic).mean_return
    record["held_out"] = result
    (run_dir / "record.json").write_text(json.dumps(record))
    return result


def report(
    methods: list[str], seeds: list[int], runs_dir: Path, eval_episodes: int = 100, name: str = "reacher"
) -> dict[str, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves: dict[str, Any] = {}
    lines = [
        "| method | training return (last 100 episodes) | held-out return, stochastic | held-out, deterministic "
        "| episodes | seeds | training (h, mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    fig, ax = plt.subplots(figsize=(7, 4))
    for method in methods:
        runs = []
        for seed in seeds:
            path = runs_dir / f"{method}_seed{seed}" / "record.json"
            if path.exists():
                runs.append(json.loads(path.read_text()))
        if not runs:
            continue
        n = min(len(r["returns"]) // WINDOW for r in runs)
        if n == 0:
            continue
        windows = np.array([np.asarray(r["returns"][: n * WINDOW]).reshape(n, WINDOW).mean(1) for r in runs])
        x = (np.arange(n) + 1) * WINDOW
        mean, std = windows.mean(0), windows.std(0)
        ax.plot(x, mean, label=METHODS[method])
        ax.fill_between(x, mean - std, mean + std, alpha=0.2)
        finals = [np.mean(r["returns"][-WINDOW:]) for r in runs]
        held = [held_out_returns(method, runs_dir / f"{method}_seed{r['seed']}", r, eval_episodes) for r in runs]
        curves[method] = {"episodes": x.tolist(), "mean": mean.tolist(), "std": std.tolist(), "finals": finals}
        curves[method]["held_out"] = held
        hours = np.mean([r["train_seconds"] for r in runs]) / 3600
        stochastic, deterministic = ([h[mode] for h in held] for mode in ("stochastic", "deterministic"))
        lines.append(
            f"| {METHODS[method]} | {np.mean(finals):.2f} ± {np.std(finals):.2f} | {np.mean(stochastic):.2f} ± "
            f"{np.std(stochastic):.2f} | {np.mean(deterministic):.2f} ± {np.std(deterministic):.2f} | "
            f"{min(len(r['returns']) for r in runs)} | {len(runs)} | {hours:.2f} |"
        )
    ax.set(xlabel="training episodes", ylabel=f"mean return ({WINDOW}-episode windows)", title=ENV_ID)
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / f"{name}_curves.png", dpi=100)
    plt.close(fig)
    (RESULTS / f"{name}_curves.json").write_text(json.dumps(curves, indent=1))
    table = "\n".join(lines) + "\n"
    (RESULTS / f"{name}_table.md").write_text(table)
    print(table)
    return curves


def plot_particles(
    seed: int, runs_dir: Path, episode_seed: int = 10_000_000, n_episodes: int = 50, name: str = "reacher"
) -> Path:
    """The belief over the target (state dimensions 6, 7) at several steps of one held-out episode, top-down, and its
    error and spread per time step over ``n_episodes`` held-out episodes (also written to reacher_particles.json)."""
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_dualsmc import DualSMC

    model = DualSMC.load(runs_dir / f"dualsmc_seed{seed}" / "model.zip", buffer_size=1)
    env = gym.make(ENV_ID, render_mode="rgb_array")
    obs, info = env.reset(seed=episode_seed)
    state, start, frames = None, np.ones(1, dtype=bool), []
    model.record_plans = True
    for t in range(EPISODE_STEPS):
        action, state = model.predict(obs, state=state, episode_start=start)
        start[:] = False
        summary = model.last_summary
        particles, weights = summary.particles[0].cpu().numpy(), summary.log_weights[0].exp().cpu().numpy()
        if t in (0, 5, 15, 30, 49):
            env.unwrapped.set_render_particles(particles, weights)
            spread = float(np.sqrt((weights[:, None] * (particles[:, 6:8] - summary.mean[0, 6:8].numpy()) ** 2).sum()))
            error = float(np.linalg.norm(summary.mean[0, 6:8].numpy() - info["state"][6:8]))
            frames.append((t, env.render(), spread, error))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    over_time = target_belief_over_time(model, n_episodes)
    (RESULTS / f"{name}_particles.json").write_text(json.dumps(over_time, indent=1))
    fig, axes = plt.subplots(1, len(frames) + 1, figsize=(3 * (len(frames) + 1), 3.3))
    for ax, (t, image, spread, error) in zip(axes, frames, strict=False):
        ax.imshow(image)
        ax.set(title=f"t = {t}: spread {spread:.3f}, error {error:.3f}", xticks=[], yticks=[])
    ax = axes[-1]
    ax.plot(over_time["error"], label="‖belief mean − target‖")
    ax.plot(over_time["spread"], label="belief spread")
    ax.set(xlabel="time step", ylabel="m", title=f"target belief, {n_episodes} held-out episodes")
    ax.legend(fontsize=7)
    fig.suptitle("DualSMC on ModifiedReacher-v0: belief particles over the hidden target (purple)")
    fig.tight_layout()
    path = RESULTS / f"{name}_particles.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def target_belief_over_time(model: Any, n_episodes: int, seed_offset: int = 10_000_000) -> dict[str, Any]:
    """
    The belief over the target (state dimensions 6, 7) along held-out episodes: per time step, the mean over episodes
    of the distance between the belief mean and the true target, of the belief's weighted spread around its mean, and
    of the effective sample size 1 / Σ w² of its K weights (K: every particle counts; 1: one particle holds the belief).
    """
    import gymnasium as gym

    env = gym.make(ENV_ID)
    errors, spreads = np.full((n_episodes, EPISODE_STEPS), np.nan), np.full((n_episodes, EPISODE_STEPS), np.nan)
    ess = np.full((n_episodes, EPISODE_STEPS), np.nan)
    model.record_plans = True  # keeps the weighted belief of each predict in last_summary
    for episode in range(n_episodes):
        obs, info = env.reset(seed=seed_offset + episode)
        state, start = None, np.ones(1, dtype=bool)
        for t in range(EPISODE_STEPS):
            action, state = model.predict(obs, state=state, episode_start=start)
            start[:] = False
            summary = model.last_summary
            particles, weights = summary.particles[0, :, 6:8].numpy(), summary.log_weights[0].exp().numpy()
            mean = summary.mean[0, 6:8].numpy()
            errors[episode, t] = np.linalg.norm(mean - info["state"][6:8])
            spreads[episode, t] = np.sqrt((weights[:, None] * (particles - mean) ** 2).sum())
            ess[episode, t] = float(summary.ess[0])
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    env.close()
    return {
        "episodes": n_episodes,
        "error": np.nanmean(errors, 0).tolist(),
        "spread": np.nanmean(spreads, 0).tolist(),
        "ess": np.nanmean(ess, 0).tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--episodes", type=int, default=5000, help="training episodes (the paper: 5,000)")
    parser.add_argument("--chunk-episodes", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--runs-dir", default="runs/reacher")
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--eval-episodes", type=int, default=100, help="held-out episodes for each final model")
    parser.add_argument("--plot-particles", action="store_true")
    parser.add_argument(
        "--results-name",
        default="reacher",
        help="prefix of the files written to benchmarks/results/ (NAME_curves.png/json, NAME_table.md, NAME_particles.*)",
    )
    parser.add_argument(
        "--kwargs",
        type=json.loads,
        default=None,
        help="JSON of constructor keys over the zoo entry for new runs (policy_kwargs merged), kept in record.json",
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    import dualsmc_envs  # noqa: F401  (registers the domain)

    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.plot_particles:
        print(plot_particles(args.seeds[0], Path(args.runs_dir), n_episodes=args.eval_episodes, name=args.results_name))
        return
    if not args.report_only:
        for seed in args.seeds:
            for method in args.methods:
                train(method, seed, args)
    report(args.methods, args.seeds, Path(args.runs_dir), args.eval_episodes, args.results_name)


if __name__ == "__main__":
    main()
