"""
Does a hand-written backward pass for the split first layer of Z's and P's heads pay? A probe, not a package option
(session 24: it did not pay clearly enough, and was taken out of the package again).

``SplitInputMLP``'s first layer on its pairs is h_a + b W_bᵀ, with b a 2-D state (Z's head) or P's noise. Autograd's
backward of ``nn.Linear`` forms W_b's gradient as the narrow product gᵀ b (256 × 2112 @ 2112 × 2) and b's as g W_b
with W_b row-major; alone, on the AVX2 EPYC at one thread, those take 1.44 ms and 0.75 ms, against 0.11 and 0.14 ms
as (bᵀ g)ᵀ and with W_b column-major (``--rounds 0``). This probe measures what that is worth inside one gradient
update at the paper's floor-positioning sizes (K = 100, N = 30, M = 3, H = 10, batch 64, one env,
``discriminator_negatives=16``), alternating in one process, in rounds of ``--updates`` updates, between three
versions of ``SplitInputMLP.forward``:

- ``autograd``: the package's (autograd differentiates h_a + Linear(b));
- ``own_backward``: the same forward values, the backward above;
- ``fused``: the forward as one ``baddbmm`` (h_a as its added term, no separate pass over the output), the same
  backward (values differ from the package's by float rounding).

    python benchmarks/split_layer_backward.py [--threads 1] [--rounds 10] [--label NAME]
        [--out benchmarks/results/split_layer_backward.json]

Before timing, it checks on Z's head that every variant's gradients equal autograd's (float32, to 1e-4), and times
the two gradient products alone in both forms (``--rounds 0``: only that). Prints and stores every round's median
update time (ms) per variant, the medians over rounds, and the products' times.
"""

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

import torch as th
from _results import RESULTS_DIR, paper_sizes_model, run_stamp, timed, write_labelled

from sb3_dualsmc.common.networks import SplitInputMLP


def _backward(ctx: Any, grad: th.Tensor) -> tuple[th.Tensor | None, th.Tensor | None, th.Tensor | None]:
    """Gradients of h_a + b W_bᵀ with wide-output products, each in its input's dtype."""
    b, weight_b = ctx.saved_tensors
    grad_2d = grad.reshape(-1, weight_b.shape[0])
    grad_h_a = grad.sum(1) if ctx.needs_input_grad[0] else None
    grad_b = grad_w = None
    if ctx.needs_input_grad[1]:  # g W_b, with W_b held column-major
        weight_col = weight_b.to(grad.dtype).t().contiguous().t()
        grad_b = (grad_2d @ weight_col).view(b.shape).to(b.dtype)
    if ctx.needs_input_grad[2]:  # (bᵀ g)ᵀ: a wide (dim_b, hidden) product, transposed
        grad_w = (b.reshape(-1, weight_b.shape[1]).to(grad.dtype).t() @ grad_2d).t().to(weight_b.dtype).contiguous()
    return grad_h_a, grad_b, grad_w


def _save(ctx: Any, inputs: tuple[th.Tensor, th.Tensor, th.Tensor], output: th.Tensor) -> None:
    ctx.save_for_backward(inputs[1], inputs[2])


class OwnBackward(th.autograd.Function):
    """h_a + Linear(b) forward (the package's values), :func:`_backward` backward."""

    @staticmethod
    def forward(h_a: th.Tensor, b: th.Tensor, weight_b: th.Tensor) -> th.Tensor:
        return h_a.unsqueeze(1) + th.nn.functional.linear(b, weight_b)

    setup_context = staticmethod(_save)
    backward = staticmethod(_backward)


class FusedForward(th.autograd.Function):
    """One ``baddbmm`` forward, :func:`_backward` backward."""

    @staticmethod
    def forward(h_a: th.Tensor, b: th.Tensor, weight_b: th.Tensor) -> th.Tensor:
        weight_t = weight_b.t()
        return th.baddbmm(h_a.unsqueeze(1), b, weight_t.expand(b.shape[0], *weight_t.shape))

    setup_context = staticmethod(_save)
    backward = staticmethod(_backward)


PACKAGE_FORWARD = SplitInputMLP.forward


def _with(function: type[th.autograd.Function]) -> Any:
    def forward(self: SplitInputMLP, a: th.Tensor, b: th.Tensor) -> th.Tensor:
        if not th.is_grad_enabled():
            return PACKAGE_FORWARD(self, a, b)
        return self.rest(function.apply(self.first_a(a), b, self.first_b.weight))

    return forward


VARIANTS = {"autograd": PACKAGE_FORWARD, "own_backward": _with(OwnBackward), "fused": _with(FusedForward)}


def check_gradients(head: SplitInputMLP, features: th.Tensor, states: th.Tensor) -> None:
    """Every variant's gradients (parameters and the states) equal autograd's on ``head``."""
    grads = {}
    for name, forward in VARIANTS.items():
        head.zero_grad()
        x = states.clone().requires_grad_(True)
        (forward(head, features, x) ** 2).sum().backward()
        grads[name] = [p.grad.clone() for p in head.parameters()] + [x.grad]
    for name, values in grads.items():
        for got, expected in zip(values, grads["autograd"], strict=True):
            th.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5, msg=f"{name}'s gradients differ from autograd's")
    head.zero_grad()


def narrow_products_ms(rows: int = 2112, dim_b: int = 2, hidden: int = 256) -> dict[str, float]:
    """Z's first-layer gradients alone (a (rows, dim_b) input, ``hidden`` units), in autograd's forms and in
    :func:`_backward`'s: median milliseconds of each."""
    b, grad, weight = th.randn(rows, dim_b), th.randn(rows, hidden), th.randn(hidden, dim_b)
    weight_col = weight.t().contiguous().t()
    return {
        "weight_grad_autograd_form_ms": timed(lambda: grad.t() @ b, 300),  # gᵀ b, a (hidden, dim_b) output
        "weight_grad_transposed_ms": timed(lambda: (b.t() @ grad).t(), 300),  # (bᵀ g)ᵀ
        "input_grad_autograd_form_ms": timed(lambda: grad @ weight, 300),  # W_b row-major
        "input_grad_column_major_ms": timed(lambda: grad @ weight_col, 300),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--updates", type=int, default=40, help="timed updates per round")
    parser.add_argument("--kwargs", default='{"discriminator_negatives": 16}', help="DualSMC arguments as JSON")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(RESULTS_DIR / "split_layer_backward.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    kwargs = json.loads(args.kwargs)
    model = paper_sizes_model(1, args.seed, kwargs)
    head = model.policy.observation_model.head
    check_gradients(head, th.randn(64, head.first_a.in_features), th.randn(64, 33, head.first_b.in_features))
    products = narrow_products_ms()
    rounds: dict[str, list[float]] = {name: [] for name in VARIANTS}
    try:
        for _ in range(args.rounds):
            for name, forward in VARIANTS.items():
                SplitInputMLP.forward = forward  # type: ignore[method-assign]
                rounds[name].append(round(timed(lambda: model.train(1, 64), args.updates), 2))
    finally:
        SplitInputMLP.forward = PACKAGE_FORWARD  # type: ignore[method-assign]
    results: dict[str, Any] = {f"{name}_ms": statistics.median(values) for name, values in rounds.items() if values}
    results["rounds_ms"] = rounds
    results.update(products)
    if args.rounds:
        for name in ("own_backward", "fused"):
            pairs = zip(rounds[name], rounds["autograd"], strict=True)
            results[f"{name}_faster_in_rounds"] = sum(ours < theirs for ours, theirs in pairs)
    results.update(run_stamp(args.seed))
    results["kwargs"] = kwargs
    write_labelled(results, args.label, Path(args.out))


if __name__ == "__main__":
    main()
