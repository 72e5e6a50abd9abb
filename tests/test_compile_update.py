"""``compile_update``: the gradient update's losses through ``torch.compile`` give eager's gradients from eager's draws."""

import contextvars
import sys
from pathlib import Path

import pytest
import torch as th
from test_image_policy import image_model
from tiny import tiny_model

from sb3_dualsmc import DualSMC

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from shared_pass_gradients import loss_gradients

N_NEGATIVES = 4


CASES = [
    ("filter", {}),
    ("filter", {"discriminator_uniform_negatives": 3}),
    ("filter", {"proposer_loss": "l2"}),
    ("rl", {}),
    ("rl", {"planner": "smcp"}),
]


@pytest.mark.parametrize("part, kwargs", CASES)
def test_compiled_losses_give_the_eager_gradients_from_the_same_draws(part, kwargs) -> None:
    """compile_update: the same losses, the same gradient of each parameter (to float rounding) and the same
    draws from the global RNG as eager, with the sign-backward ReLU inside the graph."""
    model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=40, **kwargs)
    model.learn(50)
    eager_grads, eager_logs, eager_next = loss_gradients(model, 7, part)
    model.compile_update = True
    grads, logs, next_draw = loss_gradients(model, 7, part)
    compiled = model._compiled_filter_losses if part == "filter" else model._compiled_rl_losses
    assert compiled is not None  # (it ran compiled)
    assert th.equal(next_draw, eager_next)
    assert set(grads) == set(eager_grads) and grads  # the same parameters trained
    for name, grad in grads.items():
        th.testing.assert_close(grad, eager_grads[name], rtol=1e-4, atol=1e-6, msg=name)
    assert logs.keys() == eager_logs.keys()
    for key in logs:
        assert logs[key] == pytest.approx(eager_logs[key], rel=1e-5)


def test_compiled_filter_losses_refuse_dict_observations() -> None:
    model = image_model(discriminator_negatives=N_NEGATIVES, learning_starts=10, compile_update=True)
    with pytest.raises(ValueError, match="compile_update supports flat"):
        model.learn(12)


def test_a_seeded_run_with_a_compiled_update_is_reproducible_and_trains_the_filter(tmp_path) -> None:
    runs = []
    for _ in range(2):
        model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=20, compile_update=True)
        start = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
        model.learn(30)
        runs.append(model)
    first, second = runs
    assert first._compiled_filter_losses is not None
    for (name, a), b in zip(first.policy.named_parameters(), second.policy.parameters(), strict=True):
        assert th.equal(a, b), name
    moved = {name for name, p in second.policy.named_parameters() if not th.equal(p, start[name])}
    assert any(name.startswith("observation_model.") for name in moved)
    assert any(name.startswith("proposer.") for name in moved)
    # saved as a setting; the compiled function is not saved
    first.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip")
    assert loaded.compile_update is True and loaded._compiled_filter_losses is None


def test_the_learner_compiles_the_filter_losses_when_the_model_does() -> None:
    model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=20, compile_update=True, update_process=True)
    model._learner_kind = "inline"  # (the learner process's core, built from the saved model in this process)
    record = []
    model.learn(25, callback=lambda *_: record.append(model._learner) or True)
    core = next(learner for learner in record if learner is not None).core
    assert core.model.compile_update is True and core.model._compiled_filter_losses is not None


def test_compiled_updates_leave_the_threads_context_as_it_was() -> None:
    """Memory stays flat over a long run: every compiled update enters the same ``allow_rnn`` patch, where a new one per
    call would set a new ContextVar in the thread's context each time (about 200 bytes an update, for good)."""
    model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=20, compile_update=True)
    model.learn(22)
    before = len(contextvars.copy_context())
    model.train(5, 16)
    assert len(contextvars.copy_context()) == before


def test_compile_update_is_validated() -> None:
    with pytest.raises(ValueError, match="compile_update must be True or False"):
        tiny_model(compile_update="yes")


def test_the_networks_relu_has_relus_gradient_inside_a_compiled_graph() -> None:
    """networks.ReLU's backward inside a compiled graph (grad · sign(out)) is ReLU's, exactly, zeros and negatives
    included; eager it is nn.ReLU."""
    from sb3_dualsmc.common.networks import ReLU

    x = th.tensor([-2.0, -0.5, 0.0, 0.25, 3.0]).repeat(4)
    weights = th.arange(x.numel(), dtype=th.float32)

    def loss(module, x):
        return (module(x) * weights).sum()

    grads = []
    for module, fn in ((th.nn.ReLU(), loss), (ReLU(), th.compile(loss, dynamic=False))):
        leaf = x.clone().requires_grad_(True)
        fn(module, leaf).backward()
        grads.append(leaf.grad)
    assert th.equal(grads[0], grads[1]) and th.equal(grads[1] != 0, x > 0)
    assert th.equal(ReLU()(x), th.relu(x))
