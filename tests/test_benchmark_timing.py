"""The speed benchmarks' ``learn`` timing (benchmarks/_results.py): one ``learn`` call, timed from the end of its
warm-up steps to the end of its last step, so that what a call pays once (a compile, ``update_process``'s learner
start, its stop after the last step) is not counted."""

import sys
import time
from pathlib import Path

import pytest
from tiny import tiny_model

from sb3_dualsmc.dualsmc import update_process as update_process_module
from sb3_dualsmc.dualsmc.update_process import InlineLearner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _results import timed_learn


class FakeClock:
    """Seconds that advance with the model's env steps: 1 s per warm-up step, 0.1 s per later one, and 100 s once
    ``learn`` has returned (what a call pays after its last step)."""

    def __init__(self, model, warmup: int) -> None:
        self.model, self.warmup, self.finished = model, warmup, False
        self.start = model.num_timesteps
        self.calls: list = []  # the learn calls made

    def __call__(self) -> float:
        n = self.model.num_timesteps - self.start
        seconds = 1.0 * min(n, self.warmup) + 0.1 * max(0, n - self.warmup)
        return seconds + (100.0 if self.finished else 0.0)


def clocked(model, warmup: int) -> FakeClock:
    clock = FakeClock(model, warmup)
    learn = model.learn

    def learn_once(*args, **kwargs):
        clock.calls.append(args)
        result = learn(*args, **kwargs)
        clock.finished = True
        return result

    model.learn = learn_once
    return clock


def test_learn_is_timed_from_the_end_of_the_warm_up_to_the_end_of_the_last_step_in_one_call() -> None:
    model = tiny_model(learning_starts=5)
    model.learn(5)
    clock = clocked(model, warmup=10)
    rate, wait = timed_learn(model, 10, 20, clock=clock)
    assert len(clock.calls) == 1  # one learn call: update_process starts one learner, not one per part
    assert model.num_timesteps == 5 + 10 + 20
    assert rate == pytest.approx(20 / (20 * 0.1))  # neither the warm-up's 10 s nor the 100 s after the last step
    assert wait is None  # no update_process: nothing waits for a learner


def test_without_warm_up_learn_is_timed_from_its_start() -> None:
    model = tiny_model(learning_starts=5)
    model.learn(5)
    clock = clocked(model, warmup=0)
    rate, _ = timed_learn(model, 0, 20, clock=clock)
    assert rate == pytest.approx(20 / (20 * 0.1))


class LateLearner(InlineLearner):
    """The inline learner, with each update's answer 100 ms late after the first 20 (a learner slower than acting once
    warmed up)."""

    answers = 0

    def _receive(self, expected: str):
        if expected == "update":
            LateLearner.answers += 1
            if LateLearner.answers > 20:
                time.sleep(0.1)
        return super()._receive(expected)


def test_with_update_process_the_actors_wait_is_the_mean_over_the_timed_steps_only(monkeypatch, one_thread) -> None:
    monkeypatch.setitem(update_process_module.LEARNERS, "late", LateLearner)
    LateLearner.answers = 0
    model = tiny_model(learning_starts=0, update_process=True)
    model._learner_kind = "late"
    model.learn(1)
    LateLearner.answers = 0
    _, wait = timed_learn(model, 20, 20)
    # over the timed steps: at least 100 ms but for an answer or two at the window's edge; with the warm-up's 20 prompt
    # answers in the mean it would be about 50 ms plus an update's time
    assert wait is not None and wait >= 85.0
