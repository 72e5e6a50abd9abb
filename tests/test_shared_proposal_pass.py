"""
``shared_proposal_pass``: P's adversarial loss reads Z's own pass over the proposals (eq. 2), with the gradients of
the two separate passes: Z's loss trains Z and not P, P's loss trains P and not Z.
"""

import pytest
import torch as th
import torch.nn.functional as F
from test_compile_update import N_NEGATIVES, loss_gradients
from test_image_policy import image_model
from tiny import tiny_model

from sb3_dualsmc.common.networks import SplitInputMLP, frozen_call, mlp

START, STOP = 9, 17  # the second stream's pairs, of 25


def two_passes(head: SplitInputMLP, a: th.Tensor, b: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """What ``two_stream`` stands for: every pair as data for the first output, a frozen head for the second."""
    return head(a, b.detach()), frozen_call(head, a.detach(), b[:, START:STOP])


def one_pass(head: SplitInputMLP, a: th.Tensor, b: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    return head.two_stream(a, b, START, STOP)


def outputs_and_gradients(passes, head, a, b, autocast: bool = False) -> list[th.Tensor]:
    """Both outputs, then the gradient of every parameter, of ``a`` and of ``b``, for two losses shaped like Z's and P's."""
    head.zero_grad(set_to_none=True)
    a.grad = b.grad = None
    with th.autocast("cpu", dtype=th.bfloat16, enabled=autocast):
        out_all, out_stream = passes(head, a, b)
    out_all = out_all.float()  # Z's loss: the first START pairs scored high, the rest (the stream among them) low
    discriminator = -(F.logsigmoid(out_all[:, :START]).mean() + F.logsigmoid(-out_all[:, START:]).mean())
    fooled = -F.logsigmoid(out_stream.float()).mean()
    (discriminator + fooled).backward()
    return [out_all.detach(), out_stream.detach().float(), *(p.grad for p in head.parameters()), a.grad, b.grad]


def head_and_inputs(output_bias: float = 0.0) -> tuple[SplitInputMLP, th.Tensor, th.Tensor]:
    th.manual_seed(0)
    head = SplitInputMLP(16, 2, [32, 32, 32], 1)
    with th.no_grad():
        head.rest[1][-1].bias.fill_(output_bias)
    return head, th.randn(5, 16, requires_grad=True), th.randn(5, 25, 2, requires_grad=True)


@pytest.mark.parametrize("output_bias", [0.0, -90.0, 90.0])
def test_one_pass_gives_the_two_passes_outputs_and_gradients(output_bias) -> None:
    """Near 0 and where the logistic losses saturate (a logit of ±90: one loss's gradient underflows to 0 and the
    other's is full): the weights and ``a`` get the first loss's gradient only, ``b``'s stream pairs the second's."""
    head, a, b = head_and_inputs(output_bias)
    expected = outputs_and_gradients(two_passes, head, a, b)
    got = outputs_and_gradients(one_pass, head, a, b)
    assert len(got) == len(expected) == 13  # 2 outputs, 9 parameters, a, b
    for g, e in zip(got, expected, strict=True):
        assert th.isfinite(g).all()
        th.testing.assert_close(g, e, rtol=1e-5, atol=1e-7)
    if output_bias == -90.0:  # Z's loss has saturated there, P's has not: P's gradient survives at full size
        assert b.grad[:, START:STOP].abs().max() > 1e-3


@pytest.mark.parametrize("output", [0, 1])
def test_each_output_trains_only_its_own_side(output) -> None:
    """Z's side (the first output) trains the head and ``a``, never ``b``; P's side (the second) reaches only the
    stream's pairs of ``b``, never the head or ``a``."""
    head, a, b = head_and_inputs()
    head.two_stream(a, b, START, STOP)[output].float().pow(2).sum().backward()
    trained = [p.grad is not None and bool(p.grad.any()) for p in head.parameters()]
    if output == 0:
        assert all(trained) and a.grad.abs().sum() > 0 and not b.grad.any()
    else:
        assert not any(trained) and not a.grad.any()
        assert b.grad[:, START:STOP].abs().min() > 0 and not b.grad[:, :START].any() and not b.grad[:, STOP:].any()


def test_one_pass_under_bfloat16_autocast_agrees_with_two_passes_to_bfloat16_rounding() -> None:
    head, a, b = head_and_inputs()
    expected = outputs_and_gradients(two_passes, head, a, b, autocast=True)
    got = outputs_and_gradients(one_pass, head, a, b, autocast=True)
    for g, e in zip(got, expected, strict=True):
        assert g.dtype == e.dtype
        th.testing.assert_close(g, e, rtol=2e-2, atol=2e-2 * float(e.abs().max()))


def test_two_stream_refuses_heads_it_cannot_route() -> None:
    head, a, b = head_and_inputs()
    head.rest[1] = mlp(32, [32], 3)  # three outputs per pair: no per-row scalar gradient to route
    with pytest.raises(ValueError, match="one output"):
        head.two_stream(a, b, START, STOP)
    head, a, b = head_and_inputs()
    with pytest.raises(ValueError, match="not within"):
        head.two_stream(a, b, 20, 30)


def gradients_both_ways(model, seed: int) -> tuple[tuple, tuple]:
    """``loss_gradients`` from the same draws with the two passes, then with the shared pass."""
    model.shared_proposal_pass = False
    separate = loss_gradients(model, seed)
    model.shared_proposal_pass = True
    return separate, loss_gradients(model, seed)


def assert_same_gradients(shared: dict, separate: dict, atol: float = 1e-6, atol_of_largest: float = 0.0) -> None:
    """Every parameter trained by both, with the same gradient (``atol`` plus ``atol_of_largest`` × its largest entry)."""
    assert set(shared) == set(separate)
    for name, grad in shared.items():
        tolerance = atol + atol_of_largest * separate[name].abs().max().item()
        th.testing.assert_close(grad, separate[name], rtol=1e-4, atol=tolerance, msg=name)


@pytest.mark.parametrize("compile_update", [False, True])
@pytest.mark.parametrize("kwargs", [{}, {"discriminator_uniform_negatives": 3}])
def test_the_filter_losses_train_every_network_as_two_passes_do(compile_update, kwargs) -> None:
    """The update's gradient of every parameter (Z's encoder and head, P) and the logged losses are those of the
    separate passes, eager and compiled (the proposals sit between the particles and the uniform negatives)."""
    model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=40, **kwargs)
    model.learn(50)
    model.compile_update = compile_update  # (only the filter's losses are compiled, after an eager learn: faster)
    (separate, separate_logs, separate_next), (shared, shared_logs, shared_next) = gradients_both_ways(model, 7)
    assert (model._compiled_filter_losses is not None) == compile_update  # (it ran compiled where asked)
    assert th.equal(shared_next, separate_next)  # the same draws
    assert any(name.startswith("proposer.") for name in shared) and any(".head." in name for name in shared)
    assert_same_gradients(shared, separate)
    assert shared_logs.keys() == separate_logs.keys() == {"observation_loss", "proposer_loss"}
    for key in shared_logs:
        assert shared_logs[key] == pytest.approx(separate_logs[key], rel=1e-5)


def test_at_the_papers_sizes_the_gradients_are_the_two_passes() -> None:
    """The zoo's floor entry (K = 100, 256-wide networks, batch 64) at 8 + 8 negatives: every parameter's gradient, after
    a few updates, is the two passes' to float rounding (the curves of either setting then differ only by rounding)."""
    from sb3_dualsmc import DualSMC, zoo

    kwargs = zoo.constructor_kwargs(zoo.algorithm_entry(zoo.ALGO, "FloorPositioning-v0"), 2)
    model = DualSMC(
        "MlpPolicy", "FloorPositioning-v0", seed=0, **{**kwargs, "discriminator_negatives": 8, "learning_starts": 64}
    )
    assert model.n_particles == 100 and model.batch_size == 64
    model.learn(70)
    (separate, separate_logs, _), (shared, shared_logs, _) = gradients_both_ways(model, 3)
    assert len(shared) > 20
    assert_same_gradients(shared, separate, atol=0.0, atol_of_largest=1e-5)
    for key in shared_logs:
        assert shared_logs[key] == pytest.approx(separate_logs[key], rel=1e-5)


def test_with_an_image_encoder_shared_by_z_and_p_the_gradients_are_the_two_passes() -> None:
    model = image_model(discriminator_negatives=N_NEGATIVES, learning_starts=10)
    model.learn(12)
    (separate, *_), (shared, *_) = gradients_both_ways(model, 3)
    assert_same_gradients(shared, separate)


def test_shared_proposal_pass_is_validated() -> None:
    with pytest.raises(ValueError, match="shared_proposal_pass must be True or False"):
        tiny_model(shared_proposal_pass="yes")


def test_the_benchmark_on_a_saved_run_finds_the_two_passes_gradients(tmp_path, monkeypatch) -> None:
    """``benchmarks/shared_pass_gradients.py`` on a run folder (model and replay buffer, as floor_positioning.py saves
    them): the same gradients both ways, and its comparison sees a difference where there is one."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import shared_pass_gradients

    model = tiny_model(discriminator_negatives=N_NEGATIVES, learning_starts=40)
    model.learn(60)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "replay_buffer.pkl")
    out = tmp_path / "gradients.json"
    argv = ["shared_pass_gradients.py", "--run-dir", str(tmp_path), "--draws", "2", "--label", "tiny", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    shared_pass_gradients.main()
    result = json.loads(out.read_text())["tiny"]
    assert result["env_steps"] == 60 and len(result["rows"]) == 2
    assert result["worst_relative"] < 1e-5 and result["min_cosine"] > 1 - 1e-9
    grads = {"w": th.tensor([1.0, -2.0]), "b": th.tensor([0.5])}
    assert shared_pass_gradients.compare(grads, grads)["worst_relative"] == 0.0
    changed = shared_pass_gradients.compare(grads, {**grads, "w": th.tensor([1.0, -2.2])})
    assert changed["worst_parameter"] == "w" and changed["worst_relative"] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="different parameters"):
        shared_pass_gradients.compare(grads, {"w": grads["w"]})
