"""
The differentiable particle filter of DualSMC (paper Algorithm 1, the filtering lines; section 4.1).

The filter is independent of SB3 and of how its networks are trained. It holds, per environment, K weighted
particles in log-weight space and the LSTM state of the observation model, and offers the three moves of
Algorithm 1, each batched over environments:

- :meth:`ParticleFilter.update`: weight by the observation model (line 4), belief mean (line 5) and top-M (line 6);
- :meth:`ParticleFilter.resample`: on schedule, K' particles drawn by weight plus K − K' proposed (lines 9-11);
- :meth:`ParticleFilter.predict`: every particle advances through the transition model (line 13).

Shapes: E environments, K particles, D state dimensions, M top particles.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_dualsmc.common import generators as gen
from sb3_dualsmc.common import resampling as rs
from sb3_dualsmc.common.networks import LSTMStateEstimator, ObservationModel, Proposer, allow_rnn, observation_rows

Hidden = tuple[th.Tensor, th.Tensor]


@dataclass
class Belief:
    """
    The filter's state for E environments.

    :param particles: particle states, shape (E, K, D)
    :param log_weights: normalised log-weights, shape (E, K)
    :param hidden: the observation model's LSTM state (h, c), each (E, layers, hidden), batch first
    :param steps: filter steps taken since the episode started, shape (E,), int64 (drives the resampling schedule)
    """

    particles: th.Tensor
    log_weights: th.Tensor
    hidden: Hidden
    steps: th.Tensor

    @property
    def n_envs(self) -> int:
        return self.particles.shape[0]

    def to_numpy(self) -> tuple[np.ndarray, ...]:
        """The belief as a tuple of numpy arrays (the ``state`` that :meth:`DualSMC.predict` hands back)."""
        return tuple(t.detach().cpu().numpy() for t in (self.particles, self.log_weights, *self.hidden, self.steps))

    def index_select(self, rows: th.Tensor) -> "Belief":
        """The belief of the environments ``rows`` (an index tensor)."""
        hidden = (self.hidden[0][rows], self.hidden[1][rows])
        return Belief(self.particles[rows], self.log_weights[rows], hidden, self.steps[rows])

    def index_copy(self, rows: th.Tensor, other: "Belief") -> "Belief":
        """A copy of the belief with environments ``rows`` (an index tensor) replaced by ``other``'s, in order."""
        return Belief(
            self.particles.index_copy(0, rows, other.particles),
            self.log_weights.index_copy(0, rows, other.log_weights),
            (self.hidden[0].index_copy(0, rows, other.hidden[0]), self.hidden[1].index_copy(0, rows, other.hidden[1])),
            self.steps.index_copy(0, rows, other.steps),
        )

    @classmethod
    def from_numpy(cls, arrays: Sequence[np.ndarray], device: th.device | str = "cpu") -> "Belief":
        """Inverse of :meth:`to_numpy`."""
        particles, log_weights, h, c, steps = (th.as_tensor(np.asarray(a), device=device) for a in arrays)
        return cls(particles.float(), log_weights.float(), (h.float(), c.float()), steps.long())


@dataclass
class BeliefSummary:
    """
    What the planner and the replay buffer need of the belief at time t, after the weight update.

    :param particles: the weighted particles before resampling, (E, K, D)
    :param log_weights: their normalised log-weights, (E, K)
    :param mean: the belief mean Σ_k w_k s_k, (E, D)
    :param top_states: the M highest-weight particles, (E, M, D)
    :param top_weights: their normalised filter weights (not renormalised over M), (E, M)
    :param hidden_in: the LSTM state fed into Z with o_t (before it), each (E, layers, hidden)
    :param ess: effective sample size of the weights, (E,)
    :param degenerate: rows whose weights were all −inf or NaN and fell back to uniform, (E,) bool
    """

    particles: th.Tensor
    log_weights: th.Tensor
    mean: th.Tensor
    top_states: th.Tensor
    top_weights: th.Tensor
    hidden_in: Hidden
    ess: th.Tensor
    degenerate: th.Tensor


class PriorSampler:
    """
    Draws initial particles: uniform over one of several boxes, each chosen with equal probability.

    Environments describe their start distribution with an ``initial_state_space`` attribute (a ``Box`` or a tuple of
    ``Box``); without one, the prior is uniform over the state space (whose bounds must then be finite).

    :param boxes: the boxes of the mixture
    """

    def __init__(self, boxes: spaces.Box | Sequence[spaces.Box]) -> None:
        boxes = [boxes] if isinstance(boxes, spaces.Box) else list(boxes)
        if not boxes:
            raise ValueError("The prior needs at least one Box")
        for box in boxes:
            if not isinstance(box, spaces.Box) or not (np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))):
                raise ValueError(
                    f"Initial particles are drawn uniformly from a box, so its bounds must be finite; got {box}. "
                    "Give the environment an `initial_state_space` attribute with finite bounds."
                )
        self.low = th.as_tensor(np.stack([b.low for b in boxes]), dtype=th.float32)
        self.high = th.as_tensor(np.stack([b.high for b in boxes]), dtype=th.float32)

    def sample(self, n_envs: int, n_particles: int, device: th.device, generator: gen.RandomSource = None) -> th.Tensor:
        """Particles of shape (n_envs, n_particles, D)."""
        low, high = self.low.to(device), self.high.to(device)
        which = gen.randint(low.shape[0], (n_envs, n_particles), generator, device)
        u = gen.rand((n_envs, n_particles, low.shape[1]), generator, device)
        return low[which] + u * (high[which] - low[which])


class ParticleFilter:
    """
    The SIR particle filter with a learned proposer (paper section 4.1, Algorithm 1).

    :param observation_model: Z_θ, scoring particles against observations
    :param proposer: P_φ, proposing particles from an observation
    :param transition: s' ~ T_ψ(s, a): a function (particles (E, K, D), actions (E, 1, A), generator) -> (E, K, D)
    :param prior: the sampler of initial particles
    :param n_particles: K
    :param resample_every: resample when ``steps % resample_every == 0`` (step 0 included, so that the proposer
        contributes from the first observation on)
    :param proposer_fraction: (K − K') / K, the share of particles proposed at each resampling
    :param top_m: M, the number of highest-weight particles handed to the planner
    :param resampling: the scheme that draws the K' kept particles (see :mod:`sb3_dualsmc.common.resampling`)
    :param resample_threshold: adaptive resampling: resample when the effective sample size falls below
        ``resample_threshold × K`` (in (0, 1]), instead of on the ``resample_every`` schedule (None)
    :param proposer_decay: the proposed share decays exponentially with the filter step t of the episode:
        K − K' = round(proposer_fraction × K × proposer_decay^t) (1.0: constant, the default)
    :param observed_dims: pairs (i, j) of a state component i that the observation holds without noise as its
        component j: every particle (predicted, kept or proposed) takes the observed value before it is weighted
        (:meth:`condition`); flat (tensor) observations only
    :param resample_jitter: h, the bandwidth of a regularised resampling (Musso, Oudjane & Le Gland 2001): each
        particle kept by the resampling moves by h · σ ⊙ ε, ε ~ N(0, I), σ the belief's weighted standard deviation
        per state component (the observed components are then reset to their observed values). 0: off, the
        paper's filter. Without it a component that T keeps fixed (a static target) is never rejuvenated: the cloud
        can only shrink onto the prior's draws nearest the truth. Musso et al.'s optimal Gaussian-kernel bandwidth
        is h = (4 / (d + 2))^(1 / (d + 4)) · K^(−1 / (d + 4)) for d hidden components (0.46 for d = 2, K = 100)
    :param compile: run the weight update (:meth:`update`: Z's LSTM step on o_t, Z's head on the K particles, the
        normalisation, the mean and the top-M) through ``torch.compile``, so that its ~80 small ops run as fused
        kernels; the same float32 arithmetic, so the same belief up to float rounding. The update draws nothing, so
        every mode uses it (the prediction and the resampling, which draw, stay eager)
    """

    def __init__(
        self,
        observation_model: ObservationModel,
        proposer: Proposer | None,
        transition: Callable[[th.Tensor, th.Tensor, gen.RandomSource], th.Tensor],
        prior: PriorSampler,
        n_particles: int = 100,
        resample_every: int = 8,
        proposer_fraction: float = 0.3,
        top_m: int = 3,
        resampling: str = "multinomial",
        resample_threshold: float | None = None,
        proposer_decay: float = 1.0,
        observed_dims: Sequence[tuple[int, int]] = (),
        resample_jitter: float = 0.0,
        compile: bool = False,
    ) -> None:
        if n_particles < 1:
            raise ValueError(f"n_particles (K) must be >= 1, got {n_particles}")
        if resample_every < 1:
            raise ValueError(f"resample_every must be >= 1, got {resample_every}")
        if not 0.0 <= proposer_fraction <= 1.0:
            raise ValueError(f"proposer_fraction must lie in [0, 1] (K' = K * (1 - fraction) <= K), got {proposer_fraction}")
        if not 1 <= top_m <= n_particles:
            raise ValueError(f"top_m (M) must lie in [1, n_particles={n_particles}], got {top_m}")
        if resampling not in rs.SCHEMES:
            raise ValueError(f"Unknown resampling scheme {resampling!r}, choose one of {sorted(rs.SCHEMES)}")
        if resample_threshold is not None and not 0.0 < resample_threshold <= 1.0:
            raise ValueError(f"resample_threshold must lie in (0, 1] (a share of K), got {resample_threshold}")
        if not 0.0 < proposer_decay <= 1.0:
            raise ValueError(f"proposer_decay must lie in (0, 1], got {proposer_decay}")
        if not (isinstance(resample_jitter, int | float) and np.isfinite(resample_jitter) and resample_jitter >= 0):
            raise ValueError(f"resample_jitter (the kernel bandwidth h) must be a finite number >= 0, got {resample_jitter!r}")
        self.resample_threshold = resample_threshold
        self.proposer_decay = proposer_decay
        self.resample_jitter = float(resample_jitter)
        self.observed_dims = tuple((int(i), int(j)) for i, j in observed_dims)
        # (state indices, observation indices) of observed_dims, built once: condition() runs every filter step
        self._observed_index = (
            (th.tensor([i for i, _ in self.observed_dims]), th.tensor([j for _, j in self.observed_dims]))
            if self.observed_dims
            else None
        )
        self.observation_model = observation_model
        self._image_feature: tuple[Any, th.Tensor] | None = None  # (o_t, its shared image feature), see update()
        self.proposer = proposer
        self.transition = transition
        self.prior = prior
        self.n_particles = n_particles
        self.resample_every = resample_every
        self.n_proposed = round(proposer_fraction * n_particles) if proposer is not None else 0
        self.top_m = top_m
        self.resample_scheme = rs.SCHEMES[resampling]
        self.compile = bool(compile)
        # the weight update (lines 4-6), compiled where asked (it draws nothing, so every mode may use it)
        self._compiled_update = th.compile(self._update, dynamic=False) if self.compile else None

    # --- beliefs ---------------------------------------------------------------------------------------------
    def initial_belief(self, n_envs: int, device: th.device, generator: gen.RandomSource = None) -> Belief:
        """Algorithm 1, line 1: K particles from the prior, uniform weights, zero LSTM state."""
        particles = self.prior.sample(n_envs, self.n_particles, device, generator)
        log_weights = th.full((n_envs, self.n_particles), -float(np.log(self.n_particles)), device=device)
        hidden = self.observation_model.initial_hidden(n_envs, device)
        return Belief(particles, log_weights, hidden, th.zeros(n_envs, dtype=th.long, device=device))

    def reset(self, belief: Belief, mask: th.Tensor, generator: gen.RandomSource = None) -> Belief:
        """Restart the belief of the environments where ``mask`` (E,) is True (their episode started)."""
        if not bool(mask.any()):
            return belief
        if isinstance(generator, gen.EnvGenerators):  # only the restarting envs draw: no env's noise depends on another's
            restart = mask.nonzero().squeeze(-1)
            drawn = self.initial_belief(restart.numel(), belief.particles.device, generator.subset(mask))
            return belief.index_copy(restart, drawn)
        fresh = self.initial_belief(belief.n_envs, belief.particles.device, generator)
        m = mask.view(-1, 1, 1)
        return Belief(
            th.where(m, fresh.particles, belief.particles),
            th.where(mask.view(-1, 1), fresh.log_weights, belief.log_weights),
            (th.where(m, fresh.hidden[0], belief.hidden[0]), th.where(m, fresh.hidden[1], belief.hidden[1])),
            th.where(mask, fresh.steps, belief.steps),
        )

    # --- Algorithm 1 -----------------------------------------------------------------------------------------
    def condition(self, particles: th.Tensor, obs: th.Tensor) -> th.Tensor:
        """
        Set the state components that the observation holds exactly (``observed_dims``) to their observed values.

        Where the observation contains some state components without noise (a robot's joint angles, say), their
        posterior is a point mass at the observed values: conditioning every particle on them leaves the particles
        to represent the hidden components only. (It drops the transition density of the observed components from
        the weights, exact when the hidden components do not influence them, such as a static target.)

        :param particles: particle states, shape (E, K, D)
        :param obs: observations, shape (E, obs_dim), in the environment's units (not normalised)
        :return: the particles with ``particles[..., i] = obs[:, j]`` for every pair (i, j), shape (E, K, D); the same
            tensor when there are no observed components
        """
        if self._observed_index is None:
            return particles
        state_idx, obs_idx = self._observed_index
        if state_idx.device != particles.device:  # moved once, on first use on a device
            self._observed_index = state_idx, obs_idx = state_idx.to(particles.device), obs_idx.to(particles.device)
        values = obs.index_select(-1, obs_idx).to(particles.dtype)
        values = values.unsqueeze(1).expand(-1, particles.shape[1], -1)
        return particles.index_copy(-1, state_idx, values)

    def update(self, belief: Belief, obs: th.Tensor) -> tuple[Belief, BeliefSummary]:
        """
        Weight the particles by the new observation: log w_k += log Z_θ(o_t, s_k) (Algorithm 1, line 4), then the
        belief mean (line 5) and the top-M particles (line 6). With ``observed_dims``, the particles first take the
        observed values of those components.

        :param belief: the belief whose particles were predicted to time t
        :param obs: o_t, shape (E, obs_dim), or a dict of (E, ...) tensors
        """
        if self._compiled_update is None:
            return self._update(belief, obs)
        # Z's LSTM step reads an nn.LSTM's parameters (not its forward), which dynamo traces only with allow_rnn
        # (one patch for every call: a new one per call would leak a ContextVar each)
        with allow_rnn():
            return self._compiled_update(belief, obs)

    def _update(self, belief: Belief, obs: th.Tensor) -> tuple[Belief, BeliefSummary]:
        """:meth:`update`, eager (what ``compile`` compiles)."""
        # an image encoder that Z shares with P runs once per observation: kept for the resampling of the same o_t
        image_feature = self.observation_model.image_feature(obs) if isinstance(obs, dict) else None
        self._image_feature = (obs, image_feature) if image_feature is not None else None
        extra = () if image_feature is None else (image_feature,)
        belief = replace(belief, particles=self.condition(belief.particles, obs))
        features, hidden = self.observation_model.encode(obs, belief.hidden, *extra)
        log_z = th.nn.functional.logsigmoid(self.observation_model.logits(features, belief.particles))
        log_weights, degenerate = rs.normalize_log_weights(belief.log_weights + log_z)
        weights = log_weights.exp()
        w = weights.unsqueeze(-1)
        mean = th.where(w > 0, w * belief.particles, 0.0).sum(1)  # a zero-weight particle (even inf or NaN) adds nothing
        top_log_weights, top_idx = log_weights.topk(self.top_m, dim=-1)  # rank on the log scale: no underflow ties
        top_weights = top_log_weights.exp()
        top_states = belief.particles.gather(1, top_idx.unsqueeze(-1).expand(-1, -1, belief.particles.shape[-1]))
        summary = BeliefSummary(
            particles=belief.particles,
            log_weights=log_weights,
            mean=mean,
            top_states=top_states,
            top_weights=top_weights,
            hidden_in=belief.hidden,
            ess=rs.effective_sample_size(log_weights),
            degenerate=degenerate,
        )
        return replace(belief, log_weights=log_weights, hidden=hidden), summary

    def resample(self, belief: Belief, obs: th.Tensor, generator: gen.RandomSource = None) -> Belief:
        """
        Algorithm 1, lines 9-11, for the environments whose resampling is due (:meth:`is_due`): K' particles drawn by
        weight and K − K' proposed by P_φ(o_t, ε); all weights uniform afterwards.

        :param belief: the weighted belief at time t
        :param obs: o_t, shape (E, obs_dim) or a dict of (E, ...) tensors, for the proposer
        """
        due = self.is_due(belief)
        if not bool(due.any()):
            return belief
        if isinstance(generator, gen.EnvGenerators) and not bool(due.all()):
            # per-env generators: only the envs that resample draw, so that no env's noise depends on the others'
            rows = due.nonzero().squeeze(-1)
            resampled = self.resample(belief.index_select(rows), observation_rows(obs, rows), generator.subset(due))
            return belief.index_copy(rows, resampled)
        cached = self._image_feature
        extra = (cached[1],) if cached is not None and cached[0] is obs else ()  # the shared image feature of o_t
        weights, dim = belief.log_weights.exp(), belief.particles.shape[-1]
        jitter = self._jitter_scale(belief.particles, weights)  # (E, 1, D), None when off
        if self.proposer_decay == 1.0 or self.n_proposed == 0:  # constant share: K' drawn by weight, K − K' proposed
            n_kept = self.n_particles - self.n_proposed
            parts = []
            if n_kept > 0:
                ancestors = self.resample_scheme(weights, n_kept, generator)
                kept = belief.particles.gather(1, ancestors.unsqueeze(-1).expand(-1, -1, dim))
                parts.append(self._rejuvenate(kept, jitter, generator))
            if self.n_proposed > 0:
                assert self.proposer is not None
                parts.append(self.proposer(obs, self.n_proposed, generator, *extra))
            particles = th.cat(parts, dim=1) if len(parts) > 1 else parts[0]
        else:  # decaying share: K − K'_e differs per environment; slots j >= K'_e take proposals
            assert self.proposer is not None
            n_proposed = th.round(self.n_proposed * self.proposer_decay ** belief.steps.double()).long()
            n_kept = (self.n_particles - n_proposed).unsqueeze(-1)  # (E, 1)
            ancestors = self.resample_scheme(weights, self.n_particles, generator)
            # a random order, so that the first K'_e of the K draws are an unbiased subsample (systematic draws are
            # sorted along the CDF)
            order = gen.rand(ancestors.shape, generator, ancestors.device).argsort(dim=1)
            ancestors = ancestors.gather(1, order)
            kept = self._rejuvenate(belief.particles.gather(1, ancestors.unsqueeze(-1).expand(-1, -1, dim)), jitter, generator)
            proposals = self.proposer(obs, self.n_proposed, generator, *extra)
            slot = th.arange(self.n_particles, device=ancestors.device).unsqueeze(0)
            which = (slot - n_kept).clamp(0, self.n_proposed - 1)
            proposed = proposals.gather(1, which.unsqueeze(-1).expand(-1, -1, dim))
            particles = th.where((slot >= n_kept).unsqueeze(-1), proposed, kept)
        particles = self.condition(particles, obs)  # the proposals, too, hold the observed components as observed
        uniform = th.full_like(belief.log_weights, -float(np.log(self.n_particles)))
        return replace(
            belief,
            particles=th.where(due.view(-1, 1, 1), particles, belief.particles),
            log_weights=th.where(due.view(-1, 1), uniform, belief.log_weights),
        )

    def _jitter_scale(self, particles: th.Tensor, weights: th.Tensor) -> th.Tensor | None:
        """h · the belief's weighted standard deviation per component, (E, 1, D); None without ``resample_jitter``."""
        if self.resample_jitter == 0.0:
            return None
        w = weights.unsqueeze(-1)
        mean = (w * particles).sum(1, keepdim=True)
        return self.resample_jitter * (w * (particles - mean).pow(2)).sum(1, keepdim=True).sqrt()

    @staticmethod
    def _rejuvenate(particles: th.Tensor, scale: th.Tensor | None, generator: gen.RandomSource) -> th.Tensor:
        """The regularised resampling's move: each resampled particle plus a Gaussian kernel draw of std ``scale``."""
        if scale is None:
            return particles
        noise = gen.randn(particles.shape, generator, particles.device, particles.dtype)
        return particles + scale * noise

    def is_due(self, belief: Belief) -> th.Tensor:
        """(E,) booleans: the environments whose resampling is due, by schedule or (adaptive) by ESS."""
        if self.resample_threshold is not None:
            return rs.effective_sample_size(belief.log_weights) < self.resample_threshold * self.n_particles
        return belief.steps % self.resample_every == 0

    def predict(self, belief: Belief, actions: th.Tensor, generator: gen.RandomSource = None) -> Belief:
        """
        Algorithm 1, line 13: s_{t+1}^k ~ T_ψ(s_t^k, a_t) for every particle.

        :param actions: a_t (scaled to [-1, 1]), shape (E, A)
        """
        particles = self.transition(belief.particles, actions.unsqueeze(1), generator)
        return replace(belief, particles=particles, steps=belief.steps + 1)


class ObservedStateFilter:
    """
    The "filter" of a fully observed environment: the observation is the true state, and the belief is that state
    with certainty (the paper's full-observation sanity check: the true state given as the top-M particles).

    It has :class:`ParticleFilter`'s interface, with one particle per environment: ``update`` sets it to the
    observation; ``resample`` and ``predict`` only advance the step counter.

    :param top_m: M, the number of copies of the state handed to the planner
    :param state_dim: D
    :param lstm_shape: (layers, hidden) of the (unused) LSTM state kept in the belief, for a uniform state format
    """

    n_particles = 1

    def __init__(self, top_m: int, state_dim: int, lstm_shape: tuple[int, int]) -> None:
        self.top_m = top_m
        self.state_dim = state_dim
        self.lstm_shape = lstm_shape

    def initial_belief(self, n_envs: int, device: th.device, generator: gen.RandomSource = None) -> Belief:
        return Belief(
            th.zeros(n_envs, 1, self.state_dim, device=device),
            th.zeros(n_envs, 1, device=device),
            (th.zeros(n_envs, *self.lstm_shape, device=device), th.zeros(n_envs, *self.lstm_shape, device=device)),
            th.zeros(n_envs, dtype=th.long, device=device),
        )

    def reset(self, belief: Belief, mask: th.Tensor, generator: gen.RandomSource = None) -> Belief:
        return replace(belief, steps=th.where(mask, th.zeros_like(belief.steps), belief.steps))

    def update(self, belief: Belief, obs: th.Tensor) -> tuple[Belief, BeliefSummary]:
        particles = obs.unsqueeze(1)
        belief = replace(belief, particles=particles, log_weights=th.zeros_like(belief.log_weights))
        n = obs.shape[0]
        summary = BeliefSummary(
            particles=particles,
            log_weights=belief.log_weights,
            mean=obs,
            top_states=particles.expand(-1, self.top_m, -1),
            top_weights=th.full((n, self.top_m), 1.0 / self.top_m, device=obs.device),
            hidden_in=belief.hidden,
            ess=th.ones(n, device=obs.device),
            degenerate=th.zeros(n, dtype=th.bool, device=obs.device),
        )
        return belief, summary

    def resample(self, belief: Belief, obs: th.Tensor, generator: gen.RandomSource = None) -> Belief:
        return belief

    def predict(self, belief: Belief, actions: th.Tensor, generator: gen.RandomSource = None) -> Belief:
        return replace(belief, steps=belief.steps + 1)


class LSTMFilter(ObservedStateFilter):
    """
    The paper's "LSTM filter" baseline: an LSTM over the observations regresses the state, and the planner plans on
    that estimate (given as the top-M particles, as with SMCP on the top-1 particle). No particles, no resampling.

    :param estimator: the LSTM state estimator
    :param top_m: M
    :param state_dim: D
    """

    def __init__(self, estimator: LSTMStateEstimator, top_m: int, state_dim: int) -> None:
        super().__init__(top_m, state_dim, (estimator.lstm_layers, estimator.lstm_hidden_size))
        self.estimator = estimator

    def reset(self, belief: Belief, mask: th.Tensor, generator: gen.RandomSource = None) -> Belief:
        fresh = self.initial_belief(belief.n_envs, belief.particles.device)
        m = mask.view(-1, 1, 1)
        return replace(
            belief,
            hidden=(th.where(m, fresh.hidden[0], belief.hidden[0]), th.where(m, fresh.hidden[1], belief.hidden[1])),
            steps=th.where(mask, fresh.steps, belief.steps),
        )

    def update(self, belief: Belief, obs: th.Tensor) -> tuple[Belief, BeliefSummary]:
        hidden_in = belief.hidden
        features, hidden = self.estimator.encode(obs, hidden_in)
        belief, summary = super().update(replace(belief, hidden=hidden), self.estimator.estimate(features))
        return belief, replace(summary, hidden_in=hidden_in)
