"""The adversarial filter's losses (eq. 2) each train only their own network: Z's, and P's (not the encoder P reads)."""

import numpy as np
import pytest
import torch as th
from test_image_policy import image_model
from tiny import tiny_model

from sb3_dualsmc import DualSMC
from sb3_dualsmc.dualsmc.dualsmc import _backward

N_NEGATIVES = 4


@pytest.fixture(scope="module", params=["floor", "image"])
def model(request) -> DualSMC:
    """A model with a filled replay buffer: on the floor (vectors), and on images (an encoder that Z and P share)."""
    if request.param == "floor":
        model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=40)
    else:
        model = image_model(discriminator_negatives=N_NEGATIVES, learning_starts=40)
    model.learn(60)
    return model


def test_zs_loss_trains_only_z_and_ps_loss_only_p(model: DualSMC) -> None:
    policy = model.policy
    z_ids = {id(p) for p in policy.observation_model.parameters()}  # (with an image encoder that P reads, Z's)
    p_ids = {id(p) for p in policy.proposer.parameters()} - z_ids
    th.manual_seed(5)
    data = model.replay_buffer.sample(model.batch_size)
    z_term, p_term = model._filter_losses(data, {})
    for term, own in ((z_term, z_ids), (p_term, p_ids)):
        policy.optimizer.zero_grad(set_to_none=True)
        _backward(term)
        trained = {id(p) for p in policy.parameters() if p.grad is not None and p.grad.any()}
        assert trained and trained <= own
    policy.optimizer.zero_grad(set_to_none=True)


def filter_gradients(model: DualSMC, seed: int) -> tuple[dict[str, th.Tensor], dict[str, list[float]], th.Tensor]:
    """The filter losses' gradients (by parameter name), their logged values, and the global RNG's next draw, from
    one sampled batch under ``seed``."""
    policy = model.policy
    th.manual_seed(seed)
    np.random.seed(seed)  # (the replay buffer samples with NumPy)
    data = model.replay_buffer.sample(model.batch_size)
    logs: dict[str, list[float]] = {}
    policy.optimizer.zero_grad(set_to_none=True)
    for term in model._filter_losses(data, logs):
        _backward(term)
    grads = {name: p.grad.clone() for name, p in policy.named_parameters() if p.grad is not None}
    policy.optimizer.zero_grad(set_to_none=True)
    return grads, logs, th.rand(1)


@pytest.mark.parametrize("kwargs", [{}, {"discriminator_uniform_negatives": 3}, {"proposer_loss": "l2"}])
def test_compiled_filter_losses_give_the_eager_gradients_from_the_same_draws(kwargs) -> None:
    """compile_filter_losses: the same losses, the same gradient of each parameter (to float rounding) and the same
    number of draws from the global RNG as eager, with the sign-backward ReLU inside the graph."""
    model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=40, **kwargs)
    model.learn(50)
    eager_grads, eager_logs, eager_next = filter_gradients(model, 7)
    model.compile_filter_losses = True
    grads, logs, next_draw = filter_gradients(model, 7)
    assert model._compiled_filter_losses is not None  # (it ran compiled)
    assert th.equal(next_draw, eager_next)
    assert set(grads) == set(eager_grads) and grads  # the same parameters trained: Z's and P's
    for name, grad in grads.items():
        th.testing.assert_close(grad, eager_grads[name], rtol=1e-4, atol=1e-6, msg=name)
    assert logs.keys() == eager_logs.keys()
    for key in logs:
        assert logs[key] == pytest.approx(eager_logs[key], rel=1e-5)


def test_compiled_filter_losses_refuse_dict_observations() -> None:
    model = image_model(discriminator_negatives=N_NEGATIVES, learning_starts=10, compile_filter_losses=True)
    with pytest.raises(ValueError, match="compile_filter_losses supports flat"):
        model.learn(12)


def test_a_seeded_run_with_compiled_filter_losses_is_reproducible_and_trains_the_filter(tmp_path) -> None:
    runs = []
    for _ in range(2):
        model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=20, compile_filter_losses=True)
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
    assert loaded.compile_filter_losses is True and loaded._compiled_filter_losses is None


def test_the_learner_compiles_the_filter_losses_when_the_model_does() -> None:
    model = tiny_model(
        discriminator_negatives=N_NEGATIVES, learning_starts=20, compile_filter_losses=True, update_process=True
    )
    model._learner_kind = "inline"  # (the learner process's core, built from the saved model in this process)
    record = []
    model.learn(25, callback=lambda *_: record.append(model._learner) or True)
    core = next(learner for learner in record if learner is not None).core
    assert core.model.compile_filter_losses is True and core.model._compiled_filter_losses is not None


def test_compile_filter_losses_is_validated() -> None:
    with pytest.raises(ValueError, match="compile_filter_losses must be True or False"):
        tiny_model(compile_filter_losses="yes")
