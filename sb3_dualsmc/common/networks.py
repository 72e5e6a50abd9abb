"""
The five networks of DualSMC (paper, Table "Network details"; REFERENCE.md section 4).

Each network is an ``nn.Module`` that knows nothing about SB3 or about how it is trained:

- :class:`ObservationModel` Z_θ(o_t, s): an observation encoder with an LSTM over the episode's observations and a
  head that scores a particle state against the encoded observation (a discriminator logit; log Z = log σ(logit));
- :class:`Proposer` P_φ(o_t, ε): proposes particle states from an observation and Gaussian noise;
- :class:`TransitionModel` T_ψ(s, a): a Gaussian residual dynamics model s' = s + μ + σ ε, plus a reward head r(s, a)
  (Algorithm 2, line 6: "ŝ_{i+1}, r_i ~ T_ψ(ŝ_i, a_i)");
- :class:`TwinCritic` Q_ω(s, a): two Q-networks evaluated in one batched matrix product;
- :class:`BeliefActor` π_ρ(a | top-M particles, belief mean): a tanh-squashed Gaussian policy on the belief.

All state inputs go through :class:`StateNormalizer`, which maps a bounded state space to [-1, 1].
"""

import copy
import itertools
import math
from functools import cache
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_dualsmc.common import generators as gen

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


@cache
def allow_rnn() -> Any:
    """
    The ``torch._dynamo.config.patch(allow_rnn=True)`` under which a compiled function that runs Z's LSTM step is
    called (the step reads an ``nn.LSTM``'s parameters, not its forward, which dynamo traces only with ``allow_rnn``).
    One patch serves every call: each new patch object sets a ContextVar of its own in the calling thread's context,
    which keeps it for good: about 200 bytes per call, a slow leak at one call per gradient update or env step.
    """
    return th._dynamo.config.patch(allow_rnn=True)


def _relu_backward(grad: th.Tensor, out: th.Tensor, compiled: bool) -> th.Tensor:
    """ReLU's backward from its output: eager's fused kernel, or grad · sign(out) inside a compiled graph (whose
    partitioner would otherwise save the boolean mask, which inductor's CPU code stores slowly: :class:`ReLU`)."""
    return grad * th.sign(out) if compiled else th.ops.aten.threshold_backward(grad, out, 0)


class _SignBackwardReLU(th.autograd.Function):
    """max(x, 0) whose backward is grad · sign(out): the same gradient as ReLU's (the sign of a ReLU output is 0 or
    1), computed from the saved float output instead of a saved boolean mask."""

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:
        out = x.clamp_min(0)
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:
        (out,) = ctx.saved_tensors
        return _relu_backward(grad, out, compiled=True)


def relu(x: th.Tensor) -> th.Tensor:
    """``torch.relu``, with the backward of :class:`ReLU` inside a compiled graph that records gradients."""
    if th.compiler.is_compiling() and th.is_grad_enabled():
        return _SignBackwardReLU.apply(x)
    return th.relu(x)


class ReLU(nn.ReLU):
    """
    ``nn.ReLU``, except inside a ``torch.compile`` graph that records gradients: there its backward multiplies by
    sign(out) (:class:`_SignBackwardReLU`, the same gradient). ReLU's own backward saves a boolean mask, which the C++
    that inductor generates for CPUs stores ~20× slower than eager (262,144 floats: 2,992 µs against 118;
    docs/results.md, session 20), enough to make a compiled update slower than eager. Eager, and without gradients,
    it is ``nn.ReLU``.
    """

    def forward(self, x: th.Tensor) -> th.Tensor:
        return relu(x)


class OutputLinear(nn.Linear):
    """
    An ``nn.Linear`` that always computes in float32, also inside a reduced-precision ``torch.autocast`` region: the
    hidden layers may run in bfloat16, but the outputs (Q-values of ±100, logits, log-stds) keep float32 resolution
    (bfloat16 resolves only steps of 0.5 at 100). Same parameters and state dict as ``nn.Linear``.
    """

    def forward(self, x: th.Tensor) -> th.Tensor:
        with th.autocast(x.device.type, enabled=False):
            return super().forward(x.float())


def mlp(input_dim: int, hidden: list[int], output_dim: int, activation: type[nn.Module] = ReLU) -> nn.Sequential:
    """
    A fully connected network ``input -> hidden[0] -> ... -> hidden[-1] -> output`` with ``activation`` between layers.

    :param input_dim: size of the input vector
    :param hidden: widths of the hidden layers
    :param output_dim: size of the output vector
    :param activation: activation class used after every hidden layer
    """
    layers: list[nn.Module] = []
    last = input_dim
    for width in hidden:
        layers += [nn.Linear(last, width), activation()]
        last = width
    layers.append(OutputLinear(last, output_dim))
    return nn.Sequential(*layers)


class SplitInputMLP(nn.Module):
    """
    ``mlp(dim_a + dim_b, hidden, output)`` on the concatenation [a, b], with the first layer split into W_a a + W_b b.

    When one ``a`` is paired with many ``b`` (an observation's feature with K particles), ``W_a a`` is computed once
    per ``a`` instead of once per pair: the same function, with the first layer's cost on the pairs cut to dim_b.

    :param dim_a: size of the shared input
    :param dim_b: size of the per-pair input
    :param hidden: hidden widths (at least one)
    :param output_dim: output size
    """

    def __init__(self, dim_a: int, dim_b: int, hidden: list[int], output_dim: int) -> None:
        super().__init__()
        if not hidden:
            raise ValueError("SplitInputMLP needs at least one hidden layer")
        self.first_a = nn.Linear(dim_a, hidden[0])
        self.first_b = nn.Linear(dim_b, hidden[0], bias=False)
        self.rest = nn.Sequential(ReLU(), mlp(hidden[0], hidden[1:], output_dim))

    def forward(self, a: th.Tensor, b: th.Tensor) -> th.Tensor:
        """
        :param a: shared inputs, shape (B, dim_a)
        :param b: per-pair inputs, shape (B, P, dim_b)
        :return: outputs for each pair, shape (B, P, output_dim)
        """
        return self.rest(self.first_a(a).unsqueeze(1) + self.first_b(b))

    def two_stream(self, a: th.Tensor, b: th.Tensor, start: int, stop: int) -> tuple[th.Tensor, th.Tensor]:
        """
        ``self(a, b)`` read by two losses in one pass: what ``(self(a, b.detach()), frozen_call(self, a.detach(),
        b[:, start:stop]))`` computes, with one forward and one backward pass through the layers instead of two
        (:class:`_TwoStreamHead`). So a loss on the first output trains the network (and ``a``) with every pair as
        data, and a loss on the second reaches only ``b[:, start:stop]``, as if the network were frozen.

        Paper eq. 2: Z's loss scores P's proposals as negatives (trains Z, not P) while P's loss scores the same
        proposals to fool Z (trains P, not Z); this is the pass both losses share (``shared_proposal_pass``).

        :param a: shared inputs, shape (B, dim_a)
        :param b: per-pair inputs, shape (B, P, dim_b)
        :param start: first pair of the second stream
        :param stop: end (exclusive) of the second stream's pairs
        :return: the outputs of all pairs, (B, P, 1), and of the pairs ``start:stop``, (B, stop − start, 1)
        """
        body = list(self.rest[1])
        linears = [m for m in body if isinstance(m, nn.Linear)]
        activations = [self.rest[0], *(m for m in body if not isinstance(m, nn.Linear))]
        if not all(isinstance(m, nn.ReLU) for m in activations) or linears[-1].out_features != 1:
            raise ValueError("two_stream needs ReLU hidden layers and one output (a per-pair scalar, e.g. a logit)")
        if not 0 <= start <= stop <= b.shape[1]:
            raise ValueError(f"two_stream's pairs {start}:{stop} are not within the {b.shape[1]} pairs of b")
        weights = [self.first_b.weight]
        for layer in linears:
            weights += [layer.weight, layer.bias]
        return _TwoStreamHead.apply(self.first_a(a), b, start, stop, *weights)


class _TwoStreamHead(th.autograd.Function):
    """
    The forward pass of a :class:`SplitInputMLP` head once, read by two losses with different gradient paths
    (:meth:`SplitInputMLP.two_stream`): the gradient into the first output trains the weights and ``a``, the gradient
    into the second (a copy of the output's columns ``start:stop``) reaches only those columns of ``b`` (b gets no
    other gradient).

    The backward pass runs the chain of input gradients once, for both. Its matrix products are linear in each row's
    upstream gradient, so a row of the stream's columns carries whichever of its two upstream gradients g₁ (weights)
    and g₂ (the stream) is larger in magnitude, u. Each layer's weight gradient sees the row scaled by g₁ / u, and
    ``b``'s gradient by g₂ / u. Both scales are at most 1, so a row whose g₁ is negligible (a logit far below 0, where
    Z's loss has saturated) keeps g₂ at full precision.
    """

    @staticmethod
    def forward(ctx: Any, a_out: th.Tensor, b: th.Tensor, start: int, stop: int, *weights: th.Tensor) -> Any:
        # weights: first_b's weight, then (weight, bias) of each hidden layer, then the output layer's (weight, bias)
        first_b, hidden, (out_w, out_b) = weights[0], weights[1:-2], weights[-2:]
        h = th.relu(a_out.unsqueeze(1) + nn.functional.linear(b, first_b))
        activations = [h]
        for i in range(0, len(hidden), 2):
            h = th.relu(nn.functional.linear(h, hidden[i], hidden[i + 1]))
            activations.append(h)
        with th.autocast(h.device.type, enabled=False):  # the output layer computes in float32 (OutputLinear)
            out = nn.functional.linear(h.float(), out_w, out_b)
        ctx.save_for_backward(b, *activations, *weights)
        ctx.n_activations, ctx.start, ctx.stop = len(activations), start, stop
        ctx.dtypes = (a_out.dtype, b.dtype)
        ctx.compiled = th.compiler.is_compiling()  # (the backward is traced with the forward's graph)
        return out, out[:, start:stop].clone()

    @staticmethod
    def backward(ctx: Any, grad_all: th.Tensor | None, grad_stream: th.Tensor | None) -> Any:
        saved = ctx.saved_tensors
        b, activations, weights = saved[0], saved[1 : 1 + ctx.n_activations], saved[1 + ctx.n_activations :]
        first_b, hidden, (out_w, _) = weights[0], weights[1:-2], weights[-2:]
        start, stop = ctx.start, ctx.stop
        h_last = activations[-1]
        if grad_all is None:
            grad_all = th.zeros(*h_last.shape[:2], out_w.shape[0], dtype=th.float32, device=h_last.device)
        if grad_stream is None:
            grad_stream = th.zeros_like(grad_all[:, start:stop])
        g1 = grad_all[:, start:stop]
        use_stream = grad_stream.abs() > g1.abs()
        u_mid = th.where(use_stream, grad_stream, g1)
        nonzero = u_mid != 0
        safe = th.where(nonzero, u_mid, th.ones_like(u_mid))
        s_mid = th.where(nonzero, g1 / safe, th.zeros_like(u_mid))  # the weights' share of the carried gradient
        t_mid = th.where(nonzero, grad_stream / safe, th.zeros_like(u_mid))  # b's share
        # per row (B, P, 1): the carried upstream u and the weights' scale s (1 outside the stream); b's scale t_mid
        u = th.cat([grad_all[:, :start], u_mid, grad_all[:, stop:]], dim=1)
        s = th.cat([th.ones_like(grad_all[:, :start]), s_mid, th.ones_like(grad_all[:, stop:])], dim=1)
        dtype = h_last.dtype  # the hidden layers' compute dtype (bfloat16 under autocast)
        flat = h_last.shape[0] * h_last.shape[1]
        # output layer (float32): its weights see g₁ (= s·u) on every row
        grad_out = [grad_all.reshape(flat, 1).t().mm(h_last.reshape(flat, -1).float()), grad_all.sum((0, 1))]
        # the carried gradient at the last hidden pre-activation: u times the output weights (an outer product), masked
        delta = _relu_backward((u * out_w[0]).to(dtype), h_last, ctx.compiled)
        s_rows, grad_hidden = s.to(dtype), []
        for i in range(len(hidden) - 2, -1, -2):
            weight, below = hidden[i], activations[i // 2]
            weighted = (delta * s_rows).reshape(flat, -1)
            grad_weight = weighted.t().mm(below.reshape(flat, -1)).to(weight.dtype)
            grad_hidden = [grad_weight, weighted.sum(0).to(weight.dtype), *grad_hidden]
            delta = _relu_backward(delta @ weight.to(dtype), below, ctx.compiled)
        weighted = delta * s_rows  # at the first layer's pre-activation: a_out's and first_b's share
        grad_a = weighted.sum(1).to(ctx.dtypes[0]) if ctx.needs_input_grad[0] else None
        # first_b's weight gradient as (bᵀ g)ᵀ: the narrow product gᵀ b takes ~10× longer (MKL, 1,088 × 2 inputs)
        grad_first_b = b.reshape(flat, -1).to(dtype).t().mm(weighted.reshape(flat, -1)).t().to(first_b.dtype)
        grad_b = None
        if ctx.needs_input_grad[1]:  # the stream's pairs only (the others are data), through W_b held column-major
            stream = delta[:, start:stop].reshape(-1, delta.shape[-1])
            column_major = first_b.to(dtype).t().contiguous().t()
            grad_stream_b = (stream.mm(column_major).view(*t_mid.shape[:2], -1) * t_mid.to(dtype)).to(ctx.dtypes[1])
            grad_b = th.zeros(b.shape, dtype=ctx.dtypes[1], device=b.device)
            grad_b[:, start:stop] = grad_stream_b
        return grad_a, grad_b, None, None, grad_first_b, *grad_hidden, *grad_out


#: Below this many input or output features, :func:`template_matmul` multiplies and sums instead of a matrix product
SMALL_MATMUL_DIM = 16


def template_matmul(x: th.Tensor, weight: th.Tensor) -> th.Tensor:
    """
    x @ weight for x (B, rows, in) and weight (B, in, out), in the forms that compile best on CPU: a batched matrix
    product (inductor's C++ GEMM template) where both sizes are large, and a broadcast multiply summed over ``in``
    where one is at most :data:`SMALL_MATMUL_DIM` (a state's few features in, a Q-value or a mean and log-std out),
    which inductor fuses into one loop where the template would spend ~20 µs per call on a product of 90 × 4 × 256.
    With few outputs the sum runs along ``in``, vectorised where ``weight.mT`` is contiguous (store it (B, out, in)).
    """
    n_in, n_out = weight.shape[-2:]
    if n_out <= SMALL_MATMUL_DIM:  # summed along the contiguous ``in`` (vectorised)
        return (x.unsqueeze(-2) * weight.mT.unsqueeze(-3)).sum(-1)
    if n_in <= SMALL_MATMUL_DIM:  # a few rank-one terms, vectorised along ``out``
        return (x.unsqueeze(-1) * weight.unsqueeze(-3)).sum(-2)
    return th.bmm(x, weight)


class BatchedMatmulLinear(nn.Module):
    """
    A frozen copy of an ``nn.Linear`` computed as one batched matrix product, x (1, rows, in) @ W (1, in, out) + b,
    with the weight held transposed in ``dtype``: the form that inductor's C++ GEMM template (its AMX bfloat16
    micro-kernels) compiles for a weight that is an input of the graph. For ``linear``/``addmm`` that template needs
    the weight as a frozen constant, which a planner whose networks train between plans cannot give it.

    :param layer: the layer copied (refresh with :meth:`load_layer`)
    :param dtype: the dtype of the weight, the bias and the computation
    :param output: an output layer: computes in float32 with autocast off (see :class:`OutputLinear`)
    """

    def __init__(self, layer: nn.Linear, dtype: th.dtype, output: bool = False) -> None:
        super().__init__()
        self.in_features, self.out_features = layer.in_features, layer.out_features
        dtype = th.float32 if output else dtype
        # (1, out, in) where the output is narrow: template_matmul then sums along contiguous memory
        self.narrow = layer.out_features <= SMALL_MATMUL_DIM
        shape = (1, layer.out_features, layer.in_features) if self.narrow else (1, layer.in_features, layer.out_features)
        self.weight = nn.Parameter(th.empty(shape, dtype=dtype), requires_grad=False)
        self.bias = None
        if layer.bias is not None:
            self.bias = nn.Parameter(th.empty(layer.out_features, dtype=dtype), requires_grad=False)
        self.load_layer(layer)

    def load_layer(self, layer: nn.Linear) -> None:
        """Copy ``layer``'s parameters in, converting their dtype."""
        with th.inference_mode(False), th.no_grad():
            self.weight.copy_(layer.weight.detach().unsqueeze(0) if self.narrow else layer.weight.detach().T.unsqueeze(0))
            if self.bias is not None:
                self.bias.copy_(layer.bias.detach())

    def forward(self, x: th.Tensor) -> th.Tensor:
        with th.autocast(x.device.type, enabled=False):
            lead = x.shape[:-1]
            weight = self.weight.mT if self.narrow else self.weight  # (1, in, out)
            y = template_matmul(x.reshape(1, -1, self.in_features).to(weight.dtype), weight)
            if self.bias is not None:
                y = y + self.bias
            return y.reshape(*lead, self.out_features)


def reduced_precision_copy(module: nn.Module, dtype: th.dtype = th.bfloat16, batched_matmul: bool = False) -> nn.Module:
    """
    A frozen copy of ``module`` whose hidden layers hold ``dtype`` weights (every ``nn.Linear`` but the float32
    :class:`OutputLinear`, and every layer of a :class:`TwinCritic` but its last), for use inside a ``dtype`` autocast
    region: autocast then has no weight to cast at each call, which is most of its cost at small batches. Refresh it
    from the float32 module with :func:`refresh_copy` after the module's weights change. Made outside inference mode
    (also when called inside it), so that it can be refreshed anywhere.

    :param module: the network copied
    :param dtype: the dtype of the hidden layers
    :param batched_matmul: make every linear layer, the output layers included (in float32), a
        :class:`BatchedMatmulLinear`, and the critic's layers ``bmm`` plus bias: every matrix product of the copy is
        then one that inductor's C++ GEMM template compiles (``compile_planner="max-autotune"``)
    """
    with th.inference_mode(False):
        clone = copy.deepcopy(module).requires_grad_(False)
        for sub in clone.modules():
            if isinstance(sub, nn.Linear) and not isinstance(sub, OutputLinear):
                sub.to(dtype)
            elif isinstance(sub, TwinCritic):
                for param in [*sub.weights[:-1], *sub.biases[:-1]]:
                    param.data = param.data.to(dtype)
                sub.separate_bias = sub.separate_bias or batched_matmul
        if batched_matmul:
            for sub in list(clone.modules()):
                for name, child in sub.named_children():
                    if isinstance(child, nn.Linear):
                        setattr(sub, name, BatchedMatmulLinear(child, dtype, output=isinstance(child, OutputLinear)))
    return clone


def refresh_copy(clone: nn.Module, module: nn.Module) -> None:
    """Copy ``module``'s parameters into ``clone`` (from :func:`reduced_precision_copy`), converting their dtype."""
    with th.inference_mode(False), th.no_grad():
        for target, source in zip(clone.modules(), module.modules(), strict=True):
            if isinstance(target, BatchedMatmulLinear):
                target.load_layer(source)
                continue
            for t, s in zip(target.parameters(recurse=False), source.parameters(recurse=False), strict=True):
                t.copy_(s)


def frozen_call(module: nn.Module, *args: th.Tensor) -> th.Tensor:
    """``module(*args)`` with its parameters detached: gradients reach the inputs only (a loss scored by a network
    that it must not train). ``functional_call`` swaps the module's parameters for the call, so no other thread may
    use ``module`` meanwhile (the parallel update scores P's proposals with ``autograd.grad`` instead)."""
    params = {name: p.detach() for name, p in module.named_parameters()}
    return th.func.functional_call(module, params, args)


class StateNormalizer(nn.Module):
    """
    Affine map of a state space onto [-1, 1] per bounded dimension (unbounded dimensions pass unchanged), and the
    input features of a state for the networks that read one (Z's head, T, Q, π): the normalised state u, plus, with
    ``fourier_frequencies`` = L > 0, sin(2^k π u) and cos(2^k π u) for k = 0 … L − 1 of every bounded dimension (a
    Fourier feature encoding of the state: ReLU networks fit smooth functions of their input first, so without it they
    blur values across thin walls, e.g. the floor domain's middle wall between two floors whose states are 0.02 apart).

    :param state_space: the environment's state space (a ``Box``)
    :param fourier_frequencies: L, the number of octaves of sin/cos features (0: the normalised state only, the paper's
        input)
    """

    def __init__(self, state_space: spaces.Box, fourier_frequencies: int = 0) -> None:
        super().__init__()
        if not (isinstance(fourier_frequencies, int | np.integer) and fourier_frequencies >= 0):
            raise ValueError(f"state_fourier_frequencies must be an integer >= 0, got {fourier_frequencies!r}")
        low = np.asarray(state_space.low, dtype=np.float64)
        high = np.asarray(state_space.high, dtype=np.float64)
        bounded = np.isfinite(low) & np.isfinite(high)
        low_b, high_b = np.where(bounded, low, 0.0), np.where(bounded, high, 0.0)  # no inf arithmetic
        center = np.where(bounded, (low_b + high_b) / 2.0, 0.0)
        half = np.where(bounded, (high_b - low_b) / 2.0, 1.0)
        half = np.where(half > 0, half, 1.0)
        self.register_buffer("center", th.as_tensor(center, dtype=th.float32))
        self.register_buffer("half_range", th.as_tensor(half, dtype=th.float32))
        self.register_buffer("low", th.as_tensor(np.where(np.isfinite(low), low, -np.inf), dtype=th.float32))
        self.register_buffer("high", th.as_tensor(np.where(np.isfinite(high), high, np.inf), dtype=th.float32))
        self.bounded = bool(bounded.any())
        # clamp wherever a side is finite; squash a half-bounded dimension above its low (below its high) by softplus
        self._clamps = bool((np.isfinite(low) | np.isfinite(high)).any())
        lower_only, upper_only = np.isfinite(low) & ~np.isfinite(high), np.isfinite(high) & ~np.isfinite(low)
        self._half_bounded = bool((lower_only | upper_only).any())
        self.register_buffer("_lower_only", th.as_tensor(lower_only), persistent=False)
        self.register_buffer("_upper_only", th.as_tensor(upper_only), persistent=False)
        # a zero-width dimension (low == high) normalises with a half-range of 1 but squashes onto its one value
        squash_half = np.where(bounded, (high_b - low_b) / 2.0, 1.0)
        self.register_buffer("_squash_half", th.as_tensor(squash_half, dtype=th.float32), persistent=False)
        self.fourier_frequencies = int(fourier_frequencies)
        # not persistent: checkpoints without the encoding keep their state dict
        self.register_buffer("_bounded_index", th.as_tensor(np.flatnonzero(bounded), dtype=th.long), persistent=False)
        self.register_buffer("_bounded_mask", th.as_tensor(bounded), persistent=False)
        octaves = th.pi * 2.0 ** th.arange(self.fourier_frequencies, dtype=th.float32)
        self.register_buffer("_octaves", octaves, persistent=False)
        #: size of :meth:`features`' output: D + 2 · L · (number of bounded dimensions)
        self.feature_dim = len(center) + 2 * self.fourier_frequencies * int(bounded.sum())

    def features(self, state: th.Tensor) -> th.Tensor:
        """The networks' input features of ``state`` (..., D): shape (..., :attr:`feature_dim`)."""
        unit = self(state)
        if self.fourier_frequencies == 0:
            return unit
        angles = (unit.index_select(-1, self._bounded_index).unsqueeze(-1) * self._octaves).flatten(-2)
        return th.cat([unit, th.sin(angles), th.cos(angles)], dim=-1)

    def forward(self, state: th.Tensor) -> th.Tensor:
        return (state - self.center) / self.half_range

    def denormalize(self, unit: th.Tensor) -> th.Tensor:
        """Inverse of :meth:`forward`."""
        return unit * self.half_range + self.center

    def squash(self, out: th.Tensor) -> th.Tensor:
        """A network's raw output (..., D) as a state: through tanh into the bounds on the bounded dimensions, through
        softplus above the low (below the high) on the half-bounded ones, unchanged on the unbounded ones."""
        if self._half_bounded:
            low, high = self.low.clamp_min(-3e38), self.high.clamp_max(3e38)  # finite where they are used
            out = th.where(self._lower_only, low + nn.functional.softplus(out), out)
            out = th.where(self._upper_only, high - nn.functional.softplus(-out), out)
        if not self.bounded:
            return out
        return th.where(self._bounded_mask, th.tanh(out) * self._squash_half + self.center, out)

    def clamp(self, state: th.Tensor) -> th.Tensor:
        """Clamp a state into the state space's bounds on every finite side (particles never leave it)."""
        return th.clamp(state, self.low, self.high) if self._clamps else state


Observation = th.Tensor | dict[str, th.Tensor]
"""A batch of observations: a (B, obs_dim) tensor, or a dict of (B, ...) tensors for a ``Dict`` observation space."""


def observation_batch_size(obs: Any) -> int:
    """B, the number of observations in a batch (tensors or arrays, or a dict of them)."""
    return next(iter(obs.values())).shape[0] if isinstance(obs, dict) else obs.shape[0]


def observation_rows(obs: Observation, rows: th.Tensor) -> Observation:
    """The observations of the batch rows ``rows`` (an index tensor), from a tensor or a dict of tensors."""
    return {key: value[rows] for key, value in obs.items()} if isinstance(obs, dict) else obs[rows]


class MLPEncoder(nn.Sequential):
    """
    ``mlp(obs_dim, arch, feature_dim)`` then ReLU: the encoder of a flat observation. It takes (and ignores) an
    ``image_feature`` so that every observation encoder is called the same way (see :class:`DictObservationEncoder`).

    :param obs_dim: size of the flat observation
    :param arch: hidden widths
    :param feature_dim: size of the output feature
    """

    def __init__(self, obs_dim: int, arch: list[int], feature_dim: int) -> None:
        super().__init__(mlp(obs_dim, arch, feature_dim), ReLU())
        self.output_dim = feature_dim

    def forward(self, obs: th.Tensor, image_feature: th.Tensor | None = None) -> th.Tensor:
        return super().forward(obs)


class ImageEncoder(nn.Module):
    """
    The paper's light-dark image encoder (Table "Network details"): Conv2d(16, 3×3, stride 2) → ReLU → Conv2d(32, 3×3,
    stride 2) → ReLU → MaxPool(2) → Conv2d(64, 3×3, stride 2) → ReLU → Dropout(0.2) → FC ``feature_dim`` → ReLU
    (a 64×64 image: 3×3×64 features before the FC layer).

    :param image_shape: (channels, height, width) of the image; uint8 images are scaled to [0, 1] here
    :param feature_dim: size of the output feature
    :param dropout: dropout probability after the last convolution
    :param last_stride: stride of the third convolution (2: the paper's table; 1 keeps 5×5×64 features of a 64×64
        image, the encoder of the light-dark runs of sessions 9-18)
    """

    def __init__(
        self, image_shape: tuple[int, int, int], feature_dim: int = 64, dropout: float = 0.2, last_stride: int = 2
    ) -> None:
        super().__init__()
        channels = image_shape[0]
        self.convs = nn.Sequential(
            nn.Conv2d(channels, 16, 3, stride=2),
            ReLU(),
            nn.Conv2d(16, 32, 3, stride=2),
            ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(32, 64, 3, stride=last_stride),
            ReLU(),
            nn.Dropout(dropout),
            nn.Flatten(),
        )
        with th.no_grad():
            n_flat = self.convs(th.zeros(1, *image_shape)).shape[-1]
        self.fc = nn.Sequential(nn.Linear(n_flat, feature_dim), ReLU())
        self.output_dim = feature_dim

    def forward(self, image: th.Tensor) -> th.Tensor:
        """
        :param image: images, shape (B, C, H, W), uint8 in [0, 255] or float in [0, 1]
        :return: features, shape (B, feature_dim)
        """
        x = image.float() / 255.0 if image.dtype == th.uint8 else image
        return self.fc(self.convs(x))


class DictObservationEncoder(nn.Module):
    """
    Encodes a ``Dict`` observation with one image and any number of flat vectors: the image through an
    :class:`ImageEncoder` (which may be shared with another network), concatenated with the vectors.

    :param image_key: the key of the image
    :param vector_keys: the keys of the flat vectors, in the order they are concatenated
    :param image_encoder: the image encoder
    :param vector_dim: total size of the vectors
    :param detach_image: stop gradients into the image encoder (for a network that only reads a shared encoder)
    """

    def __init__(
        self, image_key: str, vector_keys: list[str], image_encoder: ImageEncoder, vector_dim: int, detach_image: bool = False
    ) -> None:
        super().__init__()
        self.image_key, self.vector_keys = image_key, list(vector_keys)
        self.image_encoder = image_encoder
        self.detach_image = detach_image
        self.output_dim = image_encoder.output_dim + vector_dim

    def forward(self, obs: dict[str, th.Tensor], image_feature: th.Tensor | None = None) -> th.Tensor:
        """
        :param obs: the observation batch
        :param image_feature: the image encoder's output for ``obs``, when the caller already has it (no recompute)
        :return: features, shape (B, output_dim)
        """
        if image_feature is None:
            image_feature = self.image_encoder(obs[self.image_key])
        if self.detach_image:
            image_feature = image_feature.detach()
        vectors = [obs[key].float().flatten(1) for key in self.vector_keys]
        return th.cat([image_feature, *vectors], dim=-1)


class RecurrentObservationEncoder(nn.Module):
    """
    An encoder of the observation (an MLP on a flat observation, or a given module such as a
    :class:`DictObservationEncoder`) followed by a multi-layer LSTM that runs over the episode (its hidden state is
    part of the belief). Shared by :class:`ObservationModel` and :class:`LSTMStateEstimator`, which add a head.

    :param obs_dim: size of the flat observation (ignored with ``encoder``)
    :param normalizer: the state normaliser
    :param encoder_arch: hidden widths of the observation encoder (ignored with ``encoder``)
    :param feature_dim: size of the encoder's output, fed to the LSTM (``encoder.output_dim`` with ``encoder``)
    :param lstm_hidden_size: width of the LSTM
    :param lstm_layers: number of stacked LSTM layers; 0 for none: the feature is the encoder's output for o_t alone
        (a Markov observation model, whose score of a state cannot depend on the earlier observations), and the
        "LSTM state" is empty, of shape (B, 0, lstm_hidden_size)
    :param encoder: a module ``(obs, image_feature=None) -> (B, encoder.output_dim)`` features, instead of the
        :class:`MLPEncoder`
    """

    def __init__(
        self,
        obs_dim: int,
        normalizer: StateNormalizer,
        encoder_arch: list[int],
        feature_dim: int,
        lstm_hidden_size: int,
        lstm_layers: int,
        encoder: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.encoder = encoder if encoder is not None else MLPEncoder(obs_dim, encoder_arch, feature_dim)
        feature_dim = int(self.encoder.output_dim)
        if lstm_layers < 0:
            raise ValueError(f"lstm_layers must be >= 0 (0: no LSTM), got {lstm_layers}")
        self.lstm = nn.LSTM(feature_dim, lstm_hidden_size, num_layers=lstm_layers, batch_first=True) if lstm_layers else None
        self.lstm_layers = lstm_layers
        self.lstm_hidden_size = lstm_hidden_size
        #: size of the feature :meth:`encode` returns (the LSTM's width, or the encoder's output without an LSTM)
        self.output_dim = lstm_hidden_size if lstm_layers else feature_dim

    def initial_hidden(self, batch_size: int, device: th.device) -> tuple[th.Tensor, th.Tensor]:
        """Zero LSTM state, each of shape (batch, layers, hidden) (batch first, unlike ``nn.LSTM``)."""
        zeros = th.zeros(batch_size, self.lstm_layers, self.lstm_hidden_size, device=device)
        return zeros, zeros.clone()

    def image_feature(self, obs: Observation) -> th.Tensor | None:
        """The image encoder's output for ``obs`` (to hand to a network that shares the encoder), None without one."""
        encoder = getattr(self.encoder, "image_encoder", None)
        return encoder(obs[self.encoder.image_key]) if encoder is not None and isinstance(obs, dict) else None

    def encode(
        self, obs: Observation, hidden: tuple[th.Tensor, th.Tensor], image_feature: th.Tensor | None = None
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """
        One LSTM step on the observation.

        :param obs: observations, shape (B, obs_dim), or a dict of (B, ...) tensors
        :param hidden: LSTM state (h, c) before o_t, each (B, layers, hidden)
        :param image_feature: :meth:`image_feature` of ``obs``, when the caller already computed it
        :return: the feature of o_t, shape (B, hidden), and the LSTM state after o_t
        """
        h, c = hidden
        x = self.encoder(obs, image_feature)
        if self.lstm is None:  # no memory: the feature of o_t alone, the (empty) state passed through
            return x, hidden
        h_new, c_new = [], []
        # nn.LSTM's equations for one step, written out on its own parameters (same state dict): for a single step
        # this is ~2.5x faster than the fused kernel when acting and ~1.5x in training (fewer layout conversions).
        for layer in range(self.lstm_layers):
            gates = th.addmm(self._lstm_bias(layer), x, getattr(self.lstm, f"weight_ih_l{layer}").t())
            gates = gates + h[:, layer] @ getattr(self.lstm, f"weight_hh_l{layer}").t()
            in_gate, forget_gate, cell_gate, out_gate = gates.chunk(4, dim=-1)
            c_l = th.sigmoid(forget_gate) * c[:, layer] + th.sigmoid(in_gate) * th.tanh(cell_gate)
            x = th.sigmoid(out_gate) * th.tanh(c_l)
            h_new.append(x)
            c_new.append(c_l)
        return x, (th.stack(h_new, dim=1), th.stack(c_new, dim=1))

    def _lstm_bias(self, layer: int) -> th.Tensor:
        return getattr(self.lstm, f"bias_ih_l{layer}") + getattr(self.lstm, f"bias_hh_l{layer}")


class ObservationModel(RecurrentObservationEncoder):
    """
    Z_θ(o_t, s): the discriminator of the adversarial particle filter (paper eq. 2).

    The observation goes through the recurrent encoder (:class:`RecurrentObservationEncoder`); the resulting feature
    is concatenated with each (normalised) particle state and scored by an MLP head. The output is a logit:
    Z = σ(logit), and the filter adds log Z = log σ(logit) to the log-weights.

    :param obs_dim: size of the flat observation
    :param normalizer: the state normaliser
    :param encoder_arch: hidden widths of the observation encoder
    :param feature_dim: size of the encoder's output, fed to the LSTM
    :param lstm_hidden_size: width of the LSTM
    :param lstm_layers: number of stacked LSTM layers
    :param head_arch: hidden widths of the scoring head
    :param encoder: the observation encoder instead of the MLP (see :class:`RecurrentObservationEncoder`)
    """

    def __init__(
        self,
        obs_dim: int,
        normalizer: StateNormalizer,
        encoder_arch: list[int],
        feature_dim: int,
        lstm_hidden_size: int,
        lstm_layers: int,
        head_arch: list[int],
        encoder: nn.Module | None = None,
    ) -> None:
        super().__init__(obs_dim, normalizer, encoder_arch, feature_dim, lstm_hidden_size, lstm_layers, encoder)
        self.head = SplitInputMLP(self.output_dim, normalizer.feature_dim, head_arch, 1)

    def logits(self, features: th.Tensor, states: th.Tensor) -> th.Tensor:
        """
        Discriminator logits of states given their observation's feature.

        :param features: encoded observations, shape (B, hidden)
        :param states: states to score, shape (B, P, state_dim), each row paired with its own observation
        :return: logits, shape (B, P)
        """
        return self.head(features, self.normalizer.features(states)).squeeze(-1)

    def logits_two_stream(self, features: th.Tensor, states: th.Tensor, start: int, stop: int) -> tuple[th.Tensor, th.Tensor]:
        """
        :meth:`logits` of all states, and of the states ``start:stop`` again for a loss that must train only what
        produced them (P's proposals, scored by a frozen Z on detached features), in one pass of the head
        (:meth:`SplitInputMLP.two_stream`).

        :param features: encoded observations, shape (B, hidden)
        :param states: states to score, shape (B, P, state_dim)
        :param start: first state of the second stream
        :param stop: end (exclusive) of the second stream
        :return: logits of all states, (B, P), and of the states ``start:stop``, (B, stop − start)
        """
        logits, stream = self.head.two_stream(features, self.normalizer.features(states), start, stop)
        return logits.squeeze(-1), stream.squeeze(-1)


class Proposer(nn.Module):
    """
    P_φ(o_t, ε): proposes particle states from an observation and noise ε ~ N(0, I) (paper section 4.1).

    Outputs are squashed into the state space's bounds (tanh, then the inverse of the state normaliser) where the
    state space is bounded.

    :param obs_dim: size of the flat observation (ignored with ``encoder``)
    :param normalizer: the state normaliser
    :param encoder_arch: hidden widths of the observation encoder (ignored with ``encoder``)
    :param feature_dim: size of the observation feature (``encoder.output_dim`` with ``encoder``)
    :param noise_dim: size of ε
    :param head_arch: hidden widths of the head that maps (feature, ε) to a state
    :param encoder: a module mapping an observation batch to features, instead of the MLP (e.g. a
        :class:`DictObservationEncoder` reading an image encoder shared with Z)
    """

    def __init__(
        self,
        obs_dim: int,
        normalizer: StateNormalizer,
        encoder_arch: list[int],
        feature_dim: int,
        noise_dim: int,
        head_arch: list[int],
        encoder: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.noise_dim = noise_dim
        state_dim = normalizer.center.shape[0]
        self.encoder = encoder if encoder is not None else MLPEncoder(obs_dim, encoder_arch, feature_dim)
        feature_dim = int(self.encoder.output_dim)
        self.head = SplitInputMLP(feature_dim, noise_dim, head_arch, state_dim)

    def forward(
        self,
        obs: Observation,
        n_samples: int,
        generator: gen.RandomSource = None,
        image_feature: th.Tensor | None = None,
    ) -> th.Tensor:
        """
        :param obs: observations, shape (B, obs_dim), or a dict of (B, ...) tensors
        :param n_samples: proposals per observation
        :param generator: source of ε (the global RNG when None)
        :param image_feature: the shared image encoder's output for ``obs``, when the caller already computed it
        :return: proposed states, shape (B, n_samples, state_dim)
        """
        feature = self.encoder(obs, image_feature)
        n = feature.shape[0]
        noise = gen.randn((n, n_samples, self.noise_dim), generator, feature.device, feature.dtype)
        return self.normalizer.squash(self.head(feature, noise))

    def propose(self, obs: Observation, noise: th.Tensor) -> th.Tensor:
        """
        Proposals from given noise (what :meth:`forward` computes after drawing it; no draw here, e.g. inside a
        compiled graph).

        :param obs: observations, shape (B, obs_dim)
        :param noise: ε, shape (B, n_samples, noise_dim)
        :return: proposed states, shape (B, n_samples, state_dim)
        """
        return self.normalizer.squash(self.head(self.encoder(obs, None), noise))


class TransitionModel(nn.Module):
    """
    T_ψ(s, a): Gaussian residual dynamics s' = s + μ_ψ(s, a) + σ_ψ(s, a) ε and the reward r_ψ(s, a), one network with
    2D + 1 outputs (Algorithm 2, line 6: "ŝ_{i+1}, r_i ~ T_ψ(ŝ_i, a_i)"). The authors' floor code adds the commanded
    move (s' = s + 0.05 a + μ + σ ε); here the network learns the whole residual, so that no env's dynamics are written
    into the algorithm.

    State components that are constant within an episode (``static_dims``, e.g. a hidden target's position) are
    kept exactly: their residual is zero and noise-free, and they are left out of the likelihood. A learned residual
    of exactly zero is otherwise only approximately zero, and its small bias accumulates in the filter's particles
    step after step (on ModifiedReacher-v0 the belief over the target drifted 0.002 per step: docs/results.md).

    :param normalizer: the state normaliser
    :param action_dim: size of the (scaled, [-1, 1]) action
    :param net_arch: hidden widths
    :param static_dims: indices of the state components that stay constant within an episode
    """

    def __init__(
        self, normalizer: StateNormalizer, action_dim: int, net_arch: list[int], static_dims: tuple[int, ...] = ()
    ) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.state_dim = state_dim = normalizer.center.shape[0]
        self.net = mlp(normalizer.feature_dim + action_dim, net_arch, 2 * state_dim + 1)
        self.static_dims = tuple(int(i) for i in static_dims)
        dynamic = th.ones(state_dim)
        dynamic[list(self.static_dims)] = 0.0
        # not in the state dict: derived from the constructor argument (so older checkpoints still load)
        self.register_buffer("dynamic_mask", dynamic, persistent=False)

    def forward(self, states: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :param states: states, shape (..., state_dim)
        :param actions: scaled actions, shape (..., action_dim), broadcast against ``states``' leading dimensions
        :return: mean and log-std of the residual s' − s (each (..., state_dim)) and the reward (...)
        """
        actions = actions.expand(*states.shape[:-1], actions.shape[-1])
        out = self.net(th.cat([self.normalizer.features(states), actions], dim=-1))
        d = self.state_dim
        mean = out[..., :d] * self.dynamic_mask if self.static_dims else out[..., :d]  # float32: OutputLinear
        return mean, th.clamp(out[..., d : 2 * d], LOG_STD_MIN, LOG_STD_MAX), out[..., 2 * d]

    def log_prob(self, states: th.Tensor, actions: th.Tensor, next_states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Gaussian log-likelihood of the observed residual (summed over the dimensions that change) and the
        predicted reward."""
        mean, log_std, reward = self(states, actions)
        z = (next_states - states - mean) * th.exp(-log_std)
        log_prob = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        if self.static_dims:
            log_prob = log_prob * self.dynamic_mask
        return log_prob.sum(-1), reward

    def sample(self, states: th.Tensor, actions: th.Tensor, generator: gen.RandomSource = None) -> tuple[th.Tensor, th.Tensor]:
        """
        Sample s' ~ T_ψ(· | s, a), clamped to the state space, and predict r(s, a).

        :return: next states (..., state_dim) and rewards (...)
        """
        mean, log_std, reward = self(states, actions)
        noise = gen.randn(mean.shape, generator, mean.device, mean.dtype)
        if self.static_dims:
            noise = noise * self.dynamic_mask
        return self.normalizer.clamp(states + mean + th.exp(log_std) * noise), reward


class TwinCritic(nn.Module):
    """
    Q_ω(s, a): ``n_critics`` Q-networks on the true state, evaluated together as batched matrix products.

    :param normalizer: the state normaliser
    :param action_dim: size of the scaled action
    :param net_arch: hidden widths of each Q-network
    :param n_critics: number of Q-networks (2: clipped double Q)
    """

    def __init__(self, normalizer: StateNormalizer, action_dim: int, net_arch: list[int], n_critics: int = 2) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.n_critics = n_critics
        dims = [normalizer.feature_dim + action_dim, *net_arch, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in itertools.pairwise(dims):
            w = th.empty(n_critics, d_in, d_out)
            b = th.empty(n_critics, 1, d_out)
            for i in range(n_critics):  # same initialisation as nn.Linear, per critic
                layer = nn.Linear(d_in, d_out)
                w[i] = layer.weight.detach().T
                b[i, 0] = layer.bias.detach()
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        #: compute each layer as ``bmm`` plus bias instead of one ``baddbmm`` (the form inductor's C++ GEMM template
        #: compiles; set on the planner's copies for ``compile_planner="max-autotune"``)
        self.separate_bias = False

    def forward(self, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        :param states: shape (..., state_dim)
        :param actions: shape (..., action_dim)
        :return: Q-values of every critic, shape (n_critics, ...)
        """
        lead = states.shape[:-1]
        x = th.cat([self.normalizer.features(states), actions.expand(*lead, actions.shape[-1])], dim=-1)
        x = x.reshape(1, -1, x.shape[-1])
        x = x.expand(self.n_critics, -1, -1)
        n_layers = len(self.weights)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if i < n_layers - 1:
                x = relu(template_matmul(x.to(w.dtype), w) + b) if self.separate_bias else relu(th.baddbmm(b, x, w))
            else:  # the output layer in float32, also under reduced-precision autocast (see OutputLinear)
                with th.autocast(x.device.type, enabled=False):
                    x = template_matmul(x.float(), w) + b if self.separate_bias else th.baddbmm(b, x.float(), w)
        return x.reshape(self.n_critics, *lead)

    def min_q(self, states: th.Tensor, actions: th.Tensor, frozen: bool = False) -> th.Tensor:
        """Clipped double-Q estimate min_i Q_i(s, a), shape (...); ``frozen`` detaches the critics' parameters."""
        q = frozen_call(self, states, actions) if frozen else self(states, actions)
        return q.min(dim=0).values


class BeliefActor(nn.Module):
    """
    π_ρ(a | top-M particles, belief mean): a tanh-squashed Gaussian over the scaled action (paper section 4.2).

    :param normalizer: the state normaliser
    :param top_m: number of particles M in the input
    :param action_dim: size of the action
    :param net_arch: hidden widths
    """

    def __init__(self, normalizer: StateNormalizer, top_m: int, action_dim: int, net_arch: list[int]) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.action_dim = action_dim
        self.net = mlp(normalizer.feature_dim * (top_m + 1), net_arch, 2 * action_dim)

    def distribution(self, top_states: th.Tensor, mean_state: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param top_states: the top-M particles, shape (..., M, state_dim)
        :param mean_state: the belief mean, shape (..., state_dim)
        :return: mean and log-std of the Gaussian before the tanh, each (..., action_dim)
        """
        features = self.normalizer.features
        x = th.cat([features(mean_state).unsqueeze(-2), features(top_states)], dim=-2).flatten(-2)
        mean, log_std = self.net(x).split(self.action_dim, dim=-1)
        return mean, th.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX)

    def sample(
        self,
        top_states: th.Tensor,
        mean_state: th.Tensor,
        generator: gen.RandomSource = None,
        noise: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        Reparameterised sample a = tanh(μ + σ ε) and its log-probability (with the tanh correction).

        :param noise: ε, shape (..., action_dim), instead of drawing it from ``generator`` (e.g. in a compiled graph)
        :return: actions (..., action_dim) in [-1, 1] and log π(a | ·), shape (...)
        """
        mean, log_std = self.distribution(top_states, mean_state)
        if noise is None:
            noise = gen.randn(mean.shape, generator, mean.device, mean.dtype)
        pre_tanh = mean + th.exp(log_std) * noise
        action = th.tanh(pre_tanh)
        # log N(u; μ, σ) − log(1 − tanh(u)²), the latter written stably as 2 (log 2 − u − softplus(−2u))
        log_prob = -0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        log_prob = log_prob - 2.0 * (math.log(2.0) - pre_tanh - nn.functional.softplus(-2.0 * pre_tanh))
        return action, log_prob.sum(-1)

    def mode(self, top_states: th.Tensor, mean_state: th.Tensor) -> th.Tensor:
        """The deterministic action tanh(μ)."""
        return th.tanh(self.distribution(top_states, mean_state)[0])


class LSTMStateEstimator(RecurrentObservationEncoder):
    """
    The "LSTM filter" baseline of the paper: an LSTM over the observations whose output regresses the state
    (squashed into the state space's bounds): the recurrent encoder with a regression head.

    :param obs_dim: size of the flat observation
    :param normalizer: the state normaliser
    :param encoder_arch: hidden widths of the observation encoder
    :param feature_dim: size of the encoder's output
    :param lstm_hidden_size: width of the LSTM
    :param lstm_layers: depth of the LSTM
    :param head_arch: hidden widths of the regression head
    :param encoder: the observation encoder instead of the MLP (see :class:`RecurrentObservationEncoder`)
    """

    def __init__(
        self,
        obs_dim: int,
        normalizer: StateNormalizer,
        encoder_arch: list[int],
        feature_dim: int,
        lstm_hidden_size: int,
        lstm_layers: int,
        head_arch: list[int],
        encoder: nn.Module | None = None,
    ) -> None:
        super().__init__(obs_dim, normalizer, encoder_arch, feature_dim, lstm_hidden_size, lstm_layers, encoder)
        self.head = mlp(self.output_dim, head_arch, normalizer.center.shape[0])

    def estimate(self, features: th.Tensor) -> th.Tensor:
        """The state estimate from the LSTM feature, (B, D)."""
        return self.normalizer.squash(self.head(features))
