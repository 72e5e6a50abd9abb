"""The adversarial filter's losses (eq. 2) each train only their own network: Z's, and P's (not the encoder P reads)."""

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
    """With a pass of Z's head for each loss (``shared_proposal_pass=False``: two terms; the shared pass is checked
    against these gradients in test_shared_proposal_pass.py)."""
    model.shared_proposal_pass = False
    try:
        check_each_term_trains_its_own_network(model)
    finally:
        model.shared_proposal_pass = True


def check_each_term_trains_its_own_network(model: DualSMC) -> None:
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
