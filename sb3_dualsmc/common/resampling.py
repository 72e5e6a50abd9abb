"""
Resampling schemes for the filter's particles and the planner's trajectories.

Every scheme shares one signature, on batches of weight vectors::

    from sb3_dualsmc.common import resampling as rs
    ancestors = rs.multinomial(weights, n, generator)

``weights`` are normalised weights of shape (B, K) (each row sums to one), ``n`` is the number of draws per row, and
the result holds ancestor indices of shape (B, n) into the K particles. Weights live on the log scale elsewhere;
:func:`normalize_log_weights` turns log-weights into normalised log-weights, repairing degenerate rows.
"""

import math

import torch as th

from sb3_dualsmc.common import generators as gen


def normalize_log_weights(log_weights: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    Normalise log-weights per row (log-sum-exp with the maximum subtracted first).

    NaN log-weights count as −inf. A row whose weights are all −inf (or NaN) is degenerate: it falls back to uniform
    weights, so that the filter never crashes on it.

    :param log_weights: unnormalised log-weights, shape (B, K)
    :return: normalised log-weights (B, K), and a boolean mask (B,) of the rows that were repaired
    """
    log_weights = th.nan_to_num(log_weights, nan=-th.inf, posinf=th.finfo(log_weights.dtype).max, neginf=-th.inf)
    peak = log_weights.max(dim=-1, keepdim=True).values
    finite = th.isfinite(peak)
    shifted = log_weights - th.where(finite, peak, 0.0)
    normalized = shifted - th.logsumexp(shifted, dim=-1, keepdim=True)
    # A select on every row, not an ``if degenerate.any()``: that data-dependent branch split the compiled planner's
    # graph (``compile_planner``) at a host sync.
    return th.where(finite, normalized, -math.log(log_weights.shape[-1])), ~finite.squeeze(-1)


def effective_sample_size(log_weights: th.Tensor) -> th.Tensor:
    """ESS = 1 / Σ w², from normalised log-weights (B, K); shape (B,)."""
    return th.exp(-th.logsumexp(2.0 * log_weights, dim=-1))


def multinomial(weights: th.Tensor, n: int, generator: gen.RandomSource = None) -> th.Tensor:
    """Multinomial resampling: n independent draws per row, with replacement."""
    return gen.multinomial(weights, n, generator)


def systematic(weights: th.Tensor, n: int, generator: gen.RandomSource = None) -> th.Tensor:
    """Systematic resampling: one uniform offset per row, n evenly spaced points through the weights' CDF."""
    offset = gen.rand((weights.shape[0], 1), generator, weights.device, weights.dtype)
    points = (th.arange(n, device=weights.device, dtype=weights.dtype).unsqueeze(0) + offset) / n
    cdf = th.cumsum(weights, dim=-1)
    cdf[:, -1] = 1.0
    return th.searchsorted(cdf, points).clamp_(max=weights.shape[-1] - 1)


SCHEMES = {"multinomial": multinomial, "systematic": systematic}
