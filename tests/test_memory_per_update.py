"""Memory flat over a long run, per update: ``benchmarks/memory_per_update.py`` measures what each gradient update leaves
live (``tracemalloc``'s growth between two update counts), and the updates leave nothing behind."""

import sys
from pathlib import Path

import pytest
from tiny import tiny_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from memory_per_update import allocation_growth, gc_census


def test_the_growth_per_update_is_what_each_update_leaves_live() -> None:
    kept: list[bytes] = []

    def leaking(n: int) -> None:  # each "update" keeps 1,000 bytes alive and frees what else it made
        for _ in range(n):
            kept.append(bytes(1000))
            _ = [bytes(5000) for _ in range(3)]

    growth = allocation_growth(leaking, warmup=10, counts=[50, 150])
    assert 1000 <= growth["bytes_per_update"] <= 1100  # a bytes object of 1,000 is ~1,033 bytes with its header
    assert growth["bytes_more_after"][150] > growth["bytes_more_after"][50] > 50 * 1000


def test_the_objects_an_update_leaves_are_counted_at_each_count() -> None:
    kept: list[list] = []

    def keeping_a_list(n: int) -> None:  # a gc-tracked object per "update"
        kept.extend([i] for i in range(n))

    growth = allocation_growth(keeping_a_list, warmup=10, counts=[50, 150])
    more = growth["gc_objects_after"][150] - growth["gc_objects_after"][50]
    assert abs(more - 100) <= 2  # (a few objects come and go with the measurement itself)


def test_an_update_that_frees_everything_grows_by_nothing() -> None:
    def freeing(n: int) -> None:
        for _ in range(n):
            _ = [bytes(1000) for _ in range(10)]

    growth = allocation_growth(freeing, warmup=10, counts=[50, 150])
    assert abs(growth["bytes_per_update"]) < 5


@pytest.mark.parametrize("counts", [[100], [0, 10], [20, 10]])
def test_the_counts_must_be_two_or_more_increasing_and_positive(counts: list[int]) -> None:
    with pytest.raises(ValueError, match="increasing positive update counts"):
        allocation_growth(lambda n: None, warmup=0, counts=counts)


def updates_census(model, warmup: int = 30, more: int = 40) -> list[tuple[int, int, int]]:
    """:func:`gc_census` after ``warmup`` updates, and after ``more`` updates twice."""
    model.train(gradient_steps=warmup, batch_size=model.batch_size)
    censuses = [gc_census()]
    for _ in range(2):
        model.train(gradient_steps=more, batch_size=model.batch_size)
        censuses.append(gc_census())
    return censuses


@pytest.mark.parametrize("shared_proposal_pass", [True, False])
def test_dualsmc_updates_leave_no_tensor_and_no_object_behind(shared_proposal_pass: bool) -> None:
    """All networks' losses (Z's and P's in one shared pass of Z's head or in two, T, Q, π, α) and their optimizer
    steps: after a warm-up (in which some one-time objects appear), 40 more updates leave the live tensors, their bytes
    and the garbage collector's objects as they were."""
    model = tiny_model(shared_proposal_pass=shared_proposal_pass, learning_starts=64)
    model.learn(100)  # the buffer past learning_starts, the logger set up
    _, (objects, tensors, size), after = updates_census(model)
    assert after == (objects, tensors, size)


def test_the_census_sees_a_tensor_left_behind() -> None:
    """The check above can fail: a critic that keeps a copy of each output it computes in training leaves one tensor
    (and its bytes) behind per call."""
    model = tiny_model(learning_starts=64)
    model.learn(100)
    kept: list = []
    forward = model.policy.critic.forward

    def keeping(*args, **kwargs):
        out = forward(*args, **kwargs)
        kept.append(out.detach().clone())
        return out

    model.policy.critic.forward = keeping
    model.train(gradient_steps=30, batch_size=model.batch_size)
    objects, tensors, size = gc_census()
    calls = len(kept)
    model.train(gradient_steps=40, batch_size=model.batch_size)
    objects_after, tensors_after, size_after = gc_census()
    assert len(kept) - calls >= 40  # the critic runs at least once per update
    assert tensors_after - tensors == len(kept) - calls and size_after > size and objects_after > objects
