"""``update_process``: the gradient updates run in a learner process, one update behind acting, in lock-step."""

import os
import signal
import socket
import threading
import time
from multiprocessing.connection import Connection

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize
from tiny import tiny_model

from sb3_dualsmc import DualSMC
from sb3_dualsmc.common.buffers import BeliefDictReplayBuffer
from sb3_dualsmc.dualsmc import update_process as update_process_module
from sb3_dualsmc.dualsmc.update_process import (
    BufferRows,
    InlineLearner,
    LearnerCore,
    NoLagLearner,
    UpdateProcess,
    _learner_main,
    _recv,
    _send,
    buffer_arrays,
    pack_buffer,
    shared_tensors,
    unpack_buffer,
)


def learner_model(in_process: bool, **overrides) -> DualSMC:
    model = tiny_model(update_process=True, **overrides)
    model._learner_kind = "inline" if in_process else "process"
    return model


class Record(BaseCallback):
    """Per env step (after env.step, before the transition is stored): updates applied, torch threads, the learner."""

    def __init__(self) -> None:
        super().__init__()
        self.n_updates: list[int] = []
        self.threads: list[int] = []
        self.learners: list = []

    def _on_step(self) -> bool:
        self.n_updates.append(self.model._n_updates)
        self.threads.append(th.get_num_threads())
        self.learners.append(self.model._learner)
        return True


def adam_steps(model: DualSMC) -> set[int]:
    return {int(state["step"]) for state in model.policy.optimizer.state_dict()["state"].values()}


def test_the_learner_process_computes_exactly_what_the_same_schedule_computes_in_process(one_thread) -> None:
    """The process changes where the updates run, not what they compute: a run with the learner in a process and one
    that runs the same schedule, on the same random streams, in the calling process end identical (parameters,
    actions, optimizer states handed back), so a run is reproducible under a seed."""
    models = []
    for in_process in (False, True):
        model = learner_model(in_process, learning_starts=30, seed=3)
        model.learn(80)
        models.append(model)
    process, inline = models
    assert process._n_updates == inline._n_updates == 50
    assert adam_steps(process) == adam_steps(inline) == {50}  # the learner's optimizer state came back
    for a, b in zip(process.policy.parameters(), inline.policy.parameters(), strict=True):
        assert th.equal(a, b)
    assert th.equal(process.log_ent_coef, inline.log_ent_coef)
    np.testing.assert_array_equal(process.replay_buffer.actions[:80], inline.replay_buffer.actions[:80])


class ImmediateLearner(NoLagLearner):
    """The learner's machinery (the model copied by save/load, the replica buffer fed by rows, the parameters handed
    back) without the lag and on the actor's own random streams: each update runs as soon as it is submitted."""

    def start(self, model: DualSMC, threads: int, seed: int) -> None:
        torch_state, numpy_state = th.get_rng_state(), np.random.get_state()  # (building the copy seeds and draws)
        self.core = LearnerCore(self._model_bytes(model), pack_buffer(model.replay_buffer), self.shared, threads, seed)
        th.set_rng_state(torch_state)
        np.random.set_state(numpy_state)
        self.requests = []

    def _receive(self, expected: str) -> dict:
        kind, request = self.requests.pop(0)
        return self.core.state() if kind == "state" else self.core.update(request)


def test_without_the_lag_and_on_the_actors_random_streams_the_learner_reproduces_the_in_process_run(
    monkeypatch, one_thread
) -> None:
    """Everything the split adds besides the lag and its own random streams (the model rebuilt from a save, the buffer
    rebuilt from its rows, the parameters and optimizer states handed back, a new learner at each learn call) changes
    nothing: with those two removed, a run is update_process=False's, bit for bit."""

    def train_in_learner(self: DualSMC, gradient_steps: int, batch_size: int) -> None:
        if self._learner is None:
            self._learner = ImmediateLearner(self, 1, 0)
        self._learner.exchange(gradient_steps, batch_size)

    monkeypatch.setattr(DualSMC, "_train_in_learner", train_in_learner)
    runs = []
    for update_process in (False, True):  # (one after the other: a model's seed is set when it is built)
        run = tiny_model(learning_starts=30, seed=3, n_steps=3, update_process=update_process)
        run.learn(60)
        run.learn(60, reset_num_timesteps=False)  # a new learner, from the first one's state
        runs.append(run)
    reference, model = runs
    assert model._n_updates == reference._n_updates == 90 and adam_steps(model) == adam_steps(reference) == {90}
    for a, b in zip(model.policy.parameters(), reference.policy.parameters(), strict=True):
        assert th.equal(a, b)
    np.testing.assert_array_equal(model.replay_buffer.actions[:120], reference.replay_buffer.actions[:120])


def test_acting_uses_the_parameters_of_one_update_earlier_and_learn_returns_with_every_update_applied(two_threads) -> None:
    synchronous = tiny_model(learning_starts=20)
    synchronous.learn(50)
    record = Record()
    model = learner_model(True, learning_starts=20)
    model.learn(50, callback=record)
    # on_step of env step t (1-based) follows train() of step t - 1: updates from step 21 on, t - 22 of them applied
    assert record.n_updates == [0] * 22 + list(range(1, 29))
    assert model._n_updates == synchronous._n_updates == 30 and adam_steps(model) == {30}
    assert set(record.threads) == {1} and th.get_num_threads() == 2  # half the threads for acting, restored after learn
    assert record.learners[-1].core.threads == 1  # and half for the learner
    assert model._learner is None
    # the lag (and the learner's own random streams) change the run: it is not the synchronous one
    assert any(not th.equal(a, b) for a, b in zip(model.policy.parameters(), synchronous.policy.parameters(), strict=True))


def test_the_no_lag_learner_applies_each_update_before_the_next_env_step(one_thread) -> None:
    """The diagnostic learner (kind "inline-no-lag") keeps the learner's own random streams but not the lag: the
    updates reach acting as they do with update_process off."""
    record = Record()
    model = tiny_model(learning_starts=20, update_process=True)
    model._learner_kind = "inline-no-lag"
    model.learn(50, callback=record)
    assert record.n_updates == [0] * 21 + list(range(1, 30))  # one update earlier than the lagged learner's
    assert isinstance(record.learners[-1], NoLagLearner) and model._n_updates == 30 and adam_steps(model) == {30}


def test_an_unknown_learner_kind_is_named_in_the_error() -> None:
    model = tiny_model(learning_starts=5, update_process=True)
    model._learner_kind = "threads"
    with pytest.raises(ValueError, match="Unknown learner kind 'threads'"):
        model.learn(10)


def test_the_learner_samples_from_an_exact_replica_of_the_replay_buffer(monkeypatch, one_thread) -> None:
    """Each update request carries the rows written since the last one; once the learner has applied them its copy
    of the buffer is the actor's buffer at the request (n-step returns, episode ends, the buffer wrapping around),
    so each update samples what the in-process schedule would."""
    snapshots: list = []
    take, apply = BufferRows.take, BufferRows.apply

    def snapshot_take(self: BufferRows) -> dict:
        snapshots.append(({k: a.copy() for k, a in buffer_arrays(self.buffer).items()}, self.buffer.pos, self.buffer.full))
        return take(self)

    def compare_apply(buffer, payload: dict) -> None:
        apply(buffer, payload)
        arrays, pos, full = snapshots.pop(0)
        assert (buffer.pos, buffer.full) == (pos, full)
        replica = buffer_arrays(buffer)
        assert replica.keys() == arrays.keys() and {"observations", "timeouts", "particles"} <= set(arrays)
        for name, array in arrays.items():
            np.testing.assert_array_equal(replica[name], array, err_msg=name)
        checked.append(pos)
        ended.append(bool(arrays["dones"].any() or arrays["timeouts"].any()))

    checked: list[int] = []
    ended: list[bool] = []
    monkeypatch.setattr(BufferRows, "take", snapshot_take)
    monkeypatch.setattr(BufferRows, "apply", staticmethod(compare_apply))
    model = learner_model(True, learning_starts=10, buffer_size=40, n_steps=3)
    model.learn(230)  # the buffer wraps, and an episode ends (at the latest at the 200-step time limit)
    assert model.replay_buffer.full and len(checked) == 220 and not snapshots and any(ended)


def test_a_packed_dict_buffer_unpacks_to_the_same_buffer() -> None:
    obs_space = spaces.Dict({"image": spaces.Box(0, 255, (3, 4, 4), np.uint8), "vector": spaces.Box(-1, 1, (2,))})
    kwargs = {"state_dim": 2, "n_particles": 3, "top_m": 2, "lstm_shape": (1, 4)}
    buffer = BeliefDictReplayBuffer(10, obs_space, spaces.Box(-1, 1, (2,)), "cpu", n_envs=1, **kwargs)
    rng = np.random.default_rng(0)
    for _ in range(4):
        fields = {name: rng.random((1, *shape)) for name, shape in buffer.belief_shapes.items()}
        buffer.stage(**fields)
        obs = {"image": rng.integers(0, 255, (1, 3, 4, 4), dtype=np.uint8), "vector": rng.random((1, 2))}
        buffer.add(obs, obs, rng.random((1, 2)), rng.random(1), np.array([False]), [{}])
    copy = unpack_buffer(pack_buffer(buffer))
    assert copy.pos == 4 and not copy.full
    assert copy.observations["image"].dtype == np.uint8 and buffer.observations["image"] is not copy.observations["image"]
    original, unpacked = buffer_arrays(buffer), buffer_arrays(copy)
    assert original.keys() == unpacked.keys() and "observations/image" in original
    for name, array in original.items():
        np.testing.assert_array_equal(array, unpacked[name], err_msg=name)
    np.random.seed(1)
    a = buffer.sample(3)
    np.random.seed(1)
    b = copy.sample(3)
    assert th.equal(a.observations["image"], b.observations["image"]) and th.equal(a.particles, b.particles)


def test_learn_ends_the_learner_process_and_the_model_saves_loads_and_learns_on(tmp_path, one_thread) -> None:
    record = Record()
    model = learner_model(False, learning_starts=20)
    model.learn(40, callback=record)
    learner = record.learners[-1]
    assert learner is not None and not learner.in_process
    assert learner.process.poll() == 0 and model._learner is None  # the process ended, cleanly
    assert adam_steps(model) == {20} and model._n_updates == 20
    model.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip", env=model.get_env())
    for a, b in zip(model.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert th.equal(a, b)
    assert adam_steps(loaded) == {20}
    loaded.learn(10, reset_num_timesteps=False)  # a new learner, from the handed-back optimizer state
    assert loaded._n_updates == 30 and adam_steps(loaded) == {30}


def test_train_outside_learn_updates_in_this_process_as_without_the_option(one_thread) -> None:
    """Updates on a filled buffer outside ``learn`` (e.g. on a loaded replay buffer) have no acting to overlap: they run
    in this process, start no learner, and return with every update applied, the updates of ``update_process=False``."""
    models = []
    for split in (True, False):
        model = tiny_model(learning_starts=30, update_process=split)
        model.learn(30)  # fills the buffer, no update yet
        th.manual_seed(7)
        model.train(5, 16)
        models.append(model)
    split_model, plain = models
    assert split_model._learner is None and split_model._n_updates == 5
    assert adam_steps(split_model) == {5}
    for a, b in zip(split_model.policy.parameters(), plain.policy.parameters(), strict=True):
        assert th.equal(a, b)


def test_a_model_saved_during_learn_holds_the_latest_update_and_the_run_goes_on_as_without_the_save(tmp_path) -> None:
    class SaveOnce(Record):
        def _on_step(self) -> bool:
            super()._on_step()
            self.parameters.append([p.detach().clone() for p in self.model.policy.parameters()])
            if self.num_timesteps == 30:
                self.model.save(tmp_path / "during.zip")
                self.after_save = self.model._n_updates
            return True

    saving, plain = SaveOnce(), Record()
    saving.parameters = []
    models = []
    for callback in (saving, plain):
        model = learner_model(True, learning_starts=20, seed=5)
        model.learn(50, callback=callback)
        models.append(model)
    # at step 30, 8 updates are applied and the 9th pending: the file holds the 9th, acting still the 8th
    assert saving.n_updates[29] == saving.after_save == 8
    loaded = DualSMC.load(tmp_path / "during.zip")
    assert loaded._n_updates == 9 and adam_steps(loaded) == {9}
    for a, at_31 in zip(loaded.policy.parameters(), saving.parameters[30], strict=True):
        assert th.equal(a, at_31)  # what acting uses from the next step on
    assert any(not th.equal(a, b) for a, b in zip(saving.parameters[29], saving.parameters[30], strict=True))
    for a, b in zip(models[0].policy.parameters(), models[1].policy.parameters(), strict=True):
        assert th.equal(a, b)  # the save changed nothing in the run


def test_callbacks_at_the_end_of_training_see_every_update_applied() -> None:
    class StopAt40(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 40

        def _on_training_end(self) -> None:
            self.n_updates = self.model._n_updates
            self.pending = self.model._learner is not None and self.model._learner.pending

    callback = StopAt40()
    model = learner_model(True, learning_starts=20)
    model.learn(50, callback=callback)
    assert not callback.pending and callback.n_updates == model._n_updates == 19 and adam_steps(model) == {19}


def test_an_error_in_the_learner_surfaces_from_learn_with_its_traceback(one_thread) -> None:
    def schedule(progress_remaining: float) -> float:
        if progress_remaining < 0.5:
            raise ValueError("the learning-rate schedule broke")
        return 1e-3

    model = learner_model(False, learning_starts=10, learning_rate=schedule)
    with pytest.raises(RuntimeError, match=r"update process failed(.|\n)*the learning-rate schedule broke"):
        model.learn(40)
    assert model._learner is None


def test_a_learner_process_that_dies_is_reported_instead_of_hanging(one_thread) -> None:
    class Kill(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 25:
                os.kill(self.model._learner.process.pid, signal.SIGKILL)
            return True

    model = learner_model(False, learning_starts=20)
    with pytest.raises(RuntimeError, match=r"update process (exited unexpectedly|closed its connection)"):
        model.learn(60, callback=Kill())
    assert model._learner is None


def test_changing_hyperparameters_or_parameters_while_the_learner_runs_is_refused() -> None:
    class Change(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 25:
                with pytest.raises(RuntimeError, match="update_process"):
                    self.model.set_hyperparameters(n_trajectories=3)
                with pytest.raises(RuntimeError, match="update_process"):
                    self.model.set_parameters(self.model.get_parameters())
                self.refused = True
            return True

    callback = Change()
    learner_model(True, learning_starts=20).learn(30, callback=callback)
    assert callback.refused


def test_update_process_options_are_validated() -> None:
    with pytest.raises(ValueError, match="update_process must be True, False or 'filter'"):
        tiny_model(update_process="yes")
    with pytest.raises(ValueError, match="choose one"):
        tiny_model(update_process=True, async_update=True)
    env = VecNormalize(make_vec_env("FloorPositioning-v0", n_envs=1, seed=0), norm_obs=False)
    with pytest.raises(ValueError, match="VecNormalize"):
        tiny_model(env, update_process=True).learn(30)


def run_learner_main(model: DualSMC, seed: int, tune_allocator: bool) -> None:
    """The learner process's main loop, on a thread of this process (its RNGs are this process's): start, then stop."""
    shared = th.zeros(2, sum(t.numel() for t in shared_tensors(model)))
    actor_end, learner_end = (Connection(s.detach()) for s in socket.socketpair())
    learner = threading.Thread(target=_learner_main, args=(learner_end, shared, 1, seed, tune_allocator))
    learner.start()
    actor_end.send_bytes(UpdateProcess._model_bytes(model))
    actor_end.send_bytes(pack_buffer(model.replay_buffer))
    assert _recv(actor_end) == ("ready", None)
    _send(actor_end, ("stop", None))
    learner.join(timeout=60)
    assert not learner.is_alive()


def test_the_learner_tunes_the_allocator_only_when_the_model_does(monkeypatch, one_thread) -> None:
    from sb3_dualsmc.common import allocator

    calls: list[int] = []
    monkeypatch.setattr(allocator, "retain_freed_memory", lambda *args, **kwargs: calls.append(1) or True)
    model = tiny_model(learning_starts=5)
    for tune_allocator in (False, True):
        run_learner_main(model, 0, tune_allocator)
        assert len(calls) == int(tune_allocator)


def test_each_learner_draws_from_the_seed_it_is_given_not_from_the_models_seed(one_thread) -> None:
    """Loading the model copy seeds the RNGs with the model's seed; a learner seeded before it would repeat the same
    random streams (replay indices, negatives, noise) in every learn call. Both learners seed after the load."""
    model = tiny_model(seed=7, learning_starts=5)
    main_torch, main_numpy = th.get_rng_state(), np.random.get_state()
    for seed in (11, 12):
        run_learner_main(model, seed, False)
        assert th.initial_seed() == seed and np.random.get_state()[1][0] == np.random.RandomState(seed).get_state()[1][0]
        inline = InlineLearner(model, 1, seed)
        th.manual_seed(seed)
        assert th.equal(inline.random_state[0], th.get_rng_state())
        np.testing.assert_array_equal(inline.random_state[1][1], np.random.RandomState(seed).get_state()[1])
    th.set_rng_state(main_torch)
    np.random.set_state(main_numpy)


class SlowLearner(InlineLearner):
    """The inline learner, with each update's answer 30 ms late (a learner slower than acting)."""

    def _receive(self, expected: str):
        if expected == "update":
            time.sleep(0.03)
        return super()._receive(expected)


def test_the_actor_logs_how_long_it_waited_for_each_update(monkeypatch, one_thread) -> None:
    """``time/learner_wait_ms`` says which side bounds the split: the mean over the updates applied of how long the
    actor waited for each answer."""
    monkeypatch.setitem(update_process_module.LEARNERS, "slow", SlowLearner)
    model = tiny_model(learning_starts=20, update_process=True)
    model._learner_kind = "slow"
    model.learn(40, log_interval=10**9)  # no dump: the logger still holds the mean and its count
    assert model._n_updates == 20
    assert model.logger.name_to_count["time/learner_wait_ms"] == 20  # one wait per train call, each recorded once
    assert model.logger.name_to_value["time/learner_wait_ms"] >= 30.0


def test_the_learner_processs_wait_is_logged_too(one_thread) -> None:
    model = learner_model(False, learning_starts=20)
    model.learn(40, log_interval=10**9)
    wait = model.logger.name_to_value["time/learner_wait_ms"]
    assert model.logger.name_to_count["time/learner_wait_ms"] == 20 and np.isfinite(wait) and wait >= 0.0
