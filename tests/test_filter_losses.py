"""The adversarial filter's losses (eq. 2): Z scores P's proposals once, and each loss trains only its own network."""

import numpy as np
import pytest
import torch as th
from test_image_policy import image_model
from tiny import tiny_model

from sb3_dualsmc import DualSMC
from sb3_dualsmc.dualsmc.dualsmc import _backward, _backward_all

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


def filter_gradients(model: DualSMC, once: bool, seed: int = 5) -> dict[str, th.Tensor | None]:
    """The filter losses' gradients of every policy parameter on one batch (the batch and the draws fixed by ``seed``)."""
    model._score_proposals_once = once
    th.manual_seed(seed)
    np.random.seed(seed)
    data = model.replay_buffer.sample(model.batch_size)
    model.policy.optimizer.zero_grad(set_to_none=True)
    _backward_all(model._filter_losses(data, {}))
    gradients = {name: None if p.grad is None else p.grad.clone() for name, p in model.policy.named_parameters()}
    model.policy.optimizer.zero_grad(set_to_none=True)
    model._score_proposals_once = True
    return gradients


def test_scoring_the_proposals_once_gives_the_gradients_of_two_passes(model: DualSMC) -> None:
    once, twice = filter_gradients(model, once=True), filter_gradients(model, once=False)
    assert once.keys() == twice.keys()
    reached = [name for name, grad in twice.items() if grad is not None]
    assert any(name.startswith("observation_model.") for name in reached)
    assert any(name.startswith("proposer.") for name in reached)
    for name, grad in twice.items():
        if grad is None:
            assert once[name] is None or not once[name].any(), name
        else:
            assert once[name] is not None, name
            th.testing.assert_close(once[name], grad, rtol=1e-4, atol=1e-6, msg=name)
    # and differently drawn batches give different gradients (the comparison can fail)
    other = filter_gradients(model, once=True, seed=6)
    assert not all(th.equal(other[name], grad) for name, grad in once.items() if grad is not None)


def test_the_proposals_go_through_zs_head_once_per_update(model: DualSMC) -> None:
    rows: list[int] = []
    hook = model.policy.observation_model.head.register_forward_hook(
        lambda _m, inputs, _out: rows.append(int(np.prod(inputs[1].shape[:2])))
    )
    try:
        batch, n_k = model.batch_size, N_NEGATIVES
        filter_gradients(model, once=False)
        assert sum(rows) == batch * (1 + 3 * n_k)  # true state, n particles, n proposals detached; n proposals for P
        rows.clear()
        filter_gradients(model, once=True)
        assert sum(rows) == batch * (1 + 2 * n_k)  # true state, n particles; n proposals read by both losses
    finally:
        hook.remove()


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
