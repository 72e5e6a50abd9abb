"""
Speed of DualSMC at the paper's floor-positioning sizes (K = 100, N = 30, M = 3, H = 10, batch 64).

    python benchmarks/speed.py [--label NAME] [--learn-steps 600] [--learn-warmup 50] [--long-steps 0] [--n-envs 1]
        [--threads 0] [--kwargs JSON] [--out benchmarks/results/speed.json]

Measures one acting step (``predict``: filter update + planner + resampling + transition), the same step with
``deterministic=True`` (each env's noise from its own generator, since session 26), the planner alone, one gradient
update of all networks, env steps per second of ``learn`` (one update per step), and the peak resident memory.
``--long-steps N`` also runs ``learn`` for N steps and records the resident memory every N/10 steps (it should stay
flat): since session 35 in one ``learn`` call (before, ten), and with ``update_process`` the learner process's too
(``learner_rss_mb_trace``), which then runs throughout. ``--n-envs E`` acts for E environments in one batched
``predict`` (the planner's (E, N, M) batch) and learns with one gradient update per environment step
(``gradient_steps=-1``), so the update-to-data ratio is the paper's; acting is then also reported per environment
step. Results are printed and merged into the JSON file under ``--label`` (the first working version's figures are
kept there under "baseline"). ``learn`` is timed after ``--learn-warmup`` untimed steps (since session 15; before,
from its first step), so that one-time costs such as ``compile_planner``'s compilation, which recompiles once when
``learn`` changes the intra-op thread count, are not counted in the steady rate; since session 35 the warm-up steps
are the first steps of the same ``learn`` call, timed from the end of the last of them, because each ``learn`` with
``update_process`` starts (and compiles) a new learner. With ``update_process`` the gradient update is timed in this
process (the learner's own work, one update back to back, at the learner's intra-op threads: half of ``--threads``),
with ``update_process="filter"`` also each half of it (``learner_filter_update_ms``: the learner's Z and P losses
and step; ``actor_rl_update_ms``: the acting process's T, Q, π and α losses, step and target average, since session
40), and ``learner_wait_ms`` is the actor's mean wait for the learner per update over the timed ``learn`` steps (near 0:
acting bounds the split; near the update's own time: the learner does).
"""

import argparse
import json
import os
import resource
from pathlib import Path

import torch as th

# benchmarks/_results.py (the script's folder is on sys.path)
from _results import paper_sizes_model, run_stamp, timed, timed_learn, write_labelled
from stable_baselines3.common.callbacks import BaseCallback


def rss_mb(pid: int | str = "self") -> float:
    """Resident memory of a process (this one by default), MB."""
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class MemoryTrace(BaseCallback):
    """Every ``every`` env steps of one ``learn`` call: this process's resident memory (MB), and with
    ``update_process`` the learner process's."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every
        self.actor: list[float] = []
        self.learner: list[float] = []

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            self.actor.append(round(rss_mb(), 1))
            learner = getattr(self.model, "_learner", None)
            process = getattr(learner, "process", None)  # (None before the first update, or with an inline learner)
            if process is not None and process.poll() is None:
                self.learner.append(round(rss_mb(process.pid), 1))
        return True


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--label", default="current")
    parser.add_argument("--learn-steps", type=int, default=600)
    parser.add_argument("--long-steps", type=int, default=0)
    parser.add_argument(
        "--learn-warmup", type=int, default=50, help="learn steps run before the timed ones (a compile_planner compiles there)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "speed.json"))
    parser.add_argument("--kwargs", default="{}", help="extra DualSMC arguments as JSON (speed levers)")
    parser.add_argument("--n-envs", type=int, default=1, help="environments acted for in one batch")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)

    model = paper_sizes_model(args.n_envs, args.seed, json.loads(args.kwargs), args.device)
    env = model.get_env()
    obs = env.reset()
    state = model.predict(obs)[1]

    def act() -> None:
        nonlocal state
        _, state = model.predict(obs, state=state)

    def act_deterministic() -> None:  # each env from its own seeded generator (DualSMC.predict)
        nonlocal state
        _, state = model.predict(obs, state=state, deterministic=True)

    summary = model._summary
    results = {
        "n_envs": args.n_envs,
        "acting_ms": timed(act, 200),
        "deterministic_acting_ms": timed(act_deterministic, 200),
        "planner_ms": timed(lambda: model._plan(summary, False), 200),
    }
    # (train() outside learn() updates in this process; with update_process, on the learner's share of the threads)
    threads = th.get_num_threads()
    if model.update_process:
        th.set_num_threads(max(1, threads // 2))
    results["update_ms"] = timed(lambda: model.train(1, 64), 50)
    if model.update_process == "filter":  # each half of the split update, each at its process's share of the threads
        buffer = model.replay_buffer
        results["learner_filter_update_ms"] = timed(lambda: model._train_filter([buffer.sample_indices(64)]), 50)
        results["actor_rl_update_ms"] = timed(lambda: model._train_rl([buffer.sample_indices(64)]), 50)
    th.set_num_threads(threads)
    results["acting_ms_per_env_step"] = results["acting_ms"] / args.n_envs
    results["deterministic_acting_ms_per_env_step"] = results["deterministic_acting_ms"] / args.n_envs
    model.learning_starts = 0
    results["learn_steps_per_s"], wait = timed_learn(model, args.learn_warmup, args.learn_steps)
    if wait is not None:
        results["learner_wait_ms"] = wait
    results["learn_warmup_steps"] = args.learn_warmup
    if args.long_steps:  # one learn call, as a user's run (with update_process: one learner throughout)
        trace = MemoryTrace(max(args.long_steps // model.n_envs // 10, 1))
        model.learn(args.long_steps, reset_num_timesteps=False, callback=trace)
        results["rss_mb_trace"] = trace.actor
        if trace.learner:
            results["learner_rss_mb_trace"] = trace.learner
    results["peak_rss_mb"] = peak_rss_mb()
    results.update(run_stamp(args.seed))
    results["kwargs"] = json.loads(args.kwargs)
    write_labelled(results, args.label, args.out)


if __name__ == "__main__":
    main()
