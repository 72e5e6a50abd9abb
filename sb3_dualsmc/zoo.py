"""
The glue between sb3_dualsmc and the RL Zoo (``rl_zoo3``): DualSMC runs as one more algorithm of the zoo.

The zoo has no plugin mechanism, so :func:`register` puts :class:`~sb3_dualsmc.DualSMC` into the zoo's own tables
(``rl_zoo3.utils.ALGOS``, the dict that ``rl_zoo3.train``, ``rl_zoo3.exp_manager`` and ``rl_zoo3.enjoy`` read,
and the hyperparameter sampler/converter tables of ``rl_zoo3.hyperparams_opt``). The commands of
``python -m sb3_dualsmc`` then call the zoo's own ``train()`` and ``enjoy()`` with three additions, made by
:class:`ZooExperimentManager` (a subclass of the zoo's ``ExperimentManager``):

- the evaluation callback that ``--eval-freq`` adds is :class:`SuccessEvalCallback`: ``best_model.zip`` is the best
  by success rate (ties: higher mean reward, then shorter episodes), and ``eval/success_steps`` is logged;
- on the POMDP domains the training ``Monitor`` records ``is_success`` in ``monitor.csv``.

Importing this module imports nothing of rl_zoo3 (which patches ``gymnasium.wrappers.TimeLimit`` on import):
:func:`register` does.
"""

import argparse
import contextlib
import difflib
import json
import math
import os
import sys
import time
import types
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_dualsmc.version import code_version

#: The algorithm's name in the zoo's tables (``--algo dualsmc``).
ALGO = "dualsmc"
#: The package's RL-Zoo hyperparameter files (``zoo_configs/<algo>.yml``).
CONFIG_DIR = Path(__file__).resolve().parent / "zoo_configs"
#: The agents shipped with the package, in the zoo's layout (``<algo>/<env>_<exp id>/<env>.zip``, like
#: rl-baselines3-zoo's rl-trained-agents): ``enjoy`` and ``evaluate`` use them when ``logs/`` has no run of the env.
TRAINED_AGENTS_DIR = Path(__file__).resolve().parent / "trained_agents"
#: Keys of a zoo hyperparameter entry that the zoo consumes itself; every other key goes to the constructor.
ZOO_KEYS = frozenset(
    {
        "n_timesteps",
        "n_envs",
        "normalize",
        "env_wrapper",
        "vec_env_wrapper",
        "frame_stack",
        "callback",
        "env_kwargs",
        "monitor_kwargs",
        "noise_type",
        "noise_std",
    }
)
#: Messages of the zoo's user errors: shown as one ``error:`` line, not a traceback.
ZOO_USER_ERRORS = (
    "not found in gym registry",
    "Hyperparameters not found for",
    "folder was not found",
    "No model found for",
    "No checkpoint found for",
    "The trained_agent must be",
    "The held-out protocol runs raw environments",
)

#: DualSMC's search space for ``train -optimize`` (a parameter fixed with ``-params`` is not searched).
SEARCH_SPACE: dict[str, list[Any]] = {
    "n_particles": [32, 64, 100, 200],  # K
    "n_trajectories": [10, 20, 30, 50],  # N
    "planning_horizon": [1, 3, 5, 10],  # H
    "top_m": [1, 3, 5],  # M
    "proposer_fraction": [0.0, 0.1, 0.2, 0.3, 0.5],  # (K - K') / K, the proposer's share at a resampling
    "resample_every": [1, 2, 4, 8],
    "planner_resample_every": [1, 2, 3],
    "batch_size": [32, 64, 128],
}
#: Log-uniform range of the learning rate (one Adam learning rate for all five networks).
LEARNING_RATE_RANGE = (1e-4, 3e-3)

#: Keys the user fixed with ``-params`` in the running search (set by :meth:`ZooExperimentManager.objective`).
_fixed_in_search: frozenset[str] = frozenset()


# --- the zoo's tables ---------------------------------------------------------------------------------------------
def register() -> dict[str, type]:
    """
    Add DualSMC to the zoo: ``rl_zoo3.utils.ALGOS["dualsmc"]``, and its sampler and converter to
    ``rl_zoo3.hyperparams_opt``. Importing ``sb3_dualsmc`` registers the POMDP domains with Gymnasium.

    :return: the zoo's algorithm table (the very dict object the zoo uses)
    """
    import rl_zoo3  # noqa: F401  (patches gymnasium's TimeLimit, as with any zoo run)
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.utils import ALGOS

    from sb3_dualsmc import DualSMC

    ALGOS[ALGO] = DualSMC
    hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO] = sample_dualsmc_params
    hyperparams_opt.HYPERPARAMS_CONVERTER[ALGO] = convert_dualsmc_params
    return ALGOS


def pomdp_env_ids() -> list[str]:
    """The Gymnasium ids of the domains that ``import dualsmc_envs`` registers (``dualsmc_envs.DOMAINS``)."""
    import dualsmc_envs

    return sorted(dualsmc_envs.DOMAINS)


def is_pomdp_domain(env_id: str) -> bool:
    spec = gym.registry.get(env_id)
    return spec is not None and str(spec.entry_point).startswith("dualsmc_envs")


def default_config(algo: str, env_id: str) -> str | None:
    """
    The package's hyperparameter file for ``algo``: always for DualSMC, for the zoo's algorithms only when the file
    has an entry for ``env_id`` (so that ``--algo sac --env Pendulum-v1`` keeps the zoo's own file).
    """
    path = CONFIG_DIR / f"{algo}.yml"
    if not path.is_file():
        return None
    if algo == ALGO:
        return str(path)
    with open(path) as f:
        entries = yaml.safe_load(f) or {}
    return str(path) if env_id in entries else None


def check_env_id(env_id: str) -> None:
    """Raise the zoo's message (``rl_zoo3.train``'s) for an id that Gymnasium does not know."""
    registered = set(gym.registry.keys())
    if env_id not in registered:
        try:
            closest_match = difflib.get_close_matches(env_id, registered, n=1)[0]
        except IndexError:
            closest_match = "'no close match found...'"
        raise ValueError(f"{env_id} not found in gym registry, you maybe meant {closest_match}?")


# --- hyperparameter search ----------------------------------------------------------------------------------------
def sample_dualsmc_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler of DualSMC's own parameters: K, N, H, M, the proposer share, both resampling schedules, the batch
    size and the learning rate (:data:`SEARCH_SPACE`). Parameters fixed on the command line (``-params key:value``)
    are not searched, so that, e.g., the network sizes or K can be held at a chosen value.
    """
    params: dict[str, Any] = {}
    for name, choices in SEARCH_SPACE.items():
        if name not in _fixed_in_search:
            params[name] = trial.suggest_categorical(name, choices)
    if "learning_rate" not in _fixed_in_search:
        params["learning_rate"] = trial.suggest_float("learning_rate", *LEARNING_RATE_RANGE, log=True)
    return params


def convert_dualsmc_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """The sampled names are the constructor's (used by ``train --storage ... --study-name ... --trial-id``)."""
    return dict(sampled_params)


# --- callbacks ------------------------------------------------------------------------------------------------------
class SuccessEvalCallback(EvalCallback):
    """
    The zoo's ``EvalCallback`` with DualSMC's notion of the best model: the highest success rate
    (``info["is_success"]`` at the end of the evaluation episodes); ties go to the higher mean reward (on
    FloorPositioning-v0, fewer −100 false targets), then to the shorter mean episode. Environments without
    ``is_success`` fall back to the mean reward, as SB3's callback. Besides SB3's ``eval/mean_reward``,
    ``eval/mean_ep_length`` and ``eval/success_rate`` it logs ``eval/success_steps``, the mean length of the
    successful episodes (the paper's "steps").

    Evaluation runs through SB3's ``evaluate_policy``, which hands the belief (``state``) and ``episode_start`` to
    ``predict``, so DualSMC filters across the evaluation episode and restarts its belief at every new one.
    ``best_mean_reward`` is the mean reward of the saved best model.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.best_score: tuple[float, ...] | None = None
        self.best_success_rate: float | None = None
        self.last_success_rate: float | None = None
        self._lengths: list[int] = []
        self._success_lengths: list[int] = []

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        if locals_["done"]:
            length = int(locals_["current_lengths"][locals_["i"]])
            self._lengths.append(length)
            if locals_["info"].get("is_success"):
                self._success_lengths.append(length)
                # recorded before the evaluation's logger dump; the last record (all successes so far) wins
                self.logger.record("eval/success_steps", float(np.mean(self._success_lengths)))

    def _on_step(self) -> bool:
        if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return True
        self._lengths, self._success_lengths = [], []
        # Let SB3 evaluate, log and dump, but keep it from picking the best model by reward or running the
        # after-evaluation callback before the best model is known.
        kept = (self.best_model_save_path, self.callback_on_new_best, self.callback, self.best_mean_reward)
        self.best_model_save_path, self.callback_on_new_best, self.callback = None, None, None
        self.best_mean_reward = math.inf
        try:
            continue_training = super()._on_step()
        finally:
            self.best_model_save_path, self.callback_on_new_best, self.callback, self.best_mean_reward = kept

        success = float(np.mean(self._is_success_buffer)) if self._is_success_buffer else None
        self.last_success_rate = success
        mean_length = float(np.mean(self._lengths)) if self._lengths else math.inf
        score = (success if success is not None else 0.0, self.last_mean_reward, -mean_length)
        if self.best_score is None or score > self.best_score:
            if self.verbose >= 1:
                print("New best success rate!" if success is not None else "New best mean reward!")
            if self.best_model_save_path is not None:
                self.model.save(os.path.join(self.best_model_save_path, "best_model"))
            self.best_score, self.best_success_rate = score, success
            self.best_mean_reward = float(self.last_mean_reward)
            if self.callback_on_new_best is not None:
                continue_training = self.callback_on_new_best.on_step() and continue_training
        if self.callback is not None:
            continue_training = continue_training and self._on_event()
        return continue_training


# --- the zoo's experiment manager, with our callbacks ---------------------------------------------------------------
_experiment_manager_class: type | None = None


def experiment_manager_class() -> type:
    """:class:`ZooExperimentManager`, built on first use (it subclasses rl_zoo3's ``ExperimentManager``)."""
    global _experiment_manager_class
    if _experiment_manager_class is not None:
        return _experiment_manager_class
    from rl_zoo3 import exp_manager

    class ZooExperimentManager(exp_manager.ExperimentManager):
        """rl_zoo3's ``ExperimentManager`` with :class:`SuccessEvalCallback` and DualSMC's diagnostics."""

        #: the last instance (``train`` reads its ``save_path``)
        last: ClassVar[Any] = None

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            ZooExperimentManager.last = self

        def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
            if is_pomdp_domain(self.env_name.gym_id) and len(self.monitor_kwargs) == 0:
                self.monitor_kwargs = {"info_keywords": ("is_success",)}
            return super().create_envs(n_envs, eval_env=eval_env, no_log=no_log)

        def create_callbacks(self) -> None:
            with _patched(exp_manager, "EvalCallback", SuccessEvalCallback):
                super().create_callbacks()

        def objective(self, trial: Any) -> float:
            global _fixed_in_search
            _fixed_in_search = frozenset(self.custom_hyperparams or {})
            return super().objective(trial)

    _experiment_manager_class = ZooExperimentManager
    return ZooExperimentManager


# --- loading for inference --------------------------------------------------------------------------------------------
def load_for_inference(algo_class: type, path: str, device: str = "auto", **kwargs: Any) -> Any:
    """
    Load a trained model to act with: off-policy models get a one-transition replay buffer (``buffer_size=1`` is set
    before ``_setup_model`` allocates it), and learning rates are replaced by 0 as the zoo's ``enjoy`` does.
    """
    if issubclass(algo_class, OffPolicyAlgorithm):
        kwargs.setdefault("buffer_size", 1)
    custom_objects = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0}
    custom_objects.update(kwargs.pop("custom_objects", None) or {})
    return algo_class.load(path, device=device, custom_objects=custom_objects, **kwargs)


def _inference_class(algo_class: type) -> type:
    """A stand-in for the zoo's ``ALGOS[algo]`` whose ``load`` keeps the replay buffer tiny."""

    def load(cls: type, path: Any, *args: Any, **kwargs: Any) -> Any:
        if issubclass(algo_class, OffPolicyAlgorithm):
            kwargs.setdefault("buffer_size", 1)
        return algo_class.load(path, *args, **kwargs)

    return type(algo_class.__name__, (algo_class,), {"load": classmethod(load), "__module__": algo_class.__module__})


# --- enjoy's rendering of rgb_array-only domains ------------------------------------------------------------------------
_last_belief: dict[str, Any] = {}


def _recording_predict(model: Any) -> None:
    """Keep the latest belief that ``predict`` returns, so that the renderer can draw the particles."""
    predict = model.predict

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        action, state = predict(*args, **kwargs)
        _last_belief["state"] = state
        return action, state

    model.predict = wrapped


def _matplotlib_vec_render(venv: Any, env_id: str) -> Any:
    """Wrap a VecEnv of ``rgb_array`` environments so that ``render("human")`` shows the frames with matplotlib."""
    from stable_baselines3.common.vec_env import VecEnvWrapper
    from stable_baselines3.common.vec_env.base_vec_env import tile_images

    class MatplotlibRender(VecEnvWrapper):
        def __init__(self, venv: Any) -> None:
            super().__init__(venv)
            import matplotlib

            self._figure: Any = None
            self._image: Any = None
            backend = matplotlib.get_backend()
            try:
                from matplotlib.backends import BackendFilter, backend_registry

                headless = set(backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE))
            except ImportError:  # matplotlib < 3.9
                headless = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}
            self._interactive = backend.lower() not in headless
            print(f"Rendering {env_id} with matplotlib (the robot in blue, the belief particles in purple)")
            if not self._interactive:
                print(f"matplotlib backend {backend!r} has no window: the frames are drawn but not shown")

        def reset(self) -> Any:
            return self.venv.reset()

        def step_wait(self) -> Any:
            return self.venv.step_wait()

        def _draw_belief(self) -> None:
            state = _last_belief.get("state")
            if not (isinstance(state, tuple) and len(state) >= 2):
                return
            particles, log_weights = np.asarray(state[0]), np.asarray(state[1])
            if particles.ndim != 3 or particles.shape[0] != self.num_envs:
                return
            for i in range(self.num_envs):
                w = np.exp(log_weights[i] - log_weights[i].max())
                with contextlib.suppress(AttributeError, ValueError):
                    self.venv.env_method("set_render_particles", particles[i], w, indices=[i])

        def render(self, mode: str | None = None) -> Any:
            if mode not in (None, "human"):
                return self.venv.render(mode)
            import matplotlib.pyplot as plt

            self._draw_belief()
            frame = tile_images(self.venv.get_images())
            if self._figure is None:
                self._figure = plt.figure(env_id)
                self._image = plt.imshow(frame)
                plt.axis("off")
            else:
                self._image.set_data(frame)
            if self._interactive:
                plt.pause(1.0 / 30)
            return None

    return MatplotlibRender(venv)


def _needs_matplotlib_render(env_id: str) -> bool:
    spec = gym.registry.get(env_id)
    if spec is None:
        return False
    env = spec.make()
    try:
        modes = list(env.metadata.get("render_modes", []))
    finally:
        env.close()
    return "human" not in modes and "rgb_array" in modes


def _import_enjoy() -> types.ModuleType:
    """
    ``rl_zoo3.enjoy``. rl_zoo3 2.9 imports ``requests`` (for its Hugging Face hub download) without declaring it;
    where it is missing, the hub download is replaced by a clear error (DualSMC models are not on the hub).
    """
    try:
        import rl_zoo3.enjoy as enjoy_module
    except ModuleNotFoundError as error:
        if error.name != "requests":
            raise
        stub = types.ModuleType("rl_zoo3.load_from_hub")

        def download_from_hub(*args: Any, **kwargs: Any) -> None:
            raise ValueError("Downloading from the Hugging Face hub needs the `requests` package (pip install requests)")

        stub.download_from_hub = download_from_hub  # type: ignore[attr-defined]
        sys.modules["rl_zoo3.load_from_hub"] = stub
        import rl_zoo3.enjoy as enjoy_module
    return enjoy_module


def _trials_csv_without_pandas() -> contextlib.AbstractContextManager:
    """
    The zoo's ``-optimize`` report calls ``study.trials_dataframe().to_csv(...)``, which needs pandas (not a
    dependency of rl_zoo3 or optuna). Where pandas is missing, the report is written with the csv module instead.
    """
    try:
        import pandas  # noqa: F401

        return contextlib.nullcontext()
    except ImportError:
        pass
    import csv

    import optuna

    class TrialsTable:
        def __init__(self, study: Any) -> None:
            self.study = study

        def to_csv(self, path: str) -> None:
            trials = self.study.trials
            params = sorted({name for trial in trials for name in trial.params})
            with open(path, "w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(
                    ["number", "value", "datetime_start", "datetime_complete", "state"] + [f"params_{p}" for p in params]
                )
                for trial in trials:
                    writer.writerow(
                        [trial.number, trial.value, trial.datetime_start, trial.datetime_complete, trial.state.name]
                        + [trial.params.get(p, "") for p in params]
                    )

    return _patched(optuna.study.Study, "trials_dataframe", lambda self, *args, **kwargs: TrialsTable(self))


# --- helpers of the commands --------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _patched(owner: Any, name: str, value: Any) -> Iterator[None]:
    old = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, old)


@contextlib.contextmanager
def _argv(prog: str, argv: Sequence[str]) -> Iterator[None]:
    old = sys.argv
    sys.argv = [prog, *argv]
    try:
        yield
    finally:
        sys.argv = old


@contextlib.contextmanager
def _zoo_errors(prog: str) -> Iterator[None]:
    """Turn the zoo's user errors (unknown environment, missing model, ...) into one line on stderr and exit code 2."""
    try:
        yield
    except (ValueError, AssertionError) as error:
        if not any(pattern in str(error) for pattern in ZOO_USER_ERRORS):
            raise
        print(f"{prog}: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None


def _is_option(arg: str, name: str) -> bool:
    """
    Whether ``arg`` (``--opt`` or ``--opt=value``) names the option ``name`` as argparse reads it: exactly, or for a
    long option by an abbreviation (rl_zoo3's parsers accept ``--alg`` for ``--algo``, ``--conf`` for ``--conf-file``).
    """
    flag = arg.split("=", 1)[0] if arg.startswith("--") else arg
    if flag == name:
        return True
    return name.startswith("--") and flag.startswith("--") and len(flag) > 2 and name.startswith(flag)


def _option(argv: Sequence[str], *names: str) -> str | None:
    """The value of the last occurrence of an option (``--name value`` or ``--name=value``, or an abbreviation)."""
    value = None
    for i, arg in enumerate(argv):
        for name in names:
            if not _is_option(arg, name):
                continue
            if "=" in arg and arg.startswith("--"):
                value = arg.split("=", 1)[1]
            elif i + 1 < len(argv):
                value = argv[i + 1]
    return value


def _has(argv: Sequence[str], *names: str) -> bool:
    return any(_is_option(arg, name) for arg in argv for name in names)


def _with_defaults(argv: Sequence[str], defaults: dict[tuple[str, ...], str]) -> list[str]:
    argv = list(argv)
    if "-h" in argv or "--help" in argv:
        return argv
    for names, value in defaults.items():
        if not _has(argv, *names):
            argv += [names[0], value]
    return argv


# --- train ----------------------------------------------------------------------------------------------------------------
def train(argv: Sequence[str], prog: str = "sb3-dualsmc train") -> Any:
    """
    ``rl_zoo3.train`` with DualSMC in the algorithm table, the POMDP domains registered, ``--algo dualsmc``,
    ``--env FloorPositioning-v0`` and the package's ``zoo_configs/<algo>.yml`` as defaults.

    :return: the experiment manager of the run (its ``save_path`` is the run's log folder)
    """
    register()
    import rl_zoo3.train as zoo_train

    argv = _with_defaults(argv, {("--algo",): ALGO, ("--env",): "FloorPositioning-v0"})
    algo, env_id = _option(argv, "--algo"), _option(argv, "--env")
    if algo and env_id and not _has(argv, "-conf", "--conf-file") and "-h" not in argv and "--help" not in argv:
        config = default_config(algo, env_id)
        if config is not None:
            argv += ["--conf-file", config]
    tensorboard_log = _option(argv, "-tb", "--tensorboard-log")
    if tensorboard_log:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            print(f"{prog}: error: -tb/--tensorboard-log needs tensorboard: pip install tensorboard", file=sys.stderr)
            raise SystemExit(2) from None
    manager_class = experiment_manager_class()
    manager_class.last = None
    with (
        _patched(zoo_train, "ExperimentManager", manager_class),
        _trials_csv_without_pandas(),
        _argv(prog, argv),
        _zoo_errors(prog),
    ):
        zoo_train.train()
    return manager_class.last


# --- enjoy ----------------------------------------------------------------------------------------------------------------
def config_entry(algo: str, env_id: str, config_dir: str | Path = CONFIG_DIR) -> dict[str, Any]:
    """The entry for ``env_id`` of ``<config_dir>/<algo>.yml``, as written (the benchmarks' source of hyperparameters)."""
    with open(Path(config_dir) / f"{algo}.yml") as f:
        return dict(yaml.safe_load(f)[env_id])


def algorithm_entry(algo: str, env_id: str, config_dir: str | Path = CONFIG_DIR) -> dict[str, Any]:
    """
    The entry for ``env_id`` without the zoo's ``n_timesteps`` and ``policy``: the hyperparameters of a script that
    builds the model itself (``constructor_kwargs`` turns them into the constructor's arguments).

    :param algo: the zoo algorithm (``"dualsmc"``)
    :param env_id: the environment's id
    :param config_dir: folder of the ``<algo>.yml`` files
    """
    entry = config_entry(algo, env_id, config_dir)
    return {k: v for k, v in entry.items() if k not in ("n_timesteps", "policy")}


def constructor_kwargs(entry: dict[str, Any], n_actions: int) -> dict[str, Any]:
    """
    An entry's keys as the algorithm's constructor takes them, preprocessed as the zoo does: a ``policy_kwargs``
    string (``"dict(...)"``) evaluated, ``noise_type`` / ``noise_std`` turned into SB3's ``action_noise``, and
    ``callback`` left out (the zoo's ``train`` builds it; a script that builds the model itself passes its callbacks to
    ``learn``, e.g. ``benchmarks/floor_positioning.py --schedule``). The zoo's other own keys (``n_timesteps``,
    ``policy``, ``n_envs``, ``frame_stack``) are the caller's to remove first (``algorithm_entry`` leaves out the first two).

    :param entry: the entry (not modified)
    :param n_actions: size of the action, for the noise
    """
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    kwargs = dict(entry)
    kwargs.pop("callback", None)
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"])  # the zoo's own format
    noise_type, noise_std = kwargs.pop("noise_type", None), kwargs.pop("noise_std", None)
    if noise_type is not None:
        noise_class = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}[noise_type]
        kwargs["action_noise"] = noise_class(mean=np.zeros(n_actions), sigma=noise_std * np.ones(n_actions))
    return kwargs


def shipped_agent(algo: str, env_id: str) -> Path | None:
    """The shipped agent's model file for (algo, env), or None."""
    path = TRAINED_AGENTS_DIR / algo / f"{env_id}_1" / f"{env_id}.zip"
    return path if path.is_file() else None


def default_folder(algo: str, env_id: str, folder: str = "logs") -> str:
    """
    The log folder to load a model from when the user gave none: ``folder`` (train's ``-f logs``) if it holds a run of
    (algo, env), else the shipped agents' folder if it holds one, else ``folder`` (which then reports the missing run).
    """
    runs = Path(folder) / algo
    if runs.is_dir() and any(p.is_dir() and p.name.startswith(f"{env_id}_") for p in runs.iterdir()):
        return folder
    if shipped_agent(algo, env_id) is not None:
        print(f"No run of {algo} on {env_id} in {folder}/: using the agent shipped with sb3_dualsmc ({TRAINED_AGENTS_DIR})")
        return str(TRAINED_AGENTS_DIR)
    return folder


def enjoy(argv: Sequence[str], prog: str = "sb3-dualsmc enjoy") -> None:
    """
    ``rl_zoo3.enjoy`` for models trained with :func:`train`: ``-f logs`` (train's folder) and ``--algo dualsmc``
    ``--env FloorPositioning-v0`` by default; DualSMC loads with a one-transition replay buffer; domains that render
    only ``rgb_array`` frames are shown with matplotlib, with DualSMC's belief particles.
    """
    algos = register()
    enjoy_module = _import_enjoy()
    argv = _with_defaults(argv, {("--algo",): ALGO, ("--env",): "FloorPositioning-v0"})
    if _option(argv, "-f", "--folder") is None and "-h" not in argv and "--help" not in argv:
        argv = [*argv, "-f", default_folder(_option(argv, "--algo"), _option(argv, "--env"))]
    env_id = _option(argv, "--env")
    if env_id is not None and "-h" not in argv and "--help" not in argv:
        with _zoo_errors(prog):
            check_env_id(env_id)
    render = not _has(argv, "--no-render") and env_id is not None and _needs_matplotlib_render(env_id)
    create_test_env = enjoy_module.create_test_env

    def create_rendered_test_env(*args: Any, **kwargs: Any) -> Any:
        kwargs["env_kwargs"] = {**(kwargs.get("env_kwargs") or {}), "render_mode": "rgb_array"}
        return _matplotlib_vec_render(create_test_env(*args, **kwargs), env_id or "")

    from sb3_dualsmc import DualSMC

    inference_class = _inference_class(DualSMC)
    if render:
        load = inference_class.load

        def load_and_record(path: Any, *args: Any, **kwargs: Any) -> Any:
            model = load(path, *args, **kwargs)
            _recording_predict(model)
            return model

        inference_class.load = load_and_record  # type: ignore[method-assign]
    with contextlib.ExitStack() as stack:
        old = algos[ALGO]
        algos[ALGO] = inference_class
        stack.callback(algos.__setitem__, ALGO, old)
        if render:
            stack.enter_context(_patched(enjoy_module, "create_test_env", create_rendered_test_env))
        stack.enter_context(_argv(prog, argv))
        stack.enter_context(_zoo_errors(prog))
        enjoy_module.enjoy()


# --- evaluate -------------------------------------------------------------------------------------------------------------
def _saved_env_maker(env_id: str, model_path: str) -> tuple[Any, int | None]:
    """
    A maker of the evaluation environment with the env kwargs and wrappers the run was trained with (read from the
    zoo's ``<run>/<env>/config.yml`` and ``args.yml`` beside the model, when present), and the run's ``frame_stack``
    (None if it stacked no frames): the protocol's raw environments are then stacked on the agent's side
    (:class:`~sb3_dualsmc.common.evaluation.FrameStackAgent`).
    """
    from rl_zoo3.utils import get_saved_hyperparams, get_wrapper_class

    stats_path = os.path.join(os.path.dirname(os.path.abspath(model_path)), env_id)
    hyperparams, _ = get_saved_hyperparams(stats_path, test_mode=True)
    if hyperparams.get("normalize"):
        raise ValueError("The held-out protocol runs raw environments: runs trained with `normalize` are not supported")
    frame_stack = hyperparams.get("frame_stack")
    if frame_stack is not None and not (isinstance(frame_stack, int) and frame_stack >= 1):
        raise ValueError(f"frame_stack must be an integer >= 1, got {frame_stack!r} in {stats_path}")
    env_kwargs = dict(hyperparams.get("env_kwargs") or {})
    args_path = os.path.join(stats_path, "args.yml")
    if os.path.isfile(args_path):
        with open(args_path) as f:
            loaded_args = yaml.load(f, Loader=yaml.UnsafeLoader)
        if loaded_args.get("env_kwargs") is not None:
            env_kwargs = loaded_args["env_kwargs"]
    wrapper = get_wrapper_class(hyperparams)

    def make() -> gym.Env:
        env = gym.make(env_id, **env_kwargs)
        return wrapper(env) if wrapper is not None else env

    return make, frame_stack


def _row(name: str, result: Any) -> str:
    rmse = f"{result.mean_rmse:13.3f}" if result.mean_rmse is not None else f"{'-':>13}"
    return (
        f"{name:<14}{100 * result.success_rate:8.1f} %{result.mean_steps:8.1f}{100 * result.false_target_rate:17.1f} %"
        f"{result.mean_return:9.1f}{rmse}"
    )


TABLE_HEADER = f"{'mode':<14}{'success':>10}{'steps':>8}{'false target/trap':>19}{'return':>9}{'filter RMSE':>13}"


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _modes(mode: str) -> list[bool]:
    return {"stochastic": [False], "deterministic": [True], "both": [False, True]}[mode]


def evaluate_model(
    algo: str,
    env_id: str,
    model_path: str,
    episodes: int,
    mode: str,
    batch_size: int,
    seed_offset: int,
    progress: bool,
    agent_seed: int | None = 0,
) -> dict[str, Any]:
    """Load a model for inference and run the held-out protocol (``evaluate_pomdp``) in each mode."""
    from sb3_dualsmc.common.evaluation import FrameStackAgent, evaluate_pomdp

    algos = register()
    model = load_for_inference(algos[algo], model_path)
    make, frame_stack = _saved_env_maker(env_id, model_path)
    if frame_stack is not None:
        model = FrameStackAgent(model, frame_stack)
    results = {}
    for deterministic in _modes(mode):
        result = evaluate_pomdp(
            model,
            make,
            n_episodes=episodes,
            deterministic=deterministic,
            seed_offset=seed_offset,
            batch_size=batch_size,
            progress_bar=progress,
            agent_seed=agent_seed,
        )
        results["deterministic" if deterministic else "stochastic"] = result
    return results


def _add_evaluation_options(parser: argparse.ArgumentParser) -> None:
    from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET

    parser.add_argument("--episodes", type=int, default=1000, help="held-out episodes (the paper: 1000)")
    parser.add_argument("--mode", choices=["both", "stochastic", "deterministic"], default="both", help="how the agent acts")
    parser.add_argument("--eval-batch-size", type=int, default=50, help="episodes run side by side")
    parser.add_argument("--seed-offset", type=int, default=HELD_OUT_SEED_OFFSET, help="seed of the first held-out episode")
    parser.add_argument(
        "--agent-seed",
        type=int,
        default=0,
        help="seed of the agent's draws (stochastic acting, filter noise): a generator per episode for DualSMC, "
        "torch's global RNG for other agents",
    )
    parser.add_argument("--json", help="write the results to this JSON file")


def _check_evaluation_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.episodes < 1 or args.eval_batch_size < 1:
        parser.error(f"--episodes and --eval-batch-size must be >= 1, got {args.episodes} and {args.eval_batch_size}")


def evaluate(argv: Sequence[str], prog: str = "sb3-dualsmc evaluate") -> dict[str, Any]:
    """The held-out evaluation protocol for a model trained with :func:`train` (or any saved model)."""
    algos = register()
    parser = argparse.ArgumentParser(
        prog=prog, description="Held-out evaluation (success rate, steps of successful episodes, false targets, RMSE)"
    )
    parser.add_argument("--env", default="FloorPositioning-v0", help="environment ID")
    parser.add_argument("--algo", default=ALGO, choices=list(algos), help="RL algorithm")
    parser.add_argument("--model", help="path of the saved model (.zip); default: found in the log folder like enjoy")
    parser.add_argument(
        "-f", "--folder", default=None, help="log folder (train's -f; default logs/, or the shipped agent if logs/ has no run)"
    )
    parser.add_argument("--exp-id", type=int, default=0, help="experiment ID (0: latest, -1: no exp folder)")
    parser.add_argument("--load-best", action="store_true", help="load best_model.zip (best by success)")
    parser.add_argument("--load-checkpoint", type=int, help="load the checkpoint of this many timesteps")
    parser.add_argument("--load-last-checkpoint", action="store_true", help="load the last checkpoint")
    parser.add_argument("-P", "--progress", action="store_true", help="show a progress bar")
    parser.add_argument("--num-threads", type=int, default=-1, help="torch threads (-1: default)")
    _add_evaluation_options(parser)
    args = parser.parse_args(argv)
    _check_evaluation_options(parser, args)
    with _zoo_errors(prog):
        check_env_id(args.env)
        if args.model is None:
            from huggingface_sb3 import EnvironmentName

            if args.folder is None:
                args.folder = default_folder(args.algo, args.env)
            from rl_zoo3.utils import get_model_path

            _, args.model, _ = get_model_path(
                args.exp_id,
                args.folder,
                args.algo,
                EnvironmentName(args.env),
                args.load_best,
                args.load_checkpoint,
                args.load_last_checkpoint,
            )
        elif not os.path.isfile(args.model):
            raise ValueError(f"No model found for {args.algo} on {args.env}, path: {args.model}")
    if args.num_threads > 0:
        import torch as th

        th.set_num_threads(args.num_threads)
    print(f"Evaluating {args.model} on {args.episodes} held-out episodes of {args.env}")
    with _zoo_errors(prog):
        results = evaluate_model(
            args.algo,
            args.env,
            args.model,
            args.episodes,
            args.mode,
            args.eval_batch_size,
            args.seed_offset,
            args.progress,
            args.agent_seed,
        )
    print(TABLE_HEADER)
    for name, result in results.items():
        print(_row(name, result))
    report = {
        "env": args.env,
        "algo": args.algo,
        "model": os.path.abspath(args.model),
        "episodes": args.episodes,
        "seed_offset": args.seed_offset,
        "eval_batch_size": args.eval_batch_size,
        "agent_seed": args.agent_seed,
        "code": code_version(),
        "results": {name: result.to_dict() for name, result in results.items()},
    }
    if args.json:
        _write_json(args.json, report)
    return report


def _write_json(path: str, report: dict[str, Any]) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(_json_safe(report), f, indent=2)
    print(f"Wrote {path}")


# --- multi-seed -----------------------------------------------------------------------------------------------------------
def _mean_std(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean and sample standard deviation (ddof=1; 0 for one value) over the finite values, and their count."""
    finite = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if finite.size == 0:
        return math.nan, math.nan, 0
    return float(finite.mean()), float(finite.std(ddof=1)) if finite.size > 1 else 0.0, int(finite.size)


def multi_seed(argv: Sequence[str], prog: str = "sb3-dualsmc multi-seed") -> dict[str, Any]:
    """
    Train one configuration with S seeds (each a full :func:`train` run in its own zoo log folder), evaluate every
    final (or best) model with the held-out protocol, and print mean ± std over seeds of the success rate and the
    steps of successful episodes. Options not listed here go to ``train``.
    """
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Train S seeds of one configuration, evaluate each on held-out episodes, aggregate (mean ± std). "
        "Every other option (--algo, --env, -n, -f, -params, --eval-freq, -P, ...) goes to train.",
        allow_abbrev=False,
    )
    parser.add_argument("--n-seeds", type=int, default=5, help="number of seeds S (the paper: 5 runs)")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first-seed ... first-seed + S - 1")
    parser.add_argument("--load-best", action="store_true", help="evaluate best_model.zip instead of the final model")
    _add_evaluation_options(parser)
    args, train_argv = parser.parse_known_args(argv)
    if _has(train_argv, "--seed"):
        parser.error("the seeds come from --first-seed and --n-seeds; do not pass --seed")
    if _has(train_argv, "-optimize", "--optimize-hyperparameters"):
        parser.error("-optimize is a train option; multi-seed runs fixed hyperparameters")
    if args.n_seeds < 1:
        parser.error("--n-seeds must be >= 1")
    _check_evaluation_options(parser, args)  # before any training
    train_argv = _with_defaults(train_argv, {("--algo",): ALGO, ("--env",): "FloorPositioning-v0"})
    algo, env_id = _option(train_argv, "--algo") or ALGO, _option(train_argv, "--env") or "FloorPositioning-v0"
    folder = _option(train_argv, "-f", "--log-folder") or "logs"
    progress = _has(train_argv, "-P", "--progress")
    seeds = list(range(args.first_seed, args.first_seed + args.n_seeds))

    runs = []
    for seed in seeds:
        print(f"=== {prog}: seed {seed} ({seeds.index(seed) + 1} of {len(seeds)}) ===")
        manager = train([*train_argv, "--seed", str(seed)], prog=prog.replace("multi-seed", "train"))
        if manager is None:
            raise RuntimeError("train did not create an experiment")
        name = "best_model.zip" if args.load_best else f"{env_id}.zip"
        model_path = os.path.join(manager.save_path, name)
        with _zoo_errors(prog):
            if not os.path.isfile(model_path):
                raise ValueError(f"No model found for {algo} on {env_id}, path: {model_path}")
            results = evaluate_model(
                algo,
                env_id,
                model_path,
                args.episodes,
                args.mode,
                args.eval_batch_size,
                args.seed_offset,
                progress,
                args.agent_seed,
            )
        runs.append({"seed": seed, "log_path": manager.save_path, "model": model_path, "results": results})

    print(f"\n{algo} on {env_id}: {len(seeds)} seeds, {args.episodes} held-out episodes each")
    aggregate: dict[str, Any] = {}
    for mode in runs[0]["results"]:
        print(f"\n{mode}")
        print(f"{'seed':<14}{TABLE_HEADER[14:]}")
        for run in runs:
            print(_row(str(run["seed"]), run["results"][mode]))
        success = _mean_std([100 * run["results"][mode].success_rate for run in runs])
        steps = _mean_std([run["results"][mode].mean_steps for run in runs])
        false_target = _mean_std([100 * run["results"][mode].false_target_rate for run in runs])
        aggregate[mode] = {
            "success_rate_percent": {"mean": success[0], "std": success[1]},
            "mean_steps": {"mean": steps[0], "std": steps[1], "n_seeds_with_success": steps[2]},
            "false_target_rate_percent": {"mean": false_target[0], "std": false_target[1]},
        }
        print(
            f"mean ± std over {len(runs)} seeds: success {success[0]:.1f} ± {success[1]:.1f} %, "
            f"steps {steps[0]:.1f} ± {steps[1]:.1f} ({steps[2]} of {len(runs)} seeds with a success), "
            f"false target {false_target[0]:.1f} ± {false_target[1]:.1f} %"
        )
    report = {
        "algo": algo,
        "env": env_id,
        "seeds": seeds,
        "episodes": args.episodes,
        "seed_offset": args.seed_offset,
        "eval_batch_size": args.eval_batch_size,
        "agent_seed": args.agent_seed,
        "code": code_version(),
        "model": "best_model" if args.load_best else "final",
        "train_args": list(train_argv),
        "aggregate": aggregate,
        "runs": [
            {
                **{k: v for k, v in run.items() if k != "results"},
                "results": {m: r.to_dict() for m, r in run["results"].items()},
            }
            for run in runs
        ],
    }
    path = args.json or os.path.join(folder, algo, f"multi_seed_{env_id}_{int(time.time())}.json")
    _write_json(path, report)
    return report


# --- check-configs --------------------------------------------------------------------------------------------------------
#: Small sizes for :func:`check_configs` ``tiny=True``: built quickly, every other key as in the file.
TINY_OVERRIDES: dict[str, dict[str, Any]] = {
    ALGO: {
        "n_particles": 16,
        "n_trajectories": 4,
        "planning_horizon": 2,
        "top_m": 2,
        "buffer_size": 1000,
        "policy_kwargs": {"net_arch": [16], "lstm_hidden_size": 8, "lstm_layers": 1},
    },
    "sac": {"buffer_size": 1000, "policy_kwargs": {"net_arch": [16]}},
    "ppo_lstm": {"n_envs": 1, "policy_kwargs": {"net_arch": [16], "lstm_hidden_size": 8}},
}


def build_entry(config: str, algo: str, env_id: str, overrides: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
    """
    Build the model of one entry of a zoo hyperparameter file as ``train`` does (the zoo's own reading and
    preprocessing), with ``overrides`` applied on top (``policy_kwargs`` merged key by key).

    :return: the model and the constructor's keyword arguments (from the file, after the zoo's preprocessing)
    """
    import tempfile

    from rl_zoo3.utils import ALGOS

    register()
    manager_class = experiment_manager_class()
    overrides = dict(overrides or {})
    policy_overrides = overrides.pop("policy_kwargs", None)
    with tempfile.TemporaryDirectory() as log_folder, contextlib.redirect_stdout(sys.stderr):
        manager = manager_class(
            argparse.Namespace(), algo, env_id, log_folder, hyperparams=overrides, config=config, eval_freq=-1, verbose=0
        )
        hyperparams, saved = manager.read_hyperparameters()
        hyperparams, manager.env_wrapper, _, manager.vec_env_wrapper = manager._preprocess_hyperparams(hyperparams)
        env = manager.create_envs(manager.n_envs, no_log=True)
        hyperparams = manager._preprocess_action_noise(hyperparams, saved, env)
        if policy_overrides is not None:
            hyperparams["policy_kwargs"] = {**(hyperparams.get("policy_kwargs") or {}), **policy_overrides}
        model = ALGOS[algo](env=env, verbose=0, device="cpu", **hyperparams)
    return model, hyperparams


def check_configs(config_dir: str | Path = CONFIG_DIR, tiny: bool = True) -> list[dict[str, Any]]:
    """
    Build every entry of every ``<algo>.yml`` in ``config_dir`` and check that the constructor took every key (an
    unknown key raises ``TypeError``; a scalar key must then be the model's attribute of that name, unless
    overridden), that the entry's ``callback`` builds and initialises on the model (as the zoo's ``train`` builds it),
    and that each file has an entry for every registered POMDP domain.
    """
    from rl_zoo3.utils import get_callback_list

    algos = register()
    report = []
    for path in sorted(Path(config_dir).glob("*.yml")):
        algo = path.stem
        with open(path) as f:
            entries = yaml.safe_load(f) or {}
        for env_id in pomdp_env_ids():
            if env_id not in entries:
                report.append({"config": str(path), "algo": algo, "env": env_id, "ok": False, "error": "no entry"})
        for env_id, entry in entries.items():
            row: dict[str, Any] = {"config": str(path), "algo": algo, "env": env_id, "keys": sorted(entry)}
            try:
                if algo not in algos:
                    raise ValueError(f"{algo} is not an algorithm of the zoo ({', '.join(algos)})")
                overrides = TINY_OVERRIDES.get(algo, {}) if tiny else {}
                model, kwargs = build_entry(str(path), algo, env_id, overrides)
                row["constructor_keys"] = sorted(set(kwargs))
                mismatched = []
                for key, value in entry.items():
                    if key in ZOO_KEYS or key in overrides or not isinstance(value, bool | int | float | str):
                        continue
                    if key == "policy" or not hasattr(model, key):
                        continue
                    actual = getattr(model, key)
                    if isinstance(actual, bool | int | float | str) and actual != value:
                        mismatched.append(f"{key}: file {value!r}, model {actual!r}")
                if mismatched:
                    raise ValueError("the model does not hold the file's values: " + "; ".join(mismatched))
                callbacks = get_callback_list({"callback": entry["callback"]}) if "callback" in entry else []
                for callback in callbacks:
                    callback.init_callback(model)
                row["callbacks"] = [type(callback).__name__ for callback in callbacks]
                row["model"] = type(model).__name__
                row["ok"] = True
                if model.env is not None:
                    model.env.close()
            except Exception as error:  # every failure is a row of the report
                row["ok"] = False
                row["error"] = f"{type(error).__name__}: {error}"
            report.append(row)
    return report


def check_configs_command(argv: Sequence[str], prog: str = "sb3-dualsmc check-configs") -> int:
    """Build every zoo_configs entry (see :func:`check_configs`); print one line each; exit 1 if any failed."""
    parser = argparse.ArgumentParser(prog=prog, description="Build the model of every zoo_configs entry")
    parser.add_argument("--conf-dir", default=str(CONFIG_DIR), help="folder of <algo>.yml files")
    parser.add_argument("--full-size", action="store_true", help="build with the files' sizes (slower)")
    parser.add_argument("--json", help="write the report to this JSON file")
    args = parser.parse_args(argv)
    report = check_configs(args.conf_dir, tiny=not args.full_size)
    for row in report:
        status = "ok  " if row["ok"] else "FAIL"
        detail = f"{len(row.get('keys', []))} keys" if row["ok"] else row["error"]
        print(f"{status} {row['algo']:<10} {row['env']:<28} {detail}")
    if args.json:
        _write_json(args.json, {"entries": report})
    return 0 if report and all(row["ok"] for row in report) else 1
