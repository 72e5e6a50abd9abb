"""
DualSMC's gradient updates in a process of their own (``DualSMC(update_process=True)``): an actor-learner split on
one machine.

``learn`` alternates an env step (filter update, plan, env step, store) with a gradient update, so one env trains at
1 / (acting + update). Threads cannot overlap the two: both run thousands of small ops, which serialise on Python's
GIL (``async_update``, docs/results.md). A second process can. The calling process (the *actor*) keeps acting and
storing transitions; a *learner* process holds a copy of the model and of the replay buffer and runs ``train`` on it.
They proceed in lock-step, one update apart:

- at each ``train`` call the actor waits for the learner's previous update, sends the rows of the replay buffer
  written since the last call with the learning-rate progress (the learner applies them and starts the next update
  at once), and then copies the previous update's parameters into its own networks from a shared-memory tensor of
  two slots, which the updates fill in turn (so the copy overlaps the next update instead of delaying it);
- so the env step that follows uses the parameters of one update earlier, as with ``async_update``, while that
  update runs on another core.

Every update samples exactly the transitions that the in-process schedule would have, from the learner's own random
streams (seeded from the actor's torch RNG when the learner starts), so a run is reproducible under a seed; it is not
the run of ``update_process=False``, whose updates draw from the same streams as acting. :class:`InlineLearner` runs
the same schedule in the calling process (the learner's random state swapped in and out around each update): the
reference that the tests compare the process against.

The learner starts at the first ``train`` call of each ``learn`` (a spawned interpreter, the model and the whole
replay buffer pickled to it: a few seconds) and stops when ``learn`` returns, after sending back its optimizer states,
so that the model is complete for ``save`` and the next ``learn``.

The logger's ``time/learner_wait_ms`` is the mean time the actor waited for each update's answer: near zero, acting is
the slower side (a faster planner would pay, e.g. ``compile_planner``); near the update's own time, the learner is.
"""

import copy
import io
import os
import pickle
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger

#: Each update's batch as slot and env indices, (B,) each (``update_process="filter"``: drawn by the actor)
BatchIndices = list[tuple[np.ndarray, np.ndarray]]

#: Seconds between checks that the learner is still alive while waiting for its answer
_POLL_SECONDS = 1.0


def shared_tensors(model: Any, filter_only: bool = False) -> list[th.Tensor]:
    """The tensors that the learner's updates change: every parameter of the policy (with the target critic) and α;
    ``filter_only`` (``update_process="filter"``): the particle filter's (Z's and P's) only."""
    if filter_only:
        return list(model.policy.filter_parameters())
    tensors = list(model.policy.parameters())
    if model.log_ent_coef is not None:
        tensors.append(model.log_ent_coef)
    return tensors


def buffer_arrays(buffer: Any) -> dict[str, np.ndarray]:
    """Every per-transition array of a replay buffer (first two axes: slot, env), by attribute name (``key/name`` for
    the arrays of a dict observation)."""
    arrays: dict[str, np.ndarray] = {}
    for name, value in vars(buffer).items():
        if isinstance(value, np.ndarray) and value.shape[:2] == (buffer.buffer_size, buffer.n_envs):
            arrays[name] = value
        elif isinstance(value, dict):
            for key, sub in value.items():
                if isinstance(sub, np.ndarray) and sub.shape[:2] == (buffer.buffer_size, buffer.n_envs):
                    arrays[f"{name}/{key}"] = sub
    return arrays


def _set_array(buffer: Any, name: str, value: Any) -> None:
    attribute, _, key = name.partition("/")
    if key:
        getattr(buffer, attribute)[key] = value
    else:
        setattr(buffer, attribute, value)


def pack_buffer(buffer: Any) -> bytes:
    """A replay buffer pickled with only its written rows (a buffer of 100,000 transitions allocates ~300 MB that a
    young run has barely touched); :func:`unpack_buffer` rebuilds it."""
    shallow = copy.copy(buffer)
    for name, value in vars(buffer).items():
        if isinstance(value, dict):
            setattr(shallow, name, dict(value))  # (its arrays are swapped below, not the buffer's own)
    written = buffer.buffer_size if buffer.full else buffer.pos
    specs, rows = {}, {}
    for name, array in buffer_arrays(buffer).items():
        specs[name], rows[name] = (array.shape, array.dtype), array[:written]
        _set_array(shallow, name, None)
    return pickle.dumps((shallow, specs, rows), protocol=pickle.HIGHEST_PROTOCOL)


def unpack_buffer(data: bytes) -> Any:
    """The replay buffer that :func:`pack_buffer` pickled."""
    buffer, specs, rows = pickle.loads(data)
    for name, (shape, dtype) in specs.items():
        array = np.zeros(shape, dtype=dtype)
        array[: len(rows[name])] = rows[name]
        _set_array(buffer, name, array)
    return buffer


class BufferRows:
    """
    The rows of a replay buffer written since the last call, to replay into a copy of it: the slots from the last
    one sent (again, as ``end_windows_at_newest`` may have changed it) to the newest.
    """

    def __init__(self, buffer: Any) -> None:
        self.buffer = buffer
        self.sent_pos, self.sent_full = buffer.pos, buffer.full

    def take(self) -> dict[str, Any]:
        """The rows written since the last call, with the buffer's ``pos`` and ``full`` after them."""
        buffer = self.buffer
        size = buffer.buffer_size
        new = (buffer.pos - self.sent_pos) % size
        if new == 0 and buffer.full and not self.sent_full:
            new = size  # (only when a whole buffer was written between two calls)
        start = self.sent_pos - 1 if (self.sent_pos > 0 or self.sent_full) else 0
        count = new + (self.sent_pos - start)
        slots = (start + np.arange(min(count, size))) % size
        self.sent_pos, self.sent_full = buffer.pos, buffer.full
        rows = {name: array[slots] for name, array in buffer_arrays(buffer).items()}
        return {"slots": slots, "rows": rows, "pos": buffer.pos, "full": buffer.full}

    @staticmethod
    def apply(buffer: Any, payload: dict[str, Any]) -> None:
        """Write rows taken by :meth:`take` into a copy of the buffer."""
        arrays = buffer_arrays(buffer)
        for name, rows in payload["rows"].items():
            arrays[name][payload["slots"]] = rows
        buffer.pos, buffer.full = payload["pos"], payload["full"]


class LearnerCore:
    """
    The learner's side: a copy of the model (``update_process`` off) and of its replay buffer, updated by
    :meth:`update` and published into a slot of the ``shared`` tensor.

    :param model_bytes: the model saved by ``DualSMC.save`` (without the replay buffer)
    :param buffer_bytes: the replay buffer, by :func:`pack_buffer`
    :param shared: float32 tensor (2, n) of two slots, each all :func:`shared_tensors` of the model flattened (n
        floats), where the updates are published in turn
    :param threads: intra-op torch threads of the updates
    :param seed: seed of the learner's random streams (torch's and NumPy's global RNGs, which the updates draw from),
        applied once the copy is loaded: ``DualSMC.load`` seeds them with the model's own seed, so seeding before it
        would give every learner (one per ``learn`` call) the same streams
    """

    def __init__(self, model_bytes: bytes, buffer_bytes: bytes, shared: th.Tensor, threads: int, seed: int) -> None:
        from sb3_dualsmc.dualsmc.dualsmc import DualSMC  # (this module is imported by dualsmc.py)

        self.model = DualSMC.load(io.BytesIO(model_bytes), device="cpu")
        th.manual_seed(seed)
        np.random.seed(seed % 2**32)
        self.filter_only = self.model.update_process == "filter"  # (the learner runs the filter's losses only)
        self.model.update_process = False
        self.model.replay_buffer = unpack_buffer(buffer_bytes)
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        self.model._thread_budget = threads
        self.shared = shared
        self.threads = threads
        self.tensors = shared_tensors(self.model, self.filter_only)

    def update(self, request: dict[str, Any]) -> dict[str, Any]:
        """Apply the buffer rows of ``request``, run ``train`` on them, publish the parameters; the logs and count."""
        model = self.model
        BufferRows.apply(model.replay_buffer, request["buffer"])
        model._current_progress_remaining = request["progress_remaining"]
        model.num_timesteps = request["num_timesteps"]
        if self.filter_only:
            model._train_filter(request["indices"])
        else:
            model.train(request["gradient_steps"], request["batch_size"])
        with th.no_grad():
            th.cat([t.detach().reshape(-1) for t in self.tensors], out=self.shared[request["slot"]])
        logger = model.logger
        logs = [(key, value, logger.name_to_excluded.get(key)) for key, value in logger.name_to_value.items()]
        logger.name_to_value.clear()
        logger.name_to_count.clear()
        logger.name_to_excluded.clear()
        return {"logs": logs, "n_updates": model._n_updates}

    def state(self) -> dict[str, Any]:
        """What the actor's model needs besides the parameters: the optimizers' states."""
        model = self.model
        state = {"optimizer": model.policy.optimizer.state_dict()}
        if model.ent_coef_optimizer is not None:
            state["ent_coef_optimizer"] = model.ent_coef_optimizer.state_dict()
        return state


def _send(conn: Connection, message: Any) -> None:
    """Send by plain pickle: ``Connection.send`` would share tensors' storage by file descriptor (torch's reductions),
    which only processes started by ``multiprocessing`` can receive."""
    conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))


def _recv(conn: Connection) -> Any:
    return pickle.loads(conn.recv_bytes())


def _learner_main(conn: Any, shared: th.Tensor, threads: int, seed: int, tune_allocator: bool) -> None:
    """The learner process: answer the actor's requests until it says stop (or its end of the pipe closes);
    ``tune_allocator``: the model's ``tune_allocator`` is on (glibc's malloc keeps freed memory, as in the actor)."""
    try:
        th.set_num_threads(threads)
        if tune_allocator:
            from sb3_dualsmc.common.allocator import retain_freed_memory

            retain_freed_memory()
        core = LearnerCore(conn.recv_bytes(), conn.recv_bytes(), shared, threads, seed)
        _send(conn, ("ready", None))
        while True:
            kind, request = _recv(conn)
            if kind == "stop":
                return
            _send(conn, (kind, core.update(request) if kind == "update" else core.state()))
    except EOFError:
        return  # the actor went away
    except BaseException:
        with suppress(OSError):
            _send(conn, ("error", traceback.format_exc()))


def learner_entry(argv: list[str]) -> None:
    """``python -c`` entry of the learner process: argv is (socket fd, shared file, floats per slot, threads, seed,
    tune_allocator as 0 or 1)."""
    fd, path, count, threads, seed, tune_allocator = argv
    shared = th.from_file(path, shared=True, size=2 * int(count), dtype=th.float32).view(2, int(count))
    _learner_main(Connection(int(fd)), shared, int(threads), int(seed), tune_allocator == "1")


class UpdateProcess:
    """
    The actor's side of the split: starts the learner process, sends it update requests and takes in its results.

    The learner is a new interpreter (``subprocess``, not ``multiprocessing``: the user's main script is not imported
    again, so no ``if __name__ == "__main__"`` guard is needed) that talks over a socket pair and maps the parameters
    from a shared file (in ``/dev/shm`` where there is one, unlinked once both have mapped it). POSIX only.

    :param model: the DualSMC model that acts (its parameters are overwritten by the learner's at each :meth:`wait`)
    :param threads: intra-op torch threads of the learner
    :param seed: the learner's torch and NumPy seed
    """

    in_process = False

    def __init__(self, model: Any, threads: int, seed: int) -> None:
        self.model = model
        self.filter_only = model.update_process == "filter"
        self.tensors = shared_tensors(model, self.filter_only)
        flat = th.cat([t.detach().reshape(-1) for t in self.tensors])
        self.shared = th.stack([flat, flat])  # two slots: update k is published in slot k % 2
        self.next_slot = 0
        self.rows = BufferRows(model.replay_buffer)
        self.pending = False
        self.result: dict[str, Any] | None = None  # an update's answer not applied yet (see latest_state)
        self.start(model, threads, seed)

    def start(self, model: Any, threads: int, seed: int) -> None:
        if os.name != "posix":
            raise ValueError("update_process needs a POSIX system (the learner inherits a socket and maps a shared file)")
        fd, path = tempfile.mkstemp(prefix="dualsmc-parameters-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        os.close(fd)
        try:
            slots, count = self.shared.shape
            shared = th.from_file(path, shared=True, size=slots * count, dtype=th.float32).view(slots, count)
            shared.copy_(self.shared)
            self.shared = shared
            parent, child = socket.socketpair()
            command = "import sys; from sb3_dualsmc.dualsmc.update_process import learner_entry; learner_entry(sys.argv[1:])"
            args = [str(child.fileno()), path, str(count), str(threads), str(seed), str(int(model._tunes_allocator))]
            environment = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
            self.process = subprocess.Popen([sys.executable, "-c", command, *args], pass_fds=[child.fileno()], env=environment)
            child.close()
            self.conn = Connection(parent.detach())
            self.conn.send_bytes(self._model_bytes(model))
            self.conn.send_bytes(pack_buffer(model.replay_buffer))
            self._receive("ready")
        finally:
            os.unlink(path)  # (both processes have it mapped, or the learner failed)

    @staticmethod
    def _model_bytes(model: Any) -> bytes:
        data = io.BytesIO()
        model.save(data)
        return data.getvalue()

    def _receive(self, expected: str) -> Any:
        try:
            while not self.conn.poll(_POLL_SECONDS):
                if self.process.poll() is not None:
                    raise RuntimeError(
                        f"DualSMC's update process exited unexpectedly (exit code {self.process.returncode}) while the "
                        f"actor waited for its {expected!r} answer"
                    )
            kind, payload = _recv(self.conn)
        except (EOFError, OSError) as error:
            raise RuntimeError(f"DualSMC's update process closed its connection ({error!r})") from error
        if kind == "error":
            raise RuntimeError(f"DualSMC's update process failed:\n{payload}")
        assert kind == expected, (kind, expected)
        return payload

    def _ask(self, kind: str, request: Any) -> None:
        try:
            _send(self.conn, (kind, request))
        except OSError as error:
            raise RuntimeError(f"DualSMC's update process is gone ({error!r})") from error

    def submit(self, gradient_steps: int, batch_size: int, indices: BatchIndices | None = None) -> None:
        """Start the next update on the rows written since the last one (after :meth:`wait`); ``indices``: with
        ``update_process="filter"``, the slot and env indices of each update's batch (drawn by the actor)."""
        assert not self.pending
        if self.filter_only != (indices is not None):
            raise ValueError("update_process='filter' sends each update's batch indices, and only it does")
        model = self.model
        request = {
            "buffer": self.rows.take(),
            "progress_remaining": model._current_progress_remaining,
            "num_timesteps": model.num_timesteps,
            "gradient_steps": gradient_steps,
            "batch_size": batch_size,
            "indices": indices,
            "slot": self.next_slot,
        }
        self._ask("update", request)
        self.pending, self.pending_slot, self.next_slot = True, self.next_slot, 1 - self.next_slot

    def exchange(self, gradient_steps: int, batch_size: int, indices: BatchIndices | None = None) -> None:
        """One ``train`` call: wait for the pending update, start the next one, then apply the one waited for (its
        slot is not the one the next update writes)."""
        self._collect()
        self.submit(gradient_steps, batch_size, indices)
        self._apply()

    def wait(self) -> None:
        """Wait for the pending update (if any), copy its parameters into the actor's networks and record its logs."""
        self._collect()
        self._apply()

    def _apply(self) -> None:
        """Copy the collected update's parameters into the actor's networks and record its logs."""
        result, self.result = self.result, None
        if result is None:
            return
        self._copy_parameters(result["slot"])
        self.model._n_updates = result["n_updates"]
        for key, value, exclude in result["logs"]:
            self.model.logger.record(key, value, exclude=exclude)
        # Which side bounds the split: near 0 the actor is the slower one (the learner waits for its requests); a wait
        # near the update's time means the learner is (with the inline learners, the update itself is the wait)
        self.model.logger.record_mean("time/learner_wait_ms", result["wait_ms"])

    def _collect(self) -> None:
        """Wait for the pending update's answer and keep it (its parameters wait in the shared tensor), with how long
        the actor waited for it."""
        if self.pending:
            start = time.perf_counter()
            answer = self._receive("update")
            wait_ms = (time.perf_counter() - start) * 1e3
            self.result = {**answer, "slot": self.pending_slot, "wait_ms": wait_ms}
            self.pending = False

    def _copy_parameters(self, slot: int) -> None:
        with th.no_grad():
            for tensor, chunk in zip(self.tensors, self.shared[slot].split([t.numel() for t in self.tensors]), strict=True):
                tensor.copy_(chunk.view_as(tensor))

    def _load_optimizer_states(self) -> None:
        self._ask("state", None)
        state = self._receive("state")
        model = self.model
        if self.filter_only:  # the learner's moments of Z and P; T's, Q's, π's and α's are this process's own
            optimizer = model.policy.optimizer
            own, learners = optimizer.state_dict(), state["optimizer"]
            order = [p for group in optimizer.param_groups for p in group["params"]]  # (a state dict's keys index it)
            filter_ids = {id(t) for t in self.tensors}
            for index, param in enumerate(order):
                if id(param) in filter_ids:
                    own["state"].pop(index, None)
                    if index in learners["state"]:
                        own["state"][index] = learners["state"][index]
            optimizer.load_state_dict(own)
            return
        model.policy.optimizer.load_state_dict(state["optimizer"])
        if "ent_coef_optimizer" in state:
            model.ent_coef_optimizer.load_state_dict(state["ent_coef_optimizer"])

    def fetch_state(self) -> None:
        """Wait for the pending update, apply it, and load the learner's optimizer states into the actor's model."""
        self.wait()
        self._load_optimizer_states()

    @contextmanager
    def latest_state(self) -> Iterator[None]:
        """
        Inside: the actor's model holds the learner's latest update (parameters, optimizer states, update count), e.g.
        to be saved; after: the parameters that acting uses again, until the next :meth:`wait` applies that update.
        So a save during ``learn`` leaves the run as it was (the filter's next weighting still uses the parameters
        of one update earlier).
        """
        self._collect()
        self._load_optimizer_states()
        model = self.model
        acting, n_updates = [t.detach().clone() for t in self.tensors], model._n_updates
        if self.result is not None:
            self._copy_parameters(self.result["slot"])
            model._n_updates = self.result["n_updates"]
        try:
            yield
        finally:
            with th.no_grad():
                for tensor, value in zip(self.tensors, acting, strict=True):
                    tensor.copy_(value)
            model._n_updates = n_updates

    def close(self) -> None:
        """Stop the learner (without waiting for a pending update)."""
        with suppress(OSError):
            _send(self.conn, ("stop", None))
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.conn.close()


class InlineLearner(UpdateProcess):
    """
    :class:`UpdateProcess`'s schedule with the learner in the calling process: an update submitted runs at the next
    :meth:`wait`, on the learner's own torch and NumPy random states (swapped in for it), so that a run is the one
    the learner process gives. For tests and debugging.
    """

    in_process = True

    def start(self, model: Any, threads: int, seed: int) -> None:
        main_torch, main_numpy = th.get_rng_state(), np.random.get_state()
        self.core = LearnerCore(self._model_bytes(model), pack_buffer(model.replay_buffer), self.shared, threads, seed)
        self.random_state = th.get_rng_state(), np.random.get_state()
        th.set_rng_state(main_torch)
        np.random.set_state(main_numpy)
        self.requests: list[tuple[str, Any]] = []

    def _ask(self, kind: str, request: Any) -> None:
        self.requests.append((kind, request))

    def _receive(self, expected: str) -> Any:
        kind, request = self.requests.pop(0)
        assert kind == expected, (kind, expected)
        if kind == "state":
            return self.core.state()
        main_torch, main_numpy, threads = th.get_rng_state(), np.random.get_state(), th.get_num_threads()
        th.set_rng_state(self.random_state[0])
        np.random.set_state(self.random_state[1])
        th.set_num_threads(self.core.threads)
        try:
            return self.core.update(request)
        finally:
            self.random_state = th.get_rng_state(), np.random.get_state()
            th.set_rng_state(main_torch)
            np.random.set_state(main_numpy)
            th.set_num_threads(threads)

    def close(self) -> None:
        self.requests.clear()


class NoLagLearner(InlineLearner):
    """
    :class:`InlineLearner` without the lag: each update runs, and reaches acting, before the next env step, as with
    ``update_process`` off, but on the learner's own random streams. Against :class:`InlineLearner` (the learner
    process's run exactly) it measures what the one-update lag alone changes in what is learned.
    """

    def exchange(self, gradient_steps: int, batch_size: int, indices: BatchIndices | None = None) -> None:
        self.submit(gradient_steps, batch_size, indices)
        self._collect()
        self._apply()


#: The learners by ``kind`` (``DualSMC._learner_kind``)
LEARNERS: dict[str, type[UpdateProcess]] = {"process": UpdateProcess, "inline": InlineLearner, "inline-no-lag": NoLagLearner}


def start_learner(model: Any, threads: int, seed: int, kind: str = "process") -> UpdateProcess:
    """The learner of ``model``: a process (:class:`UpdateProcess`), or one of the in-process learners for tests and
    diagnostics (``kind`` ``"inline"``: :class:`InlineLearner`; ``"inline-no-lag"``: :class:`NoLagLearner`)."""
    if kind not in LEARNERS:
        raise ValueError(f"Unknown learner kind {kind!r}; expected one of {sorted(LEARNERS)}")
    return LEARNERS[kind](model, threads, seed)


__all__ = [
    "LEARNERS",
    "BatchIndices",
    "BufferRows",
    "InlineLearner",
    "LearnerCore",
    "NoLagLearner",
    "UpdateProcess",
    "buffer_arrays",
    "learner_entry",
    "pack_buffer",
    "shared_tensors",
    "start_learner",
    "unpack_buffer",
]
