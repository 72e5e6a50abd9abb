"""Shared by the benchmark scripts: print a result table and merge it into a JSON file under a label, load a result,
plot a learning curve; the speed benchmarks' model at the paper's floor-positioning sizes."""

import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

#: Exit status of a training script whose run folder another process is training (EX_TEMPFAIL).
RUN_LOCKED_EXIT = 75

#: The paper's floor-positioning sizes (K, N, M, H and the batch) at which the speed targets are stated.
PAPER_FLOOR_SIZES = {"n_particles": 100, "n_trajectories": 30, "top_m": 3, "planning_horizon": 10, "batch_size": 64}


#: Where the benchmark scripts write their results.
RESULTS_DIR = Path(__file__).resolve().parent / "results"


def load_result(path: str | Path) -> dict[str, Any]:
    """A result JSON file: ``path`` as given, or, if no such file exists, under :data:`RESULTS_DIR`."""
    p = Path(path)
    if not p.exists():
        p = RESULTS_DIR / p
    return json.loads(p.read_text())


def load_run(run_dir: str | Path, with_buffer: bool = False) -> Any:
    """
    The DualSMC model of a ``floor_positioning.py``-style run folder on the CPU: its checkpoint ``model.zip`` with the
    replay buffer ``replay_buffer.pkl`` it was saved with (``with_buffer``), or with a one-slot buffer.

    :raises FileNotFoundError: naming the missing file, where the folder lacks the checkpoint or (``with_buffer``) the
        buffer
    """
    from sb3_dualsmc import DualSMC

    run_dir = Path(run_dir)
    for name in ("model.zip", "replay_buffer.pkl") if with_buffer else ("model.zip",):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir / name} not found: expected a run folder (model.zip, replay_buffer.pkl)")
    if not with_buffer:
        return DualSMC.load(run_dir / "model.zip", buffer_size=1, device="cpu")
    model = DualSMC.load(run_dir / "model.zip", device="cpu")
    model.load_replay_buffer(run_dir / "replay_buffer.pkl")
    return model


def paper_sizes_model(n_envs: int, seed: int, kwargs: dict[str, Any], device: str = "cpu") -> Any:
    """
    DualSMC on FloorPositioning-v0 at :data:`PAPER_FLOOR_SIZES` with ``n_envs`` envs acted for in one batch and one
    gradient update per env step, its buffer filled by 1,000 steps of random actions (no update yet).
    """
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_dualsmc import DualSMC

    env = make_vec_env("FloorPositioning-v0", n_envs=n_envs, seed=seed)
    model = DualSMC(
        "MlpPolicy", env, learning_starts=1000, gradient_steps=-1, seed=seed, device=device, **PAPER_FLOOR_SIZES, **kwargs
    )
    model.learn(1000)  # fill the buffer (random actions, no updates) and set up the logger
    return model


def timed(fn: Any, repeats: int, warmup: int = 2) -> float:
    """Median milliseconds of ``fn()`` over ``repeats`` calls, after ``warmup`` calls that are not timed."""
    import statistics
    import time

    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


#: The logger key under which ``update_process``'s actor records its mean wait for the learner per update (ms).
WAIT_KEY = "time/learner_wait_ms"


def wait_total(logger: Any) -> tuple[float, int]:
    """The summed actor waits (ms) and their count that ``logger`` holds (``record_mean`` keeps the mean and count)."""
    count = logger.name_to_count.get(WAIT_KEY, 0)
    return logger.name_to_value.get(WAIT_KEY, 0.0) * count, count


def mean_wait_ms(since: tuple[float, int], until: tuple[float, int]) -> float | None:
    """The actor's mean wait per update (ms) between two :func:`wait_total` readings (None: no update between)."""
    (skipped, skipped_count), (total, count) = since, until
    return (total - skipped) / (count - skipped_count) if count > skipped_count else None


class StepClock(BaseCallback):
    """Records when the ``skip``-th env step of a ``learn`` call ends (``learn`` counts one step per vector step) as
    ``at``, with the actor's waits for the learner logged until then as ``waits``; and, given ``until``, when the
    ``until``-th ends as ``end``, with the waits logged until then as ``end_waits`` (so that what ``learn`` does after
    its last step, e.g. stopping ``update_process``'s learner, is left out). ``clock``: seconds (a test's fake)."""

    def __init__(self, skip: int, until: int | None = None, clock: Callable[[], float] = time.perf_counter) -> None:
        super().__init__()
        self.skip, self.until, self.clock = skip, until, clock
        self.at: float | None = None
        self.end: float | None = None
        self.waits, self.end_waits = (0.0, 0), (0.0, 0)

    def _on_step(self) -> bool:
        if self.n_calls == self.skip:
            self.at = self.clock()
            self.waits = wait_total(self.model.logger)
        if self.n_calls == self.until:
            self.end = self.clock()
            self.end_waits = wait_total(self.model.logger)
        return True


def timed_learn(
    model: Any,
    warmup_steps: int,
    steps: int,
    clock: Callable[[], float] = time.perf_counter,
    callback: BaseCallback | None = None,
) -> tuple[float, float | None]:
    """
    Env steps per second of one ``learn`` call of ``warmup_steps + steps`` env steps, timed from the end of its
    ``warmup_steps``-th to the end of its last (so that what a call pays once is left out: a compiled planner's
    compile, ``update_process``'s learner start and its compiles, and the learner's stop after the last step), and
    with ``update_process`` the actor's mean wait for the learner per update over the timed steps (ms; None without
    it). ``clock``: seconds (a test's fake); ``callback``: another callback of the call, run before the clock's at
    each step.
    """
    n_envs = model.n_envs
    skip, timed_steps = warmup_steps // n_envs, max(1, steps // n_envs)  # vector steps
    stopwatch = StepClock(skip, until=skip + timed_steps, clock=clock)
    start = clock()
    callbacks = stopwatch if callback is None else CallbackList([callback, stopwatch])
    model.learn((skip + timed_steps) * n_envs, reset_num_timesteps=False, callback=callbacks, log_interval=10**9)
    begin = stopwatch.at if skip else start
    assert stopwatch.end is not None and begin is not None
    return timed_steps * n_envs / (stopwatch.end - begin), mean_wait_ms(stopwatch.waits, stopwatch.end_waits)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else ``platform``)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        info = ""
    names = [line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")]
    return names[0] if names else platform.processor() or platform.machine()


def machine(library: str = "torch") -> str:
    """The machine in one line: CPU model (and AMX when present), cores, and the version of ``library``."""
    import importlib

    from sb3_dualsmc.dualsmc.dualsmc import cpu_has_amx_bf16

    version = importlib.import_module(library).__version__
    return f"{cpu_model()}{' (AMX)' if cpu_has_amx_bf16() else ''}, {os.cpu_count()} cores, {library} {version}"


def run_stamp(seed: int) -> dict[str, Any]:
    """
    What a speed figure was measured on: the machine, torch's intra-op threads, the seed, the date and time, and the
    code (package version, git commit and whether tracked files had changes; since session 26).
    """
    import torch as th

    from sb3_dualsmc.version import code_version

    stamp = {"machine": machine(), "threads": th.get_num_threads(), "seed": seed, "date": time.strftime("%Y-%m-%d %H:%M")}
    return {**stamp, "code": code_version()}


def alternate_settings(
    model: Any,
    attribute: str,
    values: list[Any],
    rounds: int,
    measure: Callable[[Any], float],
    unit: str,
    warm_up: Callable[[], None] | None = None,
) -> dict[str, list[float]]:
    """
    One model's figure under each setting of one attribute, the settings alternating (this machine drifts by tens of
    percent within minutes, so settings measured one after the other are not comparable): ``rounds`` times, for each
    of ``values``, set ``model.<attribute>`` and call ``measure(value)``, after ``warm_up()`` once under each setting
    (untimed). Every round's figure by value (as JSON), printed in ``unit`` as it comes. A missing attribute stops the
    script with its name.
    """
    if not hasattr(model, attribute):
        raise SystemExit(f"DualSMC has no attribute {attribute!r}")
    for value in values if warm_up is not None else []:
        setattr(model, attribute, value)
        warm_up()
    figures: dict[str, list[float]] = {json.dumps(v): [] for v in values}
    for _ in range(rounds):
        for value in values:
            setattr(model, attribute, value)
            figures[json.dumps(value)].append(measure(value))
            print(f"{attribute}={json.dumps(value)}: {figures[json.dumps(value)][-1]} {unit}", flush=True)
    return figures


def write_labelled(results: dict[str, Any], label: str, out: str | Path, width: int = 20) -> None:
    """
    Print ``results`` one ``key: value`` per line and store them as ``data[label]`` in the JSON file ``out`` (other
    labels kept, so that a file holds the baseline beside later versions).
    """
    for key, value in results.items():
        print(f"{key:>{width}}: {value:.2f}" if isinstance(value, float) else f"{key:>{width}}: {value}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(out.read_text()) if out.exists() else {}
    data[label] = results
    out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"written to {out} under {label!r}")


def plot_curve(curve: list[dict[str, Any]], path: Path, title: str) -> None:
    """
    A learning curve (``floor_positioning.py``, ``baselines_floor.py``): curve success against env steps and training
    wall-clock, and the successful episodes' mean steps, with the filter RMSE beside them where the points have one.
    """
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [p["env_steps"] for p in curve]
    success = [100 * p["success_rate"] for p in curve]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    axes[0].plot(steps, success, marker="o")
    axes[0].set(xlabel="env steps", ylabel="validation success (%)", ylim=(0, 100))
    axes[1].plot([p["train_seconds"] / 3600 for p in curve], success, marker="o")
    axes[1].set(xlabel="training wall-clock (h)", ylabel="validation success (%)", ylim=(0, 100))
    axes[2].plot(steps, [p["mean_steps"] for p in curve], marker="o", label="steps (successes)")
    axes[2].set(xlabel="env steps", ylabel="mean steps of successful episodes")
    rmse = [p.get("mean_rmse") for p in curve]
    if any(v is not None and math.isfinite(v) for v in rmse):  # agents with a belief (DualSMC)
        rmse_axis = axes[2].twinx()
        rmse_axis.plot(steps, rmse, marker="x", color="tab:orange", label="filter RMSE")
        rmse_axis.set(ylabel="filter RMSE (belief mean vs true state)", ylim=(0, None))
        axes[2].legend(loc="upper left")
        rmse_axis.legend(loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_per_step(curves: dict[str, list[float]], ylabel: str, title: str, path: Path) -> None:
    """One line per named curve against the time step, saved as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, values in curves.items():
        ax.plot(values, label=name)
    ax.set(xlabel="time step", ylabel=ylabel, title=title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


#: The open lock files of :func:`lock_run_dir`: a lock lives as long as its file stays open, i.e. the process's life.
_HELD_LOCKS: list[Any] = []


def lock_run_dir(run_dir: Path) -> None:
    """
    Make ``run_dir`` and hold an exclusive lock on it for the rest of the process's life: two processes that resumed
    the same run would overwrite each other's checkpoints. The lock is ``flock`` on ``run_dir/lock``, released by the
    system when its holder exits, also when it is killed. Exits with :data:`RUN_LOCKED_EXIT` and a message naming the
    holder's pid if another process holds it.
    """
    import fcntl
    import sys

    Path(run_dir).mkdir(parents=True, exist_ok=True)
    handle = open(Path(run_dir) / "lock", "a+")  # noqa: SIM115  (kept open in _HELD_LOCKS)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "unknown"
        print(f"{run_dir} is being trained by another process (pid {holder}); not starting a second one", file=sys.stderr)
        sys.exit(RUN_LOCKED_EXIT)
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    _HELD_LOCKS.append(handle)


def part_seed(seed: int, resumes: int) -> int:
    """
    The seed of a run's part after ``resumes`` resumptions: ``seed`` itself for the first part, then a number mixed
    from (seed, resumes). Until session 26 it was ``seed + resumes``, so seed 0's first resumed part replayed seed 1's
    first episodes and draws, and runs of neighbouring seeds were not independent. Below 2**31, so that
    ``make_vec_env``'s ``seed + rank`` stays a valid numpy seed.
    """
    if resumes == 0:
        return seed
    return int(np.random.SeedSequence([seed, resumes]).generate_state(1)[0] >> 1)


def load_for_resume(algo_class: Any, path: str | Path, env: Any, seed: int) -> Any:
    """
    Load a checkpoint to continue training on ``env``, reseeded with this part's ``seed``. SB3's ``load`` calls
    ``_setup_model``, which reseeds python, numpy, torch, the action space and the env with the seed saved in the
    checkpoint: without reseeding, every resumed part would replay the first part's episodes and random draws.
    """
    model = algo_class.load(path, env=env)
    model.set_random_seed(seed)
    return model


def save_together(writers: list[tuple[Any, str | Path]]) -> None:
    """
    Write a checkpoint's files to temporary names first, then rename each onto its path: a run killed while writing
    keeps its previous complete set, and the renames leave microseconds, not seconds, between the files.

    :param writers: (what, path) pairs: ``what`` is a function that saves to the path it is given (``model.save``,
        ``model.save_replay_buffer``) or the text of the file
    """
    staged = []
    for what, path in writers:
        path = Path(path)
        tmp = path.with_name(f".tmp.{path.name}")  # same suffix, so SB3 appends none
        if isinstance(what, str):
            tmp.write_text(what)
        else:
            what(tmp)
        staged.append((tmp, path))
    for tmp, path in staged:
        os.replace(tmp, path)


def save_checkpoint(
    model: Any, model_path: str | Path, buffer_path: str | Path, record_text: str, record_path: str | Path
) -> None:
    """A training run's checkpoint, written together (:func:`save_together`): the replay buffer (if the model has one),
    the model, and the run's record (its curve, wall-clock and counters) as text."""
    writers: list[tuple[Any, str | Path]] = [(model.save, model_path), (record_text, record_path)]
    if getattr(model, "replay_buffer", None) is not None:
        writers.insert(0, (model.save_replay_buffer, buffer_path))
    save_together(writers)
