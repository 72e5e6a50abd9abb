"""
The split first layer of Z's and P's heads (:class:`SplitInputMLP`): the concatenated layer's function, and a
backward pass of its own (wide-output matrix products) that gives autograd's gradients.
"""

import pytest
import torch as th
from torch import nn

from sb3_dualsmc.common.networks import SplitInputMLP, _SplitFirstLayer


def _reference(mlp: SplitInputMLP, a: th.Tensor, b: th.Tensor) -> th.Tensor:
    """The same network as ``nn.Linear`` on the concatenation [a, b] of every pair, then the rest."""
    weight = th.cat([mlp.first_a.weight, mlp.first_b.weight], dim=1)
    pairs = th.cat([a.unsqueeze(1).expand(-1, b.shape[1], -1), b], dim=-1)
    return mlp.rest(nn.functional.linear(pairs, weight, mlp.first_a.bias))


def test_the_split_first_layer_is_the_first_layer_on_the_concatenated_input():
    th.manual_seed(0)
    mlp = SplitInputMLP(dim_a=6, dim_b=2, hidden=[16, 16], output_dim=1)
    a, b = th.randn(4, 6), th.randn(4, 9, 2)
    expected = _reference(mlp, a, b)
    th.testing.assert_close(mlp(a, b), expected, rtol=1e-5, atol=1e-6)  # through the autograd function
    with th.inference_mode():  # without a graph: the plain layers
        th.testing.assert_close(mlp(a, b), expected.detach(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("dim_b", [2, 40])
def test_the_split_first_layers_backward_passes_gradcheck_in_float64(dim_b):
    th.manual_seed(1)
    h_a = th.randn(3, 5, dtype=th.float64, requires_grad=True)
    b = th.randn(3, 7, dim_b, dtype=th.float64, requires_grad=True)
    weight = th.randn(5, dim_b, dtype=th.float64, requires_grad=True)
    assert th.autograd.gradcheck(_SplitFirstLayer.apply, (h_a, b, weight))


def _gradients(mlp: SplitInputMLP, a: th.Tensor, b: th.Tensor, forward, passes: int = 1) -> list[th.Tensor]:
    """The gradients of Σ out², accumulated over ``passes`` backward passes."""
    mlp.zero_grad()
    b = b.clone().requires_grad_(True)
    for _ in range(passes):
        (forward(mlp, a, b) ** 2).sum().backward()
    return [mlp.first_a.weight.grad, mlp.first_a.bias.grad, mlp.first_b.weight.grad, b.grad]


def test_every_gradient_equals_autograds_of_the_concatenated_layer_in_float32():
    th.manual_seed(2)
    mlp = SplitInputMLP(dim_a=64, dim_b=2, hidden=[256, 256], output_dim=1)
    a, b = th.randn(64, 64), th.randn(64, 33, 2)
    ours = _gradients(mlp, a, b, SplitInputMLP.forward, passes=2)
    reference = _gradients(mlp, a, b, _reference, passes=2)
    for got, expected in zip(ours, reference, strict=True):
        th.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)


def test_under_bfloat16_autocast_the_gradients_keep_their_inputs_dtypes_and_autocasts_values():
    th.manual_seed(3)
    mlp = SplitInputMLP(dim_a=8, dim_b=2, hidden=[32], output_dim=1)
    a, b = th.randn(4, 8), th.randn(4, 5, 2)
    results = []
    for forward in (SplitInputMLP.forward, _reference):
        with th.autocast("cpu", dtype=th.bfloat16):
            grads = _gradients(mlp, a, b, forward)
        assert all(g.dtype == th.float32 for g in grads)
        results.append(grads)
    for got, expected in zip(*results, strict=True):
        th.testing.assert_close(got, expected, rtol=2e-2, atol=2e-2)


def test_a_frozen_weight_gets_no_gradient_and_a_state_without_grad_none():
    th.manual_seed(4)
    mlp = SplitInputMLP(dim_a=3, dim_b=2, hidden=[8], output_dim=1).requires_grad_(False)
    b = th.randn(2, 4, 2, requires_grad=True)
    mlp(th.randn(2, 3), b).sum().backward()
    assert mlp.first_b.weight.grad is None and b.grad is not None and b.grad.shape == b.shape
    with th.inference_mode():
        out = mlp(th.randn(2, 3), th.randn(2, 4, 2))
    assert out.shape == (2, 4, 1) and not out.requires_grad
