"""``async_update``: the last gradient update of each ``train`` call overlaps the next env step on a worker thread."""

import threading
from concurrent.futures import Future

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from tiny import tiny_model

from sb3_dualsmc import DualSMC
from sb3_dualsmc.dualsmc import dualsmc as dualsmc_module


class InlineExecutor:
    """Runs what is submitted at once, on the calling thread: the same schedule as the worker, without the overlap."""

    def submit(self, fn, *args) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args))
        except BaseException as error:  # handed to the future, as a thread pool does
            future.set_exception(error)
        return future

    def shutdown(self, wait: bool = True) -> None:
        pass


class Record(BaseCallback):
    """Per env step (after env.step, before the transition is stored): pending update?, updates applied, threads."""

    def __init__(self) -> None:
        super().__init__()
        self.pending: list[bool] = []
        self.n_updates: list[int] = []
        self.threads: list[int] = []

    def _on_step(self) -> bool:
        self.pending.append(self.model._pending_update is not None)
        self.n_updates.append(self.model._n_updates)
        self.threads.append(th.get_num_threads())
        return True


def test_the_overlapped_backward_pass_computes_exactly_what_the_same_schedule_computes_inline(two_threads) -> None:
    """The worker thread changes when the backward pass runs, not what it computes: a run with it and a run that
    executes the same schedule on the calling thread end with identical parameters (reproducible under a seed)."""
    models = []
    for inline in (False, True):
        model = tiny_model(learning_starts=30, async_update=True, seed=3)
        if inline:
            model._update_pool = InlineExecutor()  # type: ignore[assignment]
        model.learn(80)
        models.append(model)
    threaded, inline = models
    assert threaded._n_updates == inline._n_updates == 50
    for a, b in zip(threaded.policy.parameters(), inline.policy.parameters(), strict=True):
        assert th.equal(a, b)
    np.testing.assert_array_equal(threaded.replay_buffer.actions[:80], inline.replay_buffer.actions[:80])


def test_acting_runs_while_the_update_is_pending_and_learn_returns_with_every_update_applied(two_threads) -> None:
    """At each env step after the warm-up, the step's update is in flight (acting uses the parameters of one update
    earlier); the update is applied before the next one, and learn() applies the last one before it returns."""
    synchronous = tiny_model(learning_starts=20)
    synchronous.learn(50)
    record = Record()
    model = tiny_model(learning_starts=20, async_update=True)
    model.learn(50, callback=record)
    # on_step of env step t (1-based) follows train() of step t - 1: updates from step 21 on, t - 22 of them applied
    assert record.pending == [False] * 21 + [True] * 29
    assert record.n_updates == [0] * 22 + list(range(1, 29))
    assert model._pending_update is None and model._n_updates == synchronous._n_updates == 30
    assert set(record.threads) == {1} and th.get_num_threads() == 2  # half the threads each, restored after learn
    # one update of staleness changes the run: the parameters differ from the synchronous run's
    assert any(not th.equal(a, b) for a, b in zip(model.policy.parameters(), synchronous.policy.parameters(), strict=True))


def test_callbacks_at_the_end_of_training_see_every_update_applied(two_threads) -> None:
    class AtEnd(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_training_end(self) -> None:
            self.pending = self.model._pending_update is not None
            self.n_updates = self.model._n_updates

    callback = AtEnd()
    model = tiny_model(learning_starts=20, async_update=True)
    model.learn(50, callback=callback)
    assert not callback.pending and callback.n_updates == model._n_updates == 30

    class StopAt40(AtEnd):  # a callback that stops training early: the update pending then is applied too
        def _on_step(self) -> bool:
            return self.num_timesteps < 40

    callback = StopAt40()
    model = tiny_model(learning_starts=20, async_update=True)
    model.learn(50, callback=callback)
    assert not callback.pending and callback.n_updates == model._n_updates == 19
    model.learn(10, callback=callback, reset_num_timesteps=False)  # the same callback again
    assert not callback.pending and callback.n_updates == model._n_updates


def test_an_error_in_the_backward_pass_surfaces_from_learn_and_leaves_no_pending_update(monkeypatch) -> None:
    def failing(*args) -> None:
        raise RuntimeError("backward failed on the worker")

    monkeypatch.setattr(dualsmc_module, "_backward_losses", failing)
    model = tiny_model(learning_starts=20, async_update=True)
    with pytest.raises(RuntimeError, match="backward failed on the worker"):
        model.learn(40)
    assert model._pending_update is None


def test_a_model_saved_during_learn_holds_the_parameters_acting_uses_and_loads(tmp_path) -> None:
    class SaveOnce(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 30:
                assert self.model._pending_update is not None
                self.model.save(tmp_path / "mid")
                self.saved = {name: p.detach().clone() for name, p in self.model.policy.named_parameters()}
            return True

    callback = SaveOnce()
    model = tiny_model(learning_starts=20, async_update=True)
    model.learn(40, callback=callback)
    loaded = DualSMC.load(tmp_path / "mid")
    assert loaded.async_update is True and loaded._pending_update is None
    for name, p in loaded.policy.named_parameters():
        assert th.equal(p, callback.saved[name])


def test_changing_hyperparameters_during_learn_applies_the_pending_update_first() -> None:
    class Change(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 30:
                before = self.model._n_updates
                self.model.set_hyperparameters(tau=0.01)
                self.applied = self.model._n_updates - before
                self.pending_after = self.model._pending_update is not None
            return True

    callback = Change()
    model = tiny_model(learning_starts=20, async_update=True)
    model.learn(40, callback=callback)
    assert callback.applied == 1 and not callback.pending_after
    assert model.tau == 0.01 and model._n_updates == 20


@pytest.mark.parametrize("lever", ["async_update", "parallel_update"])
def test_learn_ends_the_update_worker_thread_it_started(two_threads, lever) -> None:
    """The worker thread that runs half of each update lives while learn() runs and is joined when it returns, so a
    process that trains many models (a sweep, the tests) does not keep one idle thread per model."""

    def workers() -> int:
        return sum(thread.name.startswith("dualsmc-update") for thread in threading.enumerate())

    before = workers()
    seen = []

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(workers())
            return True

    model = tiny_model(learning_starts=10, seed=1, **{lever: True})
    model.learn(20, callback=Count())
    assert max(seen) == before + 1  # the worker ran during learn
    assert workers() == before and model._update_pool is None
    model.learn(10, reset_num_timesteps=False)  # and a later learn starts a fresh one
    assert model._n_updates == 20


def test_async_update_must_be_a_bool() -> None:
    with pytest.raises(ValueError, match="async_update"):
        tiny_model(async_update="yes")
