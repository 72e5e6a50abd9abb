"""DualSMC: the algorithm class that wires the particle filter, the planner and the networks to SB3."""

import math
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import fields, is_dataclass
from functools import cache, partial
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import unwrap_vec_normalize
from torch import nn
from torch.nn import functional as F

from sb3_dualsmc.common import generators as gen
from sb3_dualsmc.common.allocator import retain_freed_memory
from sb3_dualsmc.common.buffers import BeliefDictReplayBuffer, BeliefReplayBuffer
from sb3_dualsmc.common.networks import (
    Observation,
    allow_rnn,
    frozen_call,
    observation_batch_size,
    reduced_precision_copy,
    refresh_copy,
)
from sb3_dualsmc.common.particle_filter import (
    Belief,
    BeliefSummary,
    LSTMFilter,
    ObservedStateFilter,
    ParticleFilter,
    PriorSampler,
)
from sb3_dualsmc.common.planner import PlanResult, SMCPlanner
from sb3_dualsmc.dualsmc.policies import CnnPolicy, DualSMCPolicy, MlpPolicy, MultiInputPolicy
from sb3_dualsmc.dualsmc.update_process import BatchIndices, UpdateProcess, start_learner

SelfDualSMC = TypeVar("SelfDualSMC", bound="DualSMC")

PROPOSER_LOSSES = ("adversarial", "l2", "density", "none")
PLANNERS = ("dualsmc", "smcp", "pi_smcp")

#: Seed of the private generators that make ``predict(..., deterministic=True)`` a function of (obs, state); each env
#: mixes it with its belief's filter steps (:func:`deterministic_generator`).
DETERMINISTIC_SEED = 0
#: With ``mixed_precision``, the planner runs its hidden layers in bfloat16 from this many rows (n_envs × N × M) on:
#: below it, one env's 90-row matmuls are faster in float32 (measured in benchmarks/speed.py, docs/results.md)
PLANNER_MIXED_PRECISION_MIN_ROWS = 256


#: ``torch.compile`` options of ``compile_planner="max-autotune"``: random ops keep eager kernels on the global RNG
#: (``fallback_random``, so the draws are eager's), and every matrix product goes through inductor's C++ GEMM template
#: (AMX micro-kernels for bfloat16): one choice each, so nothing is timed to choose between kernels (the kernels, and
#: a seeded run, are the same in every process); the wrapper that calls the kernels is C++ too
_GEMM_TEMPLATE_OPTIONS: dict[str, Any] = {
    "fallback_random": True,
    "max_autotune": True,
    "max_autotune_gemm_backends": "CPP",
    "cpp_wrapper": True,
}


def _sample_next_states(transition: nn.Module, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """s' ~ T(s, a) on the global RNG (what ``compile_filter`` compiles for the filter's prediction)."""
    return transition.sample(states, actions)[0]


def _discriminator_loss(logits: th.Tensor, n_k: int, n_proposals: int, n_uniform: int) -> th.Tensor:
    """
    Z's loss (eq. 2) from its logits (B, 1 + n_k + n_proposals + n_uniform): the true state scored high, each kind of
    negative (the filter's n_k particles, P's proposals, the uniform states) scored low, averaged within its kind.
    """
    z_loss = -(F.logsigmoid(logits[:, 0]) + F.logsigmoid(-logits[:, 1 : 1 + n_k]).mean(-1))
    if n_proposals:
        z_loss = z_loss - F.logsigmoid(-logits[:, 1 + n_k : 1 + n_k + n_proposals]).mean(-1)
    if n_uniform:
        z_loss = z_loss - F.logsigmoid(-logits[:, -n_uniform:]).mean(-1)
    return z_loss.mean()


def _regression_proposer_loss(
    proposals: th.Tensor, states: th.Tensor, normalize: nn.Module, kind: str, bandwidth: float
) -> th.Tensor:
    """P's loss without Z: ``kind`` "l2" (the proposals (B, n, D) regress to the true state (B, D), normalised) or
    "density" (−log of the true state's likelihood under the proposals' Gaussian mixture of ``bandwidth``, DPF)."""
    sq = (normalize(proposals.float()) - normalize(states).unsqueeze(1)).pow(2).sum(-1)
    if kind == "l2":
        return sq.mean()
    h, d = bandwidth, proposals.shape[-1]
    log_kernel = -0.5 * sq / h**2 - d * math.log(h) - 0.5 * d * math.log(2 * math.pi)
    return -(th.logsumexp(log_kernel, dim=1) - math.log(proposals.shape[1])).mean()


def _reads_shared_pass(shared_pass: bool, proposals: th.Tensor | None, proposer_loss: str) -> bool:
    """Whether P's loss reads Z's pass over the proposals: ``shared_proposal_pass`` on, P proposing, P adversarial."""
    return shared_pass and proposals is not None and proposer_loss == "adversarial"


def _shared_pass_losses(
    z_model: nn.Module, features: th.Tensor, candidates: list[th.Tensor], n_k: int, n_proposals: int, n_uniform: int
) -> tuple[th.Tensor, th.Tensor]:
    """
    Z's loss and the adversarial P's loss (eq. 2) from one pass of Z's head (``shared_proposal_pass``): the
    candidates are the true state, the n_k particles, the proposals (not detached) and the uniform negatives; Z's
    loss trains Z on all of them as data, P's reads the proposals' logits as if Z were frozen
    (:meth:`~sb3_dualsmc.common.networks.ObservationModel.logits_two_stream`). Call under the update's autocast.
    """
    start = 1 + n_k
    logits, fooled = z_model.logits_two_stream(features, th.cat(candidates, dim=1), start, start + n_proposals)
    z_loss = _discriminator_loss(logits.float(), n_k, n_proposals, n_uniform)
    return z_loss, -F.logsigmoid(fooled.float()).mean()


def _filter_loss_values(
    z_model: nn.Module,
    proposer: nn.Module | None,
    condition: Callable[[th.Tensor, Any], th.Tensor],
    observations: th.Tensor,
    hidden: tuple[th.Tensor, th.Tensor],
    states: th.Tensor,
    particles: th.Tensor,
    noise: th.Tensor | None,
    uniform: th.Tensor | None,
    proposer_loss: str,
    density_bandwidth: float,
    normalize: nn.Module,
    autocast: dict[str, Any],
    shared_pass: bool = False,
) -> tuple[th.Tensor, th.Tensor | None]:
    """
    The adversarial filter's two losses (eq. 2) from given draws, as :meth:`DualSMC._filter_losses` computes them, in
    one function that ``compile_update`` compiles. P's loss is scored by Z with Z's parameters detached
    (``frozen_call``) and Z's loss sees P's proposals detached, so the gradient of their sum trains each network by
    its own loss only; with ``shared_pass`` one pass of Z's head gives both losses those gradients.

    :param observations: o_t, shape (B, obs_dim)
    :param hidden: Z's LSTM state before o_t, each (B, layers, hidden)
    :param states: the true states, (B, D)
    :param particles: the filter's particles used as negatives, (B, n, D)
    :param noise: P's noise ε, (B, n, noise_dim), None without a proposer
    :param uniform: uniform negatives (not yet conditioned), (B, n_u, D), or None
    :param normalize: the policy's state normaliser (the "l2" and "density" proposer losses compare normalised states)
    :param shared_pass: the adversarial P's loss reads Z's pass over the proposals (``shared_proposal_pass``)
    :return: Z's loss and P's loss (None without a proposer)
    """
    n_k = particles.shape[1]
    with th.autocast(**autocast):
        features, _ = z_model.encode(observations, hidden)
        proposals = proposer.propose(observations, noise) if proposer is not None and noise is not None else None
    candidates = [states.unsqueeze(1), particles]
    shared = _reads_shared_pass(shared_pass, proposals, proposer_loss)
    if proposals is not None:
        proposals = condition(proposals, observations)
        candidates.append(proposals if shared else proposals.detach())
    if uniform is not None:
        candidates.append(condition(uniform, observations))
    n_proposals = 0 if proposals is None else proposals.shape[1]
    n_uniform = 0 if uniform is None else uniform.shape[1]
    if shared:  # one pass of Z's head for both losses: the proposals as Z's negatives and as what P's loss scores
        with th.autocast(**autocast):
            return _shared_pass_losses(z_model, features, candidates, n_k, n_proposals, n_uniform)
    with th.autocast(**autocast):
        logits = z_model.logits(features, th.cat(candidates, dim=1)).float()
    z_loss = _discriminator_loss(logits, n_k, n_proposals, n_uniform)
    if proposals is None:
        return z_loss, None
    if proposer_loss == "adversarial":  # non-saturating generator loss, scored by a frozen Z
        with th.autocast(**autocast):
            scored = z_model.normalizer.features(proposals)
            fooled = frozen_call(z_model.head, features.detach(), scored).squeeze(-1).float()
        return z_loss, -F.logsigmoid(fooled).mean()
    return z_loss, _regression_proposer_loss(proposals, states, normalize, proposer_loss, density_bandwidth)


def _rl_loss_values(
    policy: nn.Module,
    data: Any,
    inputs: tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor],
    noises: tuple[th.Tensor, th.Tensor],
    ent_coef: th.Tensor,
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """
    The losses of T (and its reward head), the critic Q and the policy π (Algorithm 2, line 6 and SAC on the belief)
    from given noise, as :meth:`DualSMC._rl_losses` computes them (eager, or compiled by ``compile_update``).

    :param data: the replay batch
    :param inputs: what π sees of the next belief and of the belief (mean (B, D), top-M (B, M, D) each)
    :param noises: π's noise ε for the next action and for the action scored by Q, each (B, action_dim)
    :param ent_coef: α (detached)
    :return: T's loss, the reward head's, Q's, π's, and log π of π's actions (detached, for α's loss)
    """
    next_mean, next_top, mean, top = inputs
    # Transition model T_ψ: Gaussian likelihood of s' − s, and its reward head (Algorithm 2, line 6), on the one-step
    # transition (s_t, a_t, r_t, s_{t+1}) even when the critic's targets are n-step returns.
    log_prob, predicted_reward = policy.transition_model.log_prob(data.states, data.actions, data.step_next_states)
    transition_loss = -log_prob.mean()
    # Huber: ±100 rewards must not swamp the NLL
    reward_loss = F.smooth_l1_loss(predicted_reward, data.step_rewards.squeeze(-1))

    # Critic Q_ω on the true state (SAC; the policy's next action comes from the next belief).
    with th.no_grad():
        next_actions, next_log_pi = policy.actor.sample(next_top, next_mean, noise=noises[0])
        next_q = policy.critic_target.min_q(data.next_states, next_actions) - ent_coef * next_log_pi
        rewards, dones = data.rewards.squeeze(-1), data.dones.squeeze(-1)
        target_q = rewards + (1.0 - dones) * data.discounts.squeeze(-1) * next_q  # γ^n for n-step returns
    current_q = policy.critic(data.states, data.actions)
    critic_loss = 0.5 * ((current_q - target_q.unsqueeze(0)) ** 2).mean(-1).sum()

    # Policy π_ρ on the belief, scored by the critic (parameters frozen) on the true state.
    actions_pi, log_pi = policy.actor.sample(top, mean, noise=noises[1])
    actor_loss = (ent_coef * log_pi - policy.critic.min_q(data.states, actions_pi, frozen=True)).mean()
    return transition_loss, reward_loss, critic_loss, actor_loss, log_pi.detach()


def _where(mask: th.Tensor, a: Any, b: Any) -> Any:
    """Row-wise select between two beliefs (or summaries, or tensors): ``a`` where ``mask`` (E,) is True."""
    if isinstance(a, th.Tensor):
        return th.where(mask.view(-1, *([1] * (a.dim() - 1))), a, b)
    if isinstance(a, tuple):
        return tuple(_where(mask, x, y) for x, y in zip(a, b, strict=True))
    assert is_dataclass(a)
    return type(a)(**{f.name: _where(mask, getattr(a, f.name), getattr(b, f.name)) for f in fields(a)})


class LossTerm(NamedTuple):
    """One loss of a gradient update: a function that computes it, and the parameters its gradient goes to (None:
    every leaf it reaches, by ``backward()``; a list: only those, by ``torch.autograd.grad``, so that a loss scored
    by another network does not train that network)."""

    compute: Callable[[], th.Tensor]
    parameters: list[th.Tensor] | None = None


def _backward(term: LossTerm) -> None:
    """Accumulate the gradient of one loss term into its parameters' ``.grad``."""
    _backward_loss(term.compute(), term.parameters)


def _backward_loss(loss: th.Tensor, parameters: list[th.Tensor] | None) -> None:
    if parameters is None:
        loss.backward()
        return
    grads = th.autograd.grad(loss, parameters, allow_unused=True)
    for param, grad in zip(parameters, grads, strict=True):
        if grad is not None:
            param.grad = grad if param.grad is None else param.grad + grad


def _backward_losses(losses: list[tuple[th.Tensor, list[th.Tensor] | None]], threads: int | None = None) -> None:
    """The backward passes of losses whose forward passes have run (``async_update``'s worker)."""
    if threads is not None:
        th.set_num_threads(threads)
    for loss, parameters in losses:
        _backward_loss(loss, parameters)


def _backward_all(terms: list[LossTerm], threads: int | None = None) -> None:
    if threads is not None:
        th.set_num_threads(threads)
    for term in terms:
        _backward(term)


class _PendingUpdate(NamedTuple):
    """A gradient update whose backward pass runs on the worker thread (``async_update``); its optimizer step is
    applied by :meth:`DualSMC._finish_update`."""

    future: Future
    optimizers: list[th.optim.Optimizer]
    logs: dict[str, list[float]]


@cache
def cpu_has_amx_bf16() -> bool:
    """Whether this CPU has AMX bf16 (``/proc/cpuinfo``), where ``mixed_precision="auto"`` turns bfloat16 on."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            return "amx_bf16" in cpuinfo.read()
    except OSError:
        return False


def deterministic_generator(steps: np.ndarray, device: th.device | str) -> gen.EnvGenerators:
    """
    The generators of one deterministic ``predict`` call, one per env: env e's is seeded by :data:`DETERMINISTIC_SEED`
    and the filter steps of its belief (0 for a new episode), so that its action is a function of its own (observation,
    state) and yet successive steps of an episode draw fresh noise. (One fixed seed for every call would give each
    particle slot the same transition noise at every step: between two resamplings it would add up linearly, not as a
    random walk.) Each env draws its noise from its own generator (:class:`~sb3_dualsmc.common.generators.EnvGenerators`),
    so an env's noise does not depend on the envs beside it in the batch.

    :param steps: filter steps of each env's belief, shape (n_envs,)
    :param device: where the generators draw
    """
    steps = np.asarray(steps).ravel()
    return gen.EnvGenerators.seeded([gen.mixed_seed(DETERMINISTIC_SEED, step) for step in steps], device)


class DualSMC(OffPolicyAlgorithm):
    """
    DualSMC: an adversarially trained particle filter and an SMC planner on its belief, for continuous POMDPs.

    Paper: "DualSMC: Tunneling Differentiable Filtering and Planning under Continuous POMDPs", Wang et al., IJCAI 2020,
    https://www.ijcai.org/proceedings/2020/579

    Each environment step (Algorithm 1): the particles are weighted by the observation model, the planner
    (Algorithm 2) picks an action from the belief mean and the top-M particles, then the particles are resampled
    (K' by weight, K − K' proposed) on schedule and advanced by the transition model. Each gradient step trains the
    transition model on (s, a, s', r), the observation model and the proposer adversarially (eq. 2), a SAC-style twin
    critic on the true state, and the policy on the belief.

    The environment must put the true state in ``info["state"]`` (after ``reset`` and every ``step``) and expose its
    state space as a ``state_space`` attribute (a ``Box``). Initial particles are drawn from the environment's
    ``initial_state_space`` (a ``Box`` or a tuple of ``Box``, uniform over one chosen with equal probability) when it
    has one, otherwise uniformly over the state space.

    :param policy: the policy (``"MlpPolicy"``)
    :param env: the environment (or its Gymnasium id)
    :param learning_rate: Adam learning rate of every network (a constant or a schedule)
    :param buffer_size: replay capacity (transitions)
    :param learning_starts: environment steps of uniformly random actions before learning starts
    :param batch_size: minibatch size of each gradient step
    :param tau: Polyak coefficient of the target critic
    :param gamma: discount factor
    :param train_freq: update the model every ``train_freq`` steps (an int or a (frequency, unit) tuple)
    :param gradient_steps: gradient steps after each rollout (-1: as many as environment steps collected)
    :param action_noise: exploration noise added to the executed (planned) action while learning, in the [-1, 1]
        scaled action space, then clipped (e.g. SB3's ``OrnsteinUhlenbeckActionNoise``: temporally correlated, so
        the agent wanders further than with independent noise; reset at episode ends). ``predict`` never adds it.
    :param exploration_episodes: probability (0-1) that a training episode, drawn per environment at each episode
        start, is an exploration episode acted as during ``learning_starts`` (uniform random actions plus
        ``action_noise``) instead of by the planner; the filter still runs and every transition is stored. It keeps
        feeding the replay buffer with the regions that the current policy no longer visits (an episode-level
        ε-greedy). 0 (default): every episode after ``learning_starts`` is planned.
    :param n_steps: the critic's targets are n-step returns r_t + … + γ^{n−1} r_{t+n−1} + γ^n Q(s_{t+n}, a') (cut at
        episode ends), with a' from the belief after o_{t+n}; 1 (default): the one-step target of SAC. The transition
        model and its reward head always learn from the one-step transition (s_t, a_t, r_t, s_{t+1}).
    :param n_particles: K, particles per environment
    :param resample_every: resample the particles every ``resample_every`` filter steps (the first included)
    :param proposer_fraction: (K − K') / K, the share of the particles that the proposer replaces at a resampling
    :param top_m: M, the number of highest-weight particles the planner and the policy see
    :param n_trajectories: N, planning trajectories
    :param planning_horizon: H, planning steps per trajectory
    :param planner_resample_every: resample the planning trajectories every ``planner_resample_every`` planning steps
    :param resampling: the resampling scheme of the filter and the planner (``"multinomial"`` or ``"systematic"``)
    :param resample_threshold: adaptive resampling: resample when the ESS falls below ``resample_threshold × K``
        instead of every ``resample_every`` steps (None: the paper's fixed schedule)
    :param proposer_decay: the proposed share decays as proposer_fraction × proposer_decay^t over the episode's
        filter steps t (1.0: constant; the paper mentions both)
    :param resample_jitter: h, the bandwidth of a regularised resampling: each resampled particle moves by h times
        the belief's weighted std per component, so that components T keeps fixed are rejuvenated (0: off, the
        paper's filter; see :class:`~sb3_dualsmc.common.particle_filter.ParticleFilter`)
    :param proposer_loss: how the proposer P is trained: ``"adversarial"`` (fool Z, the paper's method), ``"l2"``
        (regress the proposals to the true state), ``"density"`` (DPF-style: maximise the likelihood of the true state
        under a Gaussian mixture of the proposals) or ``"none"`` (no proposer: all K particles are resampled)
    :param density_bandwidth: the mixture's kernel std for ``proposer_loss="density"``, in normalised state units
        (the state space mapped to [-1, 1])
    :param planner: ``"dualsmc"`` (DualSMC-P on the top-M particles and the mean, Algorithm 2), ``"smcp"`` (SMCP on
        the top-1 particle: π and the planner see the most likely particle as the state) or ``"pi_smcp"``
        (particle-independent SMCP, Appendix A, Algorithm 3: N trajectories from each of the top-M particles, each
        planned as if that particle were the state, starting with its filter weight; the M·N are weighted, resampled
        and drawn from jointly). Where the planner plans on one state (SMCP, or a point belief: ``full_observation``,
        the LSTM filter), T and Q advance and score that state once and π is shown it repeated M times
    :param filter_type: ``"particle"`` (the adversarial particle filter) or ``"lstm"`` (the paper's "LSTM filter"
        baseline: an LSTM over the observations regresses the state, trained by squared error to the true state,
        and the planner plans on the estimate as on the top-1 particle)
    :param discriminator_negatives: how many of the filter's K particles, and how many proposals, each transition
        contributes to Z's loss as negatives (None: all K and K proposals, as the paper). A uniform subsample without
        replacement keeps the loss unbiased and makes the update much cheaper. The filter's particles enter unweighted
        (the stored cloud before resampling, as the authors' code), where eq. 2 writes s_old, the particles resampled
        by weight. Deliberately: the unweighted cloud (resampled at the last resampling, then only propagated) is a
        reference broader than the posterior, against which Z's optimum is a density ratio that still ranks the
        particles, while against draws from the posterior itself Z's optimum would flatten to 1/2 wherever the belief
        is already right.
    :param discriminator_uniform_negatives: states drawn uniformly from the (bounded) state space that each transition
        adds to Z's loss as a third set of negatives (0: none, the paper). The paper's negatives (the filter's and the
        proposer's particles) follow the filter, so Z learns p(s | o) against a moving reference and can score states
        that the filter never visits (e.g. the mirror floor) arbitrarily; a fixed uniform reference makes Z's optimum
        a monotone function of p(s | o) / u(s) wherever the others are absent.
    :param mixed_precision: run the discriminator's large batch (B × (1 + 2 × negatives) rows), and the planner when
        it plans for several envs at once (n_envs × N × M ≥ 256 rows), under bfloat16 autocast; every network's
        output layer stays float32. ``"auto"``: on CUDA with bf16 support, and on CPUs with AMX (where it is 2-3×
        faster at these batch sizes).
    :param parallel_update: compute each gradient update's losses on two threads: Z's loss on the calling thread (with
        P's, from the same pass, under ``shared_proposal_pass``), the others on a worker (they train disjoint
        parameters, so the update is the same as on one thread). The ops are too small for torch's intra-op threads
        to pay, so two threads of half the budget each are faster: while ``learn`` runs, acting and each update thread
        get ``torch.get_num_threads() // 2`` intra-op threads. ``"auto"``: on CPU when torch may use two threads or
        more and several envs are acted for in one batch (with one env, acting at half the threads costs what the
        update gains: docs/results.md, "Speed")
    :param async_update: overlap each ``train`` call's last gradient update with the next env step: its batch, its
        random draws and its forward passes run on the calling thread, its backward pass on a worker thread while
        the agent acts (filter update and planner), and its optimizer step is applied before the next update and at
        the end of ``learn``. Acting then uses the parameters of one update earlier (as if the update came one
        env step later); everything else, and every random draw, is as without it, and the run stays reproducible
        under a seed. While ``learn`` runs, acting and the worker get ``torch.get_num_threads() // 2`` intra-op threads
        each, so it pays with two threads or more. A model saved while an update is pending (a callback during
        ``learn``) holds the parameters that acting uses, without the pending update.
    :param update_process: run the gradient updates in a second process (an actor-learner split on one machine,
        :mod:`sb3_dualsmc.dualsmc.update_process`): the learner holds copies of the model and the replay buffer and
        updates while this process acts, the two in lock-step one update apart, so that each env step uses the
        parameters of one update earlier (as ``async_update``) and one env trains at 1 / max(acting, update) instead
        of 1 / (acting + update). Unlike threads, the two processes do not contend for Python's GIL. It pays where
        the update on one thread is shorter than acting plus the update taking turns: one env on a 2-core AMD EPYC,
        ``discriminator_negatives=8``, 25.2 → 30.9 env steps/s; at 4, 24.9 → 35.9; at 16 nothing, as the update on
        one thread (44 ms) is then the bottleneck (docs/results.md, "Session 31's lever"). The updates draw from the
        learner's own random streams (seeded from the model's torch RNG), so a run is reproducible under a seed but
        differs from the run without it.
        While ``learn`` runs, acting and the learner get half of ``torch.get_num_threads()`` each (at least one).
        The learner starts at the first update of each ``learn`` call (the model and the whole replay buffer are
        pickled to a spawned interpreter: seconds, and the buffer's memory twice) and ends with it, handing back its
        optimizer states (``train`` called outside ``learn`` updates in this process, with nothing to overlap);
        ``save`` during ``learn`` (a callback) first waits for the pending update. CPU only, without ``VecNormalize``,
        not with ``async_update``; hyperparameters and parameters cannot be changed while it runs.
        ``"filter"``: the learner runs only the particle filter's losses (Z's and P's, eq. 2), and this process the
        losses of T, Q, π and α on the same batches, while it would otherwise wait for the learner (where the learner
        is the slower side: the RL losses are a fifth of the update at the paper's floor sizes). Acting then uses the
        filter's parameters of one update earlier and the RL networks' of the latest update. Particle filter only. One
        env at 8 + 8 negatives on the AMD EPYC with both compiles: 29.1 → 32.0 env steps/s against ``True``
        (docs/results.md, "Session 39").
    :param tune_allocator: at the start of ``learn``, make glibc's malloc keep freed memory for reuse
        (:func:`sb3_dualsmc.common.allocator.retain_freed_memory`), so that the update's few-MB tensors stop
        page-faulting at every update (about 3,000 faults per update at the paper's floor sizes; with one env,
        ``learn`` 19.0 → 25.9 env steps/s, with 8 envs within noise: docs/results.md, "Speed"). It is a setting of
        the whole process, kept after ``learn`` returns; the process's resident memory then stays at its high-water
        mark. ``"auto"``: on with a CPU device where the C library is glibc (Linux); elsewhere it does nothing.
    :param compile_planner: run the planner (Algorithm 2) through ``torch.compile`` when it draws from the global RNG
        (while ``learn`` acts, and ``predict(..., deterministic=False)``), so that its ~800 small ops per plan run as
        fused kernels (one env at the paper's floor sizes, two threads: 9.3 → 4.7 ms per plan, ``learn`` 27 → 31 env
        steps/s; docs/results.md, "Speed"). Random ops keep eager PyTorch's kernels (inductor's ``fallback_random``),
        so the draws, and the actions up to float rounding, are the eager planner's. The first plan of each batch
        shape and intra-op thread count compiles (seconds to a minute); a plan with a private generator
        (``deterministic=True``) or recorded trajectories (``record_plans``) runs eagerly. Needs a C++ compiler on CPU.
        ``"max-autotune"``: on a CPU with bfloat16 matrix products (``mixed_precision`` on: AMX), also every matrix
        product of the plan through inductor's C++ GEMM template (AMX micro-kernels), on frozen copies of π, T and Q
        whose hidden layers hold bfloat16 weights and whose every layer is a batched product
        (:func:`sb3_dualsmc.common.networks.reduced_precision_copy`), at any batch size: one env at the paper's floor
        sizes, one thread, quiet: 7.7 → 2.2 ms per plan (docs/results.md, "Speed", session 22). The bf16 hidden
        layers make the plan's arithmetic differ from float32 by bf16 rounding (the noise drawn is the same), so its
        learning curve was checked by runs of its own: two seeds of the floor recipe to 250k, 99.4 % / 27.3 and
        99.7 % / 25.0 steps on the 1,000 held-out episodes against the eager recipe's 100.0 % / 25.1
        (docs/results.md). The first compile takes about a minute (later processes reuse inductor's cache);
        without bf16 (``mixed_precision`` off, or not on a CPU) it is the same as True
    :param compile_filter: run the particle filter's weight update (Algorithm 1, lines 4-6: Z's LSTM step, Z on the
        K particles, the normalisation, mean and top-M) through ``torch.compile``, in float32 (the same belief up to
        float rounding; every mode uses it, as it draws nothing); and, with ``compile_planner="max-autotune"``, its
        prediction s' ~ T(s, a) (line 13) on the planner's bfloat16 copy of T through the same C++ GEMM template,
        where it draws from the global RNG. One env at the paper's floor sizes, one thread: 0.78 → 0.57 ms per
        update, 0.55-0.80 → 0.31-0.38 ms per prediction; with both options one env acts in 3.4-3.6 ms (9.0 with
        ``compile_planner=True`` alone). Without a particle filter (``full_observation``, ``filter_type="lstm"``) it
        does nothing
    :param compile_update: compute each gradient update's losses through ``torch.compile``, forward and backward:
        the adversarial filter's (eq. 2: Z's LSTM step and head on the true state and the 2n negatives, P's proposals
        and their score by Z) and the others' (T's, Q's and π's; α's stays eager), with every ReLU's backward as
        grad · sign(out) inside the graphs (:class:`sb3_dualsmc.common.networks.ReLU`: inductor's CPU code stores
        ReLU's boolean mask ~20× slower than eager). The same losses and gradients up to float rounding, from the
        same draws (they stay outside the graphs, in eager's order). One env at the paper's floor sizes, one thread,
        4 + 4 negatives: 27.0 → 22.3 ms per update (16 + 16: 53.1 → 45.8; docs/results.md, "Session 34"). The
        first update of each batch shape compiles (seconds to a minute; later processes reuse inductor's cache), also
        in ``update_process``'s learner at each ``learn``. Needs a C++ compiler on CPU. The filter's losses need flat
        (vector) observations (Dict observations raise an error); the LSTM filter's loss stays eager
    :param shared_proposal_pass: with ``proposer_loss="adversarial"``, P's loss reads Z's scores of the proposals from
        the pass of Z's head that Z's own loss makes (eq. 2: the proposals are negatives for Z and what P must make Z
        accept), instead of a second forward and backward pass through a frozen Z
        (:meth:`sb3_dualsmc.common.networks.SplitInputMLP.two_stream`). The same gradients up to float rounding: Z's
        loss trains Z and not P, P's loss trains P and not Z, as before. One env at the paper's floor sizes: 1.34 →
        1.20 GFLOP per update at 8 + 8 negatives (2.32 → 2.04 at 16 + 16), the update 5-12 % faster eager and
        compiled (docs/results.md, "Sessions 36-37"); the learning curve is not shown different from the two passes'
        (five seeds each at 8 + 8, p = 0.14; "Session 39")
    :param full_observation: the observation is the true state (wrap the env in ``dualsmc_envs.FullyObserved``):
        plan on it, with the state given as the top-M particles, and train no filter (the paper's sanity check)
    :param planner_entropy_coef: the weight α of −log π in the planner's advantage, A = TD − α log π (eq. 3).
        ``"auto"`` (default): the learned entropy coefficient, the temperature at which the soft critic that the planner
        scores with is trained (it starts at 1.0, i.e. eq. 3 as written); a float fixes it (1.0: eq. 3 as written
        throughout). With a fixed 1.0 the planner favours the actions that a sharpened π finds unlikely (−log π of a
        few nats per step outweighs Q's gains): on the floor domain success fell from 73 % to 0 % once α had dropped
        to 0.05 (docs/results.md)
    :param ent_coef: entropy coefficient α: ``"auto"`` (learned, starting at 1.0), ``"auto_X"`` (learned from X),
        or a float (fixed)
    :param target_entropy: target entropy of the learned α (``"auto"``: −|A|)
    :param state_space: the true state's space; read from the environment's ``state_space`` attribute when None
    :param static_state_dims: indices of the state components that stay constant within an episode (e.g. a hidden
        target's position): the transition model keeps them exactly instead of learning a zero residual, whose small
        bias would move the particles a little every step. None: read from the environment's ``static_state_dims``
        attribute, none if it has no such attribute
    :param observed_state_dims: pairs (i, j): state component i is observation component j, without noise (e.g. a
        robot's joint angles, observed exactly). The filter sets those components of every particle to the observed
        values before weighting, and the discriminator's proposed and uniform negatives too, so that the particles and
        Z deal with the hidden components only. Flat (Box) observations in the environment's units (no
        ``VecNormalize`` of the observations). None: read from the environment's ``observed_state_dims`` attribute,
        none if it has no such attribute; ``()`` switches it off
    :param initial_state_space: the prior of the initial particles; read from the environment's
        ``initial_state_space`` attribute when None, falling back to ``state_space``
    :param replay_buffer_kwargs: extra arguments of the replay buffer
    :param stats_window_size: window of the rollout statistics (episodes)
    :param tensorboard_log: tensorboard log folder (None: no tensorboard)
    :param policy_kwargs: arguments of the policy (network sizes: see :class:`DualSMCPolicy`)
    :param verbose: 0 silent, 1 info, 2 debug
    :param seed: random seed (torch, numpy, the environments)
    :param device: ``"auto"``, ``"cpu"`` or ``"cuda"``
    :param _init_setup_model: build the networks now (False when loading)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "MultiInputPolicy": MultiInputPolicy,
        "CnnPolicy": CnnPolicy,
    }
    policy: DualSMCPolicy
    replay_buffer: BeliefReplayBuffer
    #: Where ``update_process``'s learner runs: ``"process"``; ``"inline"``, in this process with the same schedule and
    #: random streams (:class:`~sb3_dualsmc.dualsmc.update_process.InlineLearner`); ``"inline-no-lag"``, the same but each
    #: update applied before the next env step (:class:`~sb3_dualsmc.dualsmc.update_process.NoLagLearner`). For tests
    #: and diagnostics (``benchmarks/floor_positioning.py --learner``)
    _learner_kind: str = "process"

    def __init__(
        self,
        policy: str | type[DualSMCPolicy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 100,
        batch_size: int = 64,
        tau: float = 0.005,
        gamma: float = 0.95,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        exploration_episodes: float = 0.0,
        n_steps: int = 1,
        n_particles: int = 100,
        resample_every: int = 8,
        proposer_fraction: float = 0.3,
        top_m: int = 3,
        n_trajectories: int = 30,
        planning_horizon: int = 10,
        planner_resample_every: int = 3,
        resampling: str = "multinomial",
        resample_threshold: float | None = None,
        proposer_decay: float = 1.0,
        resample_jitter: float = 0.0,
        proposer_loss: str = "adversarial",
        density_bandwidth: float = 0.1,
        planner: str = "dualsmc",
        filter_type: str = "particle",
        discriminator_negatives: int | None = None,
        discriminator_uniform_negatives: int = 0,
        mixed_precision: bool | str = "auto",
        parallel_update: bool | str = "auto",
        async_update: bool = False,
        update_process: bool | str = False,
        tune_allocator: bool | str = "auto",
        compile_planner: bool | str = False,
        compile_filter: bool = False,
        compile_update: bool = False,
        shared_proposal_pass: bool = True,
        full_observation: bool = False,
        planner_entropy_coef: str | float = "auto",
        ent_coef: str | float = "auto",
        target_entropy: str | float = "auto",
        state_space: spaces.Box | None = None,
        static_state_dims: tuple[int, ...] | list[int] | None = None,
        observed_state_dims: Sequence[tuple[int, int]] | None = None,
        initial_state_space: spaces.Box | tuple[spaces.Box, ...] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=BeliefReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=False,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            use_sde=False,
            sde_support=False,
            supported_action_spaces=None,  # checked below with a clearer message
        )
        self.exploration_episodes = exploration_episodes
        self.n_steps = n_steps
        self.n_particles = n_particles
        self.resample_every = resample_every
        self.proposer_fraction = proposer_fraction
        self.top_m = top_m
        self.n_trajectories = n_trajectories
        self.planning_horizon = planning_horizon
        self.planner_resample_every = planner_resample_every
        self.resampling = resampling
        self.resample_threshold = resample_threshold
        self.proposer_decay = proposer_decay
        self.resample_jitter = resample_jitter
        self.proposer_loss = proposer_loss
        self.density_bandwidth = density_bandwidth
        self.planner_type = planner
        self.filter_type = filter_type
        self.discriminator_negatives = discriminator_negatives
        self.discriminator_uniform_negatives = discriminator_uniform_negatives
        self.mixed_precision = mixed_precision
        self.parallel_update = parallel_update
        self.async_update = async_update
        self.update_process = update_process
        self._learner: UpdateProcess | None = None  # the update process, while learn() runs with update_process
        self.tune_allocator = tune_allocator
        self.compile_planner = compile_planner
        self.compile_filter = compile_filter
        self.compile_update = compile_update
        self.shared_proposal_pass = shared_proposal_pass
        self._compiled_filter_losses: Callable[..., tuple[th.Tensor, th.Tensor | None]] | None = None
        self._compiled_rl_losses: Callable[..., tuple[th.Tensor, ...]] | None = None
        self._update_pool: ThreadPoolExecutor | None = None
        self._pending_update: _PendingUpdate | None = None
        self._thread_budget: int | None = None  # the caller's torch threads, while learn() runs
        self.full_observation = full_observation
        self.planner_entropy_coef = planner_entropy_coef
        self.ent_coef = ent_coef
        self.target_entropy = target_entropy
        self.state_space = state_space
        self.static_state_dims = static_state_dims
        self.observed_state_dims = observed_state_dims
        self.initial_state_space = initial_state_space
        self.n_degenerate_weights = 0
        #: Set to True to keep the last ``predict`` call's plan (with every planning step's particles) in ``last_plan``
        #: and its weighted belief in ``last_summary`` (for plots).
        self.record_plans = False
        self.last_plan: PlanResult | None = None
        self.last_summary: BeliefSummary | None = None
        #: The belief mean after weighting the last ``predict`` call's observation, (n_envs, D): the filter's estimate
        self.last_belief_mean: np.ndarray | None = None
        self._belief: Belief | None = None
        self._summary: BeliefSummary | None = None
        self._last_states: np.ndarray | None = None
        #: Per env: whether its current training episode is an exploration episode (see ``exploration_episodes``)
        self._exploring: np.ndarray | None = None
        # copies of π, T and Q for the planner, by kind, and the parameters' version they hold (see _planner_networks)
        self._planner_copies: dict[str, tuple[nn.Module, ...]] = {}
        self._planner_copies_version: dict[str, tuple[int, int]] = {}
        # self.planner.plan through torch.compile (see compile_planner), by whether it uses the C++ GEMM template; made
        # on first use, dropped with the planner (an attribute switched between calls to learn, as
        # benchmarks/speed_interleaved.py does, then finds its own without recompiling)
        self._compiled_plans: dict[bool, Callable[..., PlanResult]] = {}
        self._parameters_version = 0
        self._exploration_rng = np.random.default_rng(seed)
        if self.env is not None and _init_setup_model:  # (``load`` restores them from the saved data instead)
            self._read_env_spaces()
        if _init_setup_model:
            self._setup_model()

    # --- set-up ----------------------------------------------------------------------------------------------
    def _env_attr(self, name: str) -> Any:
        """The environment's attribute ``name`` (of its first env), or None if it has none. ``has_attr`` first: asking
        a ``SubprocVecEnv`` for a missing attribute ends its worker."""
        assert self.env is not None
        return self.env.get_attr(name)[0] if self.env.has_attr(name) else None

    def _reset_infos(self) -> list[dict[str, Any]]:
        """The infos of the envs' last resets. Only the innermost VecEnv fills them: a ``VecEnvWrapper`` (VecNormalize,
        VecFrameStack) keeps an empty list of its own, so read them there."""
        assert self.env is not None
        return self.env.unwrapped.reset_infos

    def _read_env_spaces(self) -> None:
        if not isinstance(self.action_space, spaces.Box):
            raise ValueError(f"DualSMC needs a continuous (Box) action space, got {self.action_space}")
        if self.state_space is None:
            self.state_space = self._env_attr("state_space")
            if self.state_space is None:
                raise ValueError(
                    "DualSMC needs the true state's space: give the environment a `state_space` attribute (a Box) "
                    "or pass `state_space=` to DualSMC"
                )
        if self.static_state_dims is None:
            self.static_state_dims = tuple(self._env_attr("static_state_dims") or ())
        if self.observed_state_dims is None:
            self.observed_state_dims = self._env_attr("observed_state_dims") or ()
        if self.initial_state_space is None:
            self.initial_state_space = self._env_attr("initial_state_space")

    def _validate_hyperparameters(self) -> None:
        if not isinstance(self.state_space, spaces.Box) or len(self.state_space.shape) != 1:
            raise ValueError(f"The state space must be a flat gymnasium.spaces.Box, got {self.state_space!r}")
        if not isinstance(self.action_space, spaces.Box):
            raise ValueError(f"DualSMC needs a continuous (Box) action space, got {self.action_space}")
        static = () if self.static_state_dims is None else tuple(self.static_state_dims)
        dim = self.state_space.shape[0]
        if not all(isinstance(i, int | np.integer) and 0 <= i < dim for i in static) or len(set(static)) != len(static):
            raise ValueError(f"static_state_dims must be distinct indices in [0, {dim}) of the state, got {static!r}")
        self._validate_observed_state_dims()
        for name in ("n_particles", "resample_every", "top_m", "n_trajectories", "planning_horizon", "planner_resample_every"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.top_m > self.n_particles:
            raise ValueError(f"top_m (M={self.top_m}) cannot exceed n_particles (K={self.n_particles})")
        negatives = self.discriminator_negatives
        if negatives is not None and not (isinstance(negatives, int | np.integer) and 1 <= negatives <= self.n_particles):
            raise ValueError(
                f"discriminator_negatives must be None or an integer in [1, K={self.n_particles}], got {negatives!r}"
            )
        uniform = self.discriminator_uniform_negatives
        if not (isinstance(uniform, int | np.integer) and uniform >= 0):
            raise ValueError(f"discriminator_uniform_negatives must be an integer >= 0, got {uniform!r}")
        if uniform > 0 and not self.state_space.is_bounded():
            raise ValueError(
                "discriminator_uniform_negatives needs a bounded state space to draw uniform states from, got "
                f"{self.state_space!r}"
            )
        if self.proposer_loss not in PROPOSER_LOSSES:
            raise ValueError(f"proposer_loss must be one of {PROPOSER_LOSSES}, got {self.proposer_loss!r}")
        if self.filter_type not in ("particle", "lstm"):
            raise ValueError(f"filter_type must be 'particle' or 'lstm', got {self.filter_type!r}")
        if self.planner_type not in PLANNERS:
            raise ValueError(f"planner must be one of {PLANNERS}, got {self.planner_type!r}")
        if not self.density_bandwidth > 0:
            raise ValueError(f"density_bandwidth must be > 0, got {self.density_bandwidth}")
        if self.planner_entropy_coef != "auto" and not (
            isinstance(self.planner_entropy_coef, int | float) and self.planner_entropy_coef >= 0
        ):
            raise ValueError(f"planner_entropy_coef must be 'auto' or a float >= 0, got {self.planner_entropy_coef!r}")
        if self.target_entropy != "auto" and not isinstance(self.target_entropy, int | float):
            raise ValueError(f"target_entropy must be 'auto' or a float, got {self.target_entropy!r}")
        if self.mixed_precision not in (True, False, "auto"):
            raise ValueError(f"mixed_precision must be True, False or 'auto', got {self.mixed_precision!r}")
        if self.parallel_update not in (True, False, "auto"):
            raise ValueError(f"parallel_update must be True, False or 'auto', got {self.parallel_update!r}")
        if not isinstance(self.async_update, bool | np.bool_):
            raise ValueError(f"async_update must be True or False, got {self.async_update!r}")
        if not (isinstance(self.update_process, bool | np.bool_) or self.update_process == "filter"):
            raise ValueError(f"update_process must be True, False or 'filter', got {self.update_process!r}")
        if self.update_process == "filter" and (self.filter_type != "particle" or self.full_observation):
            raise ValueError(
                "update_process='filter' splits the particle filter's losses (Z, P) from the RL losses; this model trains "
                + ("no filter (full_observation)" if self.full_observation else f"a {self.filter_type!r} filter")
                + ": use update_process=True"
            )
        if self.update_process and self.async_update:
            raise ValueError("update_process and async_update are two ways of overlapping the update with acting: choose one")
        if self.tune_allocator not in (True, False, "auto"):
            raise ValueError(f"tune_allocator must be True, False or 'auto', got {self.tune_allocator!r}")
        if not (isinstance(self.compile_planner, bool | np.bool_) or self.compile_planner == "max-autotune"):
            raise ValueError(f"compile_planner must be True, False or 'max-autotune', got {self.compile_planner!r}")
        if not isinstance(self.compile_filter, bool | np.bool_):
            raise ValueError(f"compile_filter must be True or False, got {self.compile_filter!r}")
        if not isinstance(self.compile_update, bool | np.bool_):
            raise ValueError(f"compile_update must be True or False, got {self.compile_update!r}")
        if not isinstance(self.shared_proposal_pass, bool | np.bool_):
            raise ValueError(f"shared_proposal_pass must be True or False, got {self.shared_proposal_pass!r}")
        if not 0.0 <= float(self.exploration_episodes) <= 1.0:
            raise ValueError(f"exploration_episodes is a probability in [0, 1], got {self.exploration_episodes!r}")
        if not 0.0 <= float(self.proposer_fraction) <= 1.0:
            raise ValueError(
                f"proposer_fraction must lie in [0, 1] (K' = K·(1 − fraction) resampled particles, 0 <= K' <= K), "
                f"got {self.proposer_fraction}"
            )

    def _validate_observed_state_dims(self) -> None:
        """Check ``observed_state_dims`` and normalise it to a tuple of (state index, observation index) pairs."""
        observed = tuple(self.observed_state_dims or ())
        if observed and (not isinstance(self.observation_space, spaces.Box) or len(self.observation_space.shape) != 1):
            raise ValueError(
                "observed_state_dims needs a flat Box observation to copy state components from, got "
                f"{self.observation_space!r}"
            )
        dim = self.state_space.shape[0]
        obs_dim = self.observation_space.shape[0] if observed else 0

        def valid(pair: Any) -> bool:
            return (
                isinstance(pair, tuple | list)
                and len(pair) == 2
                and all(isinstance(k, int | np.integer) for k in pair)
                and 0 <= pair[0] < dim
                and 0 <= pair[1] < obs_dim
            )

        if not all(valid(pair) for pair in observed) or len({pair[0] for pair in observed}) != len(observed):
            raise ValueError(
                f"observed_state_dims must be pairs (state index in [0, {dim}), observation index in [0, {obs_dim})) "
                f"with distinct state indices, got {observed!r}"
            )
        self.observed_state_dims = tuple((int(i), int(j)) for i, j in observed)

    def _setup_model(self) -> None:
        self._validate_hyperparameters()
        if self.full_observation and self.observation_space.shape != self.state_space.shape:
            raise ValueError(
                f"full_observation=True plans on the observation as the true state, but the observation has shape "
                f"{self.observation_space.shape} and the state {self.state_space.shape}: wrap the env in "
                "dualsmc_envs.FullyObserved"
            )
        # Denormal floats (which the discriminator's tiny gradients produce) slow CPU matmuls down ~10×: flush them.
        th.set_flush_denormal(True)
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        for key in ("state_space", "top_m"):
            if key in self.policy_kwargs:
                raise ValueError(
                    f"policy_kwargs[{key!r}] is set by DualSMC itself (from its {key} argument, so that the filter and "
                    f"the networks agree): pass {key}=... to DualSMC instead"
                )
        policy_kwargs = {"state_space": self.state_space, "top_m": self.top_m, **self.policy_kwargs}
        policy_kwargs["static_state_dims"] = self.static_state_dims or ()
        if not self._uses_proposer():
            policy_kwargs["use_proposer"] = False
        if self.filter_type == "lstm":
            policy_kwargs["use_lstm_filter"] = True
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **policy_kwargs)
        self.policy = self.policy.to(self.device)
        self._setup_acting()
        model = self.policy.observation_model
        lstm_shape = (model.lstm_layers, model.lstm_hidden_size)
        state_dim = self.state_space.shape[0]
        if self.replay_buffer is None:
            buffer_class = BeliefDictReplayBuffer if isinstance(self.observation_space, spaces.Dict) else BeliefReplayBuffer
            self.replay_buffer = buffer_class(
                self.buffer_size,
                self.observation_space,
                self.action_space,
                device=self.device,
                n_envs=self.n_envs,
                state_dim=state_dim,
                n_particles=self.particle_filter.n_particles,
                top_m=self.top_m,
                lstm_shape=lstm_shape,
                n_steps=self.n_steps,
                gamma=self.gamma,
                **self.replay_buffer_kwargs,
            )
        self._convert_train_freq()
        self._setup_entropy()
        self._setup_autocast()

    def _uses_proposer(self) -> bool:
        """Whether the filter has a proposer P: not without a proposer loss, nor for the LSTM filter or full observation."""
        return not (self.proposer_loss == "none" or self.filter_type == "lstm" or self.full_observation)

    def _setup_autocast(self) -> None:
        self._autocast_dtype = th.bfloat16 if self._use_mixed_precision() else None

    def _setup_acting(self) -> None:
        """
        Build the filter (Algorithm 1) and the planner (Algorithm 2) from the hyperparameters and the policy's networks.
        Neither holds learned state, so calling it again after changing a hyperparameter (e.g. ``proposer_decay`` on a
        loaded model) applies the change.
        """
        model = self.policy.observation_model
        lstm_shape = (model.lstm_layers, model.lstm_hidden_size)
        state_dim = self.state_space.shape[0]
        if self.full_observation:
            self.particle_filter: ParticleFilter | ObservedStateFilter = ObservedStateFilter(self.top_m, state_dim, lstm_shape)
        elif self.filter_type == "lstm":
            assert self.policy.state_estimator is not None
            self.particle_filter = LSTMFilter(self.policy.state_estimator, self.top_m, state_dim)
        else:
            self.particle_filter = ParticleFilter(
                observation_model=model,
                proposer=self.policy.proposer,
                transition=self._filter_transition,
                prior=PriorSampler(self.initial_state_space if self.initial_state_space is not None else self.state_space),
                n_particles=self.n_particles,
                resample_every=self.resample_every,
                proposer_fraction=self.proposer_fraction,
                top_m=self.top_m,
                resampling=self.resampling,
                resample_threshold=self.resample_threshold,
                proposer_decay=self.proposer_decay,
                resample_jitter=self.resample_jitter,
                observed_dims=self.observed_state_dims,
                compile=bool(self.compile_filter),
            )
        self.planner = SMCPlanner(self.n_trajectories, self.planning_horizon, self.planner_resample_every, self.resampling)
        self._compiled_plans = {}  # compiled for the planner just replaced
        self._compiled_transition = None  # and the filter's prediction

    #: Hyperparameters that :meth:`set_hyperparameters` may change on a trained model: the ones that neither shape a
    #: network nor a stored transition (the replay buffer holds K particles and the top-M per transition).
    SETTABLE_HYPERPARAMETERS: ClassVar[tuple[str, ...]] = (
        "learning_rate",
        "batch_size",
        "tau",
        "target_entropy",
        "planner_entropy_coef",
        "proposer_loss",
        "proposer_fraction",
        "proposer_decay",
        "resample_jitter",
        "density_bandwidth",
        "discriminator_negatives",
        "discriminator_uniform_negatives",
        "resample_every",
        "resampling",
        "resample_threshold",
        "n_trajectories",
        "planning_horizon",
        "planner_resample_every",
        "exploration_episodes",
        "mixed_precision",
        "parallel_update",
        "async_update",
        "update_process",
        "tune_allocator",
        "compile_planner",
        "compile_filter",
        "compile_update",
        "shared_proposal_pass",
    )

    def set_hyperparameters(self, **changes: Any) -> None:
        """
        Change hyperparameters of a (trained or loaded) model between calls to ``learn``, as a schedule would: e.g.
        ``model.set_hyperparameters(target_entropy="auto")`` once both floors of FloorPositioning-v0 are learned
        (docs/results.md). What was built from them is rebuilt (the filter, the planner, the learning-rate schedule,
        the entropy target); what was learned is kept (the networks, the optimizer's moments, the entropy coefficient
        α, the replay buffer). The new values are validated like the constructor's.

        :param changes: hyperparameter names (see ``SETTABLE_HYPERPARAMETERS``) and their new values
        """
        if self._learner is not None:
            raise RuntimeError("Cannot change hyperparameters while learn() runs with update_process=True")
        self._finish_update()  # a pending update belongs to the old hyperparameters
        unknown = sorted(set(changes) - set(self.SETTABLE_HYPERPARAMETERS))
        if unknown:
            raise ValueError(
                f"Cannot change {unknown} on a built model (they shape a network or the replay buffer); "
                f"settable: {list(self.SETTABLE_HYPERPARAMETERS)}"
            )
        old = {name: getattr(self, name) for name in changes}
        for name, value in changes.items():
            setattr(self, name, value)
        try:
            self._validate_hyperparameters()
            if "proposer_loss" in changes and self._uses_proposer() != (self.policy.proposer is not None):
                raise ValueError(
                    f"proposer_loss {self.proposer_loss!r} would add or remove the proposer network; only a switch between "
                    f"{[name for name in PROPOSER_LOSSES if name != 'none']} is possible on a model that has one"
                )
        except ValueError:
            for name, value in old.items():
                setattr(self, name, value)
            raise
        if "target_entropy" in changes:
            self.target_entropy_value = self._target_entropy_value()
        if "learning_rate" in changes:
            self._setup_lr_schedule()
        if "mixed_precision" in changes:
            self._setup_autocast()
        self._setup_acting()

    def _use_mixed_precision(self) -> bool:
        if self.mixed_precision != "auto":
            return bool(self.mixed_precision)
        if self.device.type == "cuda":
            return th.cuda.is_bf16_supported()
        return cpu_has_amx_bf16()

    def _target_entropy_value(self) -> float:
        """The entropy target of the learned α: −|A| for ``"auto"`` (SAC's heuristic, the paper's code)."""
        return -float(np.prod(self.action_space.shape)) if self.target_entropy == "auto" else float(self.target_entropy)

    def _setup_entropy(self) -> None:
        self.target_entropy_value = self._target_entropy_value()
        self.log_ent_coef: th.Tensor | None = None
        self.ent_coef_optimizer: th.optim.Optimizer | None = None
        if isinstance(self.ent_coef, str) and self.ent_coef.startswith("auto"):
            init = float(self.ent_coef.split("_")[1]) if "_" in self.ent_coef else 1.0
            if init <= 0:
                raise ValueError(f"The initial entropy coefficient must be > 0, got {init}")
            self.log_ent_coef = th.log(th.ones(1, device=self.device) * init).requires_grad_(True)
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1))
        else:
            self.ent_coef_tensor = th.tensor(float(self.ent_coef), device=self.device)

    # --- the networks as the filter and the planner see them ---------------------------------------------------
    def _planner_networks(
        self, reduced_precision: bool, batched_matmul: bool = False
    ) -> tuple[nn.Module, nn.Module, nn.Module]:
        """
        π, T and Q as the planner calls them: the policy's own float32 networks, or frozen copies, refreshed from the
        float32 weights whenever a gradient update or a load has changed them since the last plan (one conversion per
        update instead of one per layer call): ``reduced_precision``, hidden layers holding bfloat16 weights;
        ``batched_matmul``, every layer a batched matrix product (the form inductor's C++ GEMM template compiles).
        """
        nets = (self.policy.actor, self.policy.transition_model, self.policy.critic)
        if not (reduced_precision or batched_matmul):
            return nets
        kind = f"{'bf16' if reduced_precision else 'fp32'}{'_bmm' if batched_matmul else ''}"
        # every in-place change of a weight (an optimizer step, a load, load_state_dict, an edit) bumps its _version
        version = (self._n_updates, self._parameters_version, sum(p._version for net in nets for p in net.parameters()))
        dtype = th.bfloat16 if reduced_precision else th.float32
        copies = self._planner_copies.get(kind)
        if copies is None:
            copies = self._planner_copies[kind] = tuple(reduced_precision_copy(net, dtype, batched_matmul) for net in nets)
        elif self._planner_copies_version.get(kind) != version:
            for clone, net in zip(copies, nets, strict=True):
                refresh_copy(clone, net)
        self._planner_copies_version[kind] = version
        return copies

    def _belief_input(self, mean: th.Tensor, top_states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """What π and the planner see of a belief: the mean and the top-M particles (DualSMC), or, for the SMCP
        variants, the top-1 particle as if it were the state (repeated M times, so π keeps one input size)."""
        if self.planner_type == "dualsmc":
            return mean, top_states
        top1 = top_states[..., :1, :]
        return top1.squeeze(-2), top1.expand_as(top_states)

    def _plan(
        self, summary: BeliefSummary, deterministic: bool, generator: gen.RandomSource = None, record: bool = False
    ) -> PlanResult:
        # Hidden layers in bfloat16 when the batch is large enough for AMX to pay (several envs); outputs stay float32
        n_envs, top_m = summary.top_states.shape[:2]
        rows = n_envs * self.n_trajectories * (1 if self._plans_on_a_point() and self.planner_type != "pi_smcp" else top_m)
        template = self._uses_gemm_template(generator, record)
        # the C++ GEMM template's AMX kernels pay at every batch size (docs/results.md, "Speed")
        use_bf16 = template or (self._autocast_dtype is not None and rows >= PLANNER_MIXED_PRECISION_MIN_ROWS)
        actor, transition, critic = self._planner_networks(use_bf16, batched_matmul=template)
        # no gradient ever flows through a plan (predict and learn call it in inference mode already)
        with th.no_grad(), th.autocast(self.device.type, dtype=self._autocast_dtype or th.float32, enabled=use_bf16):
            return self._plan_batch(summary, deterministic, generator, record, actor, transition, critic)

    def _uses_gemm_template(self, generator: gen.RandomSource, record: bool) -> bool:
        """Whether a plan runs compiled with inductor's C++ GEMM template on bfloat16 copies (``compile_planner``)."""
        return (
            self.compile_planner == "max-autotune"
            and self.device.type == "cpu"
            and self._autocast_dtype is not None
            and generator is None
            and not record
        )

    def _filter_transition(self, states: th.Tensor, actions: th.Tensor, generator: gen.RandomSource) -> th.Tensor:
        """
        The filter's prediction s' ~ T_ψ(s, a) (Algorithm 1, line 13). With ``compile_filter`` and the planner's C++
        GEMM template (``compile_planner="max-autotune"``), compiled in the same way on the planner's bfloat16 copy of
        T where it draws from the global RNG; otherwise T itself, eager.
        """
        if not (self.compile_filter and self._uses_gemm_template(generator, record=False)):
            return self.policy.transition_model.sample(states, actions, generator)[0]
        if self._compiled_transition is None:
            self._compiled_transition = th.compile(_sample_next_states, dynamic=False, options=_GEMM_TEMPLATE_OPTIONS)
        transition = self._planner_networks(True, batched_matmul=True)[1]
        with th.no_grad(), th.autocast(self.device.type, dtype=th.bfloat16):
            return self._compiled_transition(transition, states, actions)

    def _plan_function(self, generator: gen.RandomSource, record: bool) -> Callable[..., PlanResult]:
        """The planner's ``plan``, compiled (``compile_planner``) where it draws from the global RNG and records nothing."""
        if not self.compile_planner or generator is not None or record:
            return self.planner.plan
        template = self._uses_gemm_template(generator, record)
        if template not in self._compiled_plans:
            # fallback_random: random ops run eager PyTorch's kernels on the global RNG, so the draws are eager's
            options = _GEMM_TEMPLATE_OPTIONS if template else {"fallback_random": True}
            self._compiled_plans[template] = th.compile(self.planner.plan, dynamic=False, options=options)
        return self._compiled_plans[template]

    @property
    def _compiled_plan(self) -> Callable[..., PlanResult] | None:
        """The compiled plan that a plan on the global RNG uses now (None until the first one compiles it)."""
        return self._compiled_plans.get(self._uses_gemm_template(None, record=False))

    def _plan_batch(
        self,
        summary: BeliefSummary,
        deterministic: bool,
        generator: gen.RandomSource,
        record: bool,
        actor: nn.Module,
        transition: nn.Module,
        critic: nn.Module,
    ) -> PlanResult:
        kwargs = {
            "policy": actor.sample,
            "model": transition.sample,
            "value": critic.min_q,
            "deterministic": deterministic,
            "generator": generator,
            "record_trajectories": record,
            "entropy_coef": self._planner_alpha(),
        }
        if self.planner_type == "pi_smcp":  # Appendix A: N trajectories from each of the top-M particles, M·N jointly
            return self._plan_function(generator, record)(
                summary.mean,
                summary.top_states,
                summary.top_weights,
                particle_independent=True,
                policy_top_m=self.top_m,
                **kwargs,
            )
        if self._plans_on_a_point():  # one state per trajectory, through T and Q once; π sees it repeated M times
            top1 = summary.top_states[:, :1]
            return self._plan_function(generator, record)(
                top1[:, 0], top1, th.ones_like(summary.top_weights[:, :1]), policy_top_m=self.top_m, **kwargs
            )
        return self._plan_function(generator, record)(summary.mean, summary.top_states, summary.top_weights, **kwargs)

    def _plans_on_a_point(self) -> bool:
        """Whether the planner plans on one state (SMCP on the top-1 particle; the observed state; the LSTM filter's
        estimate) rather than on the top-M particles and the mean."""
        return self.planner_type == "smcp" or isinstance(self.particle_filter, ObservedStateFilter)

    def entropy_coefficient(self) -> th.Tensor:
        """SAC's entropy coefficient α (learned, or the fixed ``ent_coef``), detached: a 0-d or (1,) tensor."""
        return self.log_ent_coef.detach().exp() if self.log_ent_coef is not None else self.ent_coef_tensor

    def _planner_alpha(self) -> float | th.Tensor:
        if self.planner_entropy_coef != "auto":
            return float(self.planner_entropy_coef)
        return self.entropy_coefficient()

    def _count_degenerate(self, degenerate: th.Tensor) -> None:
        """Count (and at verbose >= 2 report) the beliefs whose weights fell back to uniform; ``degenerate``: (E,) bools."""
        n = int(degenerate.sum())
        if n:
            self.n_degenerate_weights += n
            if self.verbose >= 2:
                print(f"DualSMC: {n} degenerate particle weight vector(s) reset to uniform")

    # --- acting during learn ---------------------------------------------------------------------------------
    def _true_states(self, infos: list[dict[str, Any]], where: str) -> np.ndarray:
        states = []
        for i, info in enumerate(infos):
            if "state" not in info:
                raise ValueError(
                    f"DualSMC needs the true state in info['state'], but env {i}'s {where} info has only "
                    f"keys {sorted(info)}. Wrap the environment so that reset() and step() report it."
                )
            state = np.asarray(info["state"], dtype=np.float32)
            if state.size != int(np.prod(self.state_space.shape)) or not np.all(np.isfinite(state)):
                raise ValueError(
                    f"env {i}'s {where} info['state'] must hold {int(np.prod(self.state_space.shape))} finite values "
                    f"(the state space {self.state_space.shape}), got {state.tolist()}"
                )
            states.append(state.reshape(self.state_space.shape))
        return np.stack(states)

    def _obs_tensor(self, obs: np.ndarray | dict[str, np.ndarray]) -> Observation:
        """A batch of observations as the networks take it: (n, obs_dim) float32, or a dict (images kept uint8)."""
        if isinstance(obs, dict):
            return {key: th.as_tensor(np.asarray(value), device=self.device) for key, value in obs.items()}
        return th.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device).reshape(len(obs), -1)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        will_reset = reset_num_timesteps or self._last_obs is None
        if will_reset and isinstance(self.replay_buffer, BeliefReplayBuffer | BeliefDictReplayBuffer):
            self.replay_buffer.end_windows_at_newest()  # SB3 resets the envs: the episodes in the buffer end here
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._check_observed_state_dims_env()
        if will_reset or self._belief is None:
            assert self.env is not None and self._last_obs is not None
            self.policy.set_training_mode(False)  # the filter weights o_0 as when acting (no dropout in Z)
            self._exploring = self._draw_exploring(self.n_envs)
            self._last_states = self._true_states(self._reset_infos(), "reset")
            with th.inference_mode():
                belief = self.particle_filter.initial_belief(self.n_envs, self.device)
                self._belief, self._summary = self.particle_filter.update(belief, self._obs_tensor(self._last_obs))
            self._count_degenerate(self._summary.degenerate)
        return result

    def _check_observed_state_dims_env(self) -> None:
        """``observed_state_dims`` copies observation entries into the particles: they must be in the state's units."""
        vec_normalize = unwrap_vec_normalize(self.env) if self.env is not None else None
        if self.observed_state_dims and vec_normalize is not None and vec_normalize.norm_obs:
            raise ValueError(
                "observed_state_dims copies observation components into the particles as state components, but the "
                "env's VecNormalize normalises the observations (norm_obs=True): use VecNormalize(norm_obs=False) "
                "or observed_state_dims=()"
            )

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> Any:
        rollout = super().collect_rollouts(*args, **kwargs)
        if not rollout.continue_training:
            self._finish_update()  # a callback stopped training: learn() ends (on_training_end) with every update applied
            if self._learner is not None:
                self._learner.wait()
        return rollout

    def _draw_exploring(self, n_envs: int) -> np.ndarray:
        """Draw, for ``n_envs`` new episodes, which are exploration episodes (probability ``exploration_episodes``)."""
        if self.exploration_episodes <= 0:
            return np.zeros(n_envs, dtype=bool)
        return self._exploration_rng.random(n_envs) < self.exploration_episodes

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        random_action = self.policy.scale_action(np.array([self.action_space.sample() for _ in range(n_envs)]))
        exploring = self._exploring if self._exploring is not None else np.zeros(n_envs, dtype=bool)
        if self.num_timesteps < learning_starts or exploring.all():
            scaled_action = random_action
        else:
            assert self._summary is not None
            self.policy.set_training_mode(False)
            with th.inference_mode():
                plan = self._plan(self._summary, deterministic=False)
            scaled_action = np.where(exploring[:, None], random_action, plan.actions.cpu().numpy())
            # entropy (nats) of the planner's final trajectory weights: log N when uniform, 0 when one trajectory wins
            entropy = -(plan.log_weights.exp() * plan.log_weights).nan_to_num(0.0).sum(-1)
            self.logger.record_mean("planner/weight_entropy", float(entropy.mean()))
        if self.exploration_episodes > 0:
            self.logger.record_mean("rollout/exploration_episode", float(exploring.mean()))
        if action_noise is not None:
            scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_action), scaled_action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray,  # type: ignore[override]
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        assert self._belief is not None and self._summary is not None and self._last_states is not None
        assert self._last_obs is not None and isinstance(replay_buffer, BeliefReplayBuffer | BeliefDictReplayBuffer)
        next_states = self._true_states(infos, "step")
        # o_{t+1}: SB3 has already reset the done envs, their last observation is in infos
        if isinstance(new_obs, dict):
            next_obs: Any = {key: np.array(value, copy=True) for key, value in new_obs.items()}
        else:
            next_obs = np.array(new_obs, dtype=np.float32, copy=True)
        for i in np.flatnonzero(dones):
            terminal = infos[i].get("terminal_observation")
            if terminal is None:
                continue
            if isinstance(next_obs, dict):
                for key in next_obs:
                    next_obs[key][i] = terminal[key]
            else:
                next_obs[i] = terminal
        filt, summary = self.particle_filter, self._summary
        with th.inference_mode():
            # Algorithm 1, lines 9-13: resample and propose with o_t, advance by the executed a_t ...
            belief = filt.resample(self._belief, self._obs_tensor(self._last_obs))
            belief = filt.predict(belief, th.as_tensor(buffer_action, dtype=th.float32, device=self.device))
            # ... and line 4 of the next step: weight by o_{t+1}, which gives the next belief for the critic's target.
            belief, next_summary = filt.update(belief, self._obs_tensor(next_obs))
        self._count_degenerate(next_summary.degenerate)
        self.logger.record_mean("filter/ess", float(summary.ess.mean()))
        self.logger.record_mean(
            "filter/rmse", float(np.linalg.norm(summary.mean.cpu().numpy() - self._last_states, axis=-1).mean())
        )
        self.logger.record("filter/degenerate_weights", self.n_degenerate_weights)
        n_proposed = getattr(filt, "n_proposed", 0)
        # on the fixed schedule with a constant share, resampled at least once (at step 0), the last K − K' slots hold
        # the latest resampling's proposals; with a decaying share or adaptive resampling they need not: not logged
        scheduled = getattr(filt, "proposer_decay", 1.0) == 1.0 and getattr(filt, "resample_threshold", None) is None
        started = self._belief.steps > 0
        if n_proposed > 0 and scheduled and bool(started.any()):
            # the share of the weight that the latest proposals carry; (K − K')/K if Z finds them no better than the
            # resampled particles
            share = summary.log_weights[:, -n_proposed:].exp().sum(-1)
            self.logger.record_mean("filter/proposer_weight_share", float(share[started].mean()))

        def np_(t: th.Tensor) -> np.ndarray:
            return t.cpu().numpy()

        replay_buffer.stage(
            states=self._last_states,
            next_states=next_states,
            particles=np_(summary.particles),
            belief_mean=np_(summary.mean),
            top_states=np_(summary.top_states),
            top_weights=np_(summary.top_weights),
            hidden_h=np_(summary.hidden_in[0]),
            hidden_c=np_(summary.hidden_in[1]),
            next_belief_mean=np_(next_summary.mean),
            next_top_states=np_(next_summary.top_states),
            next_top_weights=np_(next_summary.top_weights),
        )
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

        self._last_states = next_states
        if dones.any():
            # SB3 has already reset the done envs: restart their belief on the new episode's first observation.
            assert self.env is not None
            done_mask = th.as_tensor(dones.astype(bool), device=self.device)
            idx = np.flatnonzero(dones)
            reset_infos = self._reset_infos()
            self._last_states[idx] = self._true_states([reset_infos[i] for i in idx], "reset")
            if self._exploring is not None:
                self._exploring[idx] = self._draw_exploring(len(idx))
            with th.inference_mode():
                fresh = filt.reset(belief, done_mask)
                fresh, fresh_summary = filt.update(fresh, self._obs_tensor(new_obs))
                self._count_degenerate(fresh_summary.degenerate & done_mask)  # the new episodes' first weighting
                belief, next_summary = _where(done_mask, fresh, belief), _where(done_mask, fresh_summary, next_summary)
        self._belief, self._summary = belief, next_summary

    # --- training ----------------------------------------------------------------------------------------------
    def _filter_losses(self, data: Any, logs: dict[str, list[float]]) -> list[LossTerm]:
        """
        The adversarial filter's losses (eq. 2): Z scores the true state high and both the filter's particles and the
        proposer's particles low, each paired with its own observation o_t; P fools Z (non-saturating). The shared
        forward passes (Z's observation encoder, P's proposals) and every random draw run here; the returned terms
        compute the two losses, which train disjoint parameters: Z's loss sees P's particles detached, and P's
        gradient is taken with respect to P's parameters only (Z scores the proposals but is not trained by it).
        With ``shared_proposal_pass`` (and the adversarial P) one term computes both from one pass of Z's head, with
        the same gradients (:meth:`~sb3_dualsmc.common.networks.SplitInputMLP.two_stream`).
        """
        z_model, proposer = self.policy.observation_model, self.policy.proposer
        n_k = self.discriminator_negatives or self.n_particles
        particles = data.particles
        if n_k < self.n_particles:  # an unbiased subsample of the filter's particles, without replacement
            keep = th.rand(particles.shape[:2], device=self.device).topk(n_k, dim=1).indices
            particles = particles.gather(1, keep.unsqueeze(-1).expand(-1, -1, particles.shape[-1]))
        autocast = {"device_type": self.device.type, "dtype": self._autocast_dtype or th.float32}
        autocast["enabled"] = self._autocast_dtype is not None
        if self.compile_update:
            return self._compiled_filter_loss_terms(data, logs, particles, autocast)
        with th.autocast(**autocast):
            image_feature = z_model.image_feature(data.observations)  # an image encoder shared with P runs once
            features, _ = z_model.encode(data.observations, (data.hidden_h, data.hidden_c), image_feature)
            proposals = proposer(data.observations, n_k, image_feature=image_feature) if proposer is not None else None
        assert isinstance(self.particle_filter, ParticleFilter)  # these losses train the particle filter's networks
        condition = self.particle_filter.condition  # the filter's own: observed components as observed
        if proposals is not None:
            proposals = condition(proposals, data.observations)
        shared = _reads_shared_pass(self.shared_proposal_pass, proposals, self.proposer_loss)
        candidates = [data.states.unsqueeze(1), particles]
        if proposals is not None:
            candidates.append(proposals if shared else proposals.detach())
        n_u = self.discriminator_uniform_negatives
        if n_u > 0:  # a fixed reference: states uniform over the state space's box (given the observed components)
            low, high = self.policy.normalizer.low, self.policy.normalizer.high
            uniform = low + (high - low) * th.rand(particles.shape[0], n_u, low.shape[0], device=self.device)
            candidates.append(condition(uniform, data.observations))

        if shared:

            def filter_losses() -> th.Tensor:
                with th.autocast(**autocast):  # one pass of Z's head for both losses
                    z_loss, p_loss = _shared_pass_losses(z_model, features, candidates, n_k, n_k, n_u)
                logs.setdefault("observation_loss", []).append(float(z_loss.detach()))
                logs.setdefault("proposer_loss", []).append(float(p_loss.detach()))
                return z_loss + p_loss

            return [LossTerm(filter_losses)]

        def observation_loss() -> th.Tensor:
            with th.autocast(**autocast):
                logits = z_model.logits(features, th.cat(candidates, dim=1)).float()
            z_loss = _discriminator_loss(logits, n_k, 0 if proposals is None else n_k, n_u)
            logs.setdefault("observation_loss", []).append(float(z_loss.detach()))
            return z_loss

        terms = [LossTerm(observation_loss)]
        if proposer is None or proposals is None:
            return terms

        def proposer_loss() -> th.Tensor:
            if self.proposer_loss == "adversarial":  # non-saturating generator loss, scored by Z
                with th.autocast(**autocast):
                    fooled = z_model.logits(features.detach(), proposals).float()
                loss = -F.logsigmoid(fooled).mean()
            else:  # regressive PF ("l2") or DPF ("density")
                normalize, bandwidth = self.policy.normalizer, self.density_bandwidth
                loss = _regression_proposer_loss(proposals, data.states, normalize, self.proposer_loss, bandwidth)
            logs.setdefault("proposer_loss", []).append(float(loss.detach()))
            return loss

        terms.append(LossTerm(proposer_loss, [p for p in proposer.parameters() if p.requires_grad]))
        return terms

    def _compiled_filter_loss_terms(
        self, data: Any, logs: dict[str, list[float]], particles: th.Tensor, autocast: dict[str, Any]
    ) -> list[LossTerm]:
        """
        :meth:`_filter_losses` through ``torch.compile`` (``compile_update``): the draws here, in eager's
        order (the subsample of the particles before this, then P's noise, then the uniform negatives), the losses in
        one compiled function (:func:`_filter_loss_values`), one term whose gradient trains Z by Z's loss and P by P's.
        """
        if isinstance(data.observations, dict):
            raise ValueError("compile_update supports flat (vector) observations, not Dict observations")
        z_model, proposer = self.policy.observation_model, self.policy.proposer
        n_k, batch = particles.shape[1], particles.shape[0]
        noise = None
        if proposer is not None and self.proposer_loss != "none":
            noise = th.randn(batch, n_k, proposer.noise_dim, device=self.device)  # (B, n, noise_dim), as P draws it
        n_u, uniform = self.discriminator_uniform_negatives, None
        if n_u > 0:
            low, high = self.policy.normalizer.low, self.policy.normalizer.high
            uniform = low + (high - low) * th.rand(batch, n_u, low.shape[0], device=self.device)
        if self._compiled_filter_losses is None:
            self._compiled_filter_losses = th.compile(_filter_loss_values, dynamic=False)
        assert isinstance(self.particle_filter, ParticleFilter)
        inputs = (data.observations, (data.hidden_h, data.hidden_c), data.states, particles, noise, uniform)
        config = (self.proposer_loss, float(self.density_bandwidth), self.policy.normalizer, autocast)
        config += (bool(self.shared_proposal_pass),)

        def losses() -> th.Tensor:
            compiled = self._compiled_filter_losses
            assert compiled is not None
            # Z's LSTM step reads an nn.LSTM's parameters (not its forward), which dynamo traces only with allow_rnn
            # (one patch for every call: a new one per call would leak a ContextVar each)
            with allow_rnn():
                z_loss, p_loss = compiled(z_model, proposer, self.particle_filter.condition, *inputs, *config)
            logs.setdefault("observation_loss", []).append(float(z_loss.detach()))
            if p_loss is None:
                return z_loss
            logs.setdefault("proposer_loss", []).append(float(p_loss.detach()))
            return z_loss + p_loss

        return [LossTerm(losses)]

    def _rl_losses(self, data: Any, logs: dict[str, list[float]], generator: th.Generator) -> th.Tensor:
        """
        The losses of T (and its reward head), the critic Q, the policy π and the entropy coefficient α (Algorithm 2,
        line 6 and SAC on the belief): one sum, each term reaching only its own network's parameters (targets are
        detached, and Q scores π's actions with its parameters frozen). Their noise comes from ``generator``.
        """
        policy = self.policy
        ent_coef = self.entropy_coefficient()
        inputs = (
            *self._belief_input(data.next_belief_mean, data.next_top_states),
            *self._belief_input(data.belief_mean, data.top_states),
        )
        # π's noise for the next action, then for the action Q scores (the order in which π's two samples draw it)
        shape = (data.states.shape[0], policy.actor.action_dim)
        noises = (gen.randn(shape, generator, self.device), gen.randn(shape, generator, self.device))
        losses = _rl_loss_values
        if self.compile_update:
            if self._compiled_rl_losses is None:
                self._compiled_rl_losses = th.compile(_rl_loss_values, dynamic=False)
            losses = self._compiled_rl_losses
        transition_loss, reward_loss, critic_loss, actor_loss, log_pi = losses(policy, data, inputs, noises, ent_coef)
        total_loss = transition_loss + reward_loss + critic_loss + actor_loss
        if self.log_ent_coef is not None:
            ent_coef_loss = -(self.log_ent_coef * (log_pi + self.target_entropy_value)).mean()
            total_loss = total_loss + ent_coef_loss
            logs.setdefault("ent_coef_loss", []).append(float(ent_coef_loss.detach()))
        for name, value in (
            ("transition_loss", transition_loss),
            ("reward_loss", reward_loss),
            ("critic_loss", critic_loss),
            ("actor_loss", actor_loss),
            ("ent_coef", ent_coef),
        ):
            logs.setdefault(name, []).append(float(value.detach()))
        return total_loss

    def _lstm_filter_loss(self, data: Any, logs: dict[str, list[float]]) -> th.Tensor:
        """The LSTM filter baseline: the LSTM's state estimate regresses the true state (squared error, normalised)."""
        estimator = self.policy.state_estimator
        assert estimator is not None
        features, _ = estimator.encode(data.observations, (data.hidden_h, data.hidden_c))
        normalize = self.policy.normalizer
        loss = (normalize(estimator.estimate(features)) - normalize(data.states)).pow(2).sum(-1).mean()
        logs.setdefault("lstm_filter_loss", []).append(float(loss.detach()))
        return loss

    def _parallel_threads(self) -> int | None:
        """Intra-op torch threads of each of the update's two threads (None: the update runs on one thread)."""
        budget = self._thread_budget or th.get_num_threads()
        if self.parallel_update == "auto":
            parallel = self.device.type == "cpu" and budget > 1 and self.n_envs > 1
        else:
            parallel = bool(self.parallel_update)
        return max(1, budget // 2) if parallel else None

    def _split_threads(self) -> int | None:
        """Intra-op threads of the calling thread and of the worker while ``learn`` runs (None: all of them for one)."""
        if self.async_update or self.update_process:
            return max(1, (self._thread_budget or th.get_num_threads()) // 2)
        return self._parallel_threads()

    def _update_optimizers(self) -> list[th.optim.Optimizer]:
        """The optimizers of a gradient update: all networks' and, with a learned entropy coefficient, α's."""
        if self.ent_coef_optimizer is None:
            return [self.policy.optimizer]
        return [self.policy.optimizer, self.ent_coef_optimizer]

    def _step_optimizers(self, optimizers: list[th.optim.Optimizer]) -> None:
        """The optimizer step of one gradient update (Algorithm 2, line 6) and the critic target's Polyak average."""
        for opt in optimizers:
            opt.step()
        polyak_update(self.policy.critic.parameters(), self.policy.critic_target.parameters(), self.tau)

    def _apply_update(self, optimizers: list[th.optim.Optimizer]) -> None:
        """:meth:`_step_optimizers`, counted as one update."""
        self._step_optimizers(optimizers)
        self._n_updates += 1

    def _record_update_logs(self, logs: dict[str, list[float]]) -> None:
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in logs.items():
            self.logger.record(f"train/{name}", float(np.mean(values)))

    def _finish_update(self) -> None:
        """Wait for the update left pending by ``async_update`` (re-raising its error) and apply its optimizer step."""
        pending, self._pending_update = self._pending_update, None
        if pending is None:
            return
        pending.future.result()
        self._apply_update(pending.optimizers)
        self._record_update_logs(pending.logs)

    def _discard_update(self) -> None:
        """Drop a pending update without applying it (after an error, or when other parameters are loaded)."""
        pending, self._pending_update = self._pending_update, None
        if pending is not None:
            pending.future.exception()  # waits; the error, if any, is not raised again

    def _train_in_learner(self, gradient_steps: int, batch_size: int) -> None:
        """``train`` with ``update_process``: apply the learner's pending update and start the next one there."""
        if self._learner is None:
            threads = self._split_threads() or 1
            seed = int(th.randint(2**62, (1,)))  # the learner's random streams, from the model's
            self._learner = start_learner(self, threads, seed, kind=self._learner_kind)
        if self.update_process == "filter":
            # This call's batches, drawn here so that the learner's filter updates and the RL updates below train on
            # the same transitions, as one update of all networks does
            indices = [self.replay_buffer.sample_indices(batch_size) for _ in range(gradient_steps)]
            self._learner.exchange(gradient_steps, batch_size, indices)
            self._train_rl(indices)  # while the learner runs the filter's update on the same batches
        else:
            self._learner.exchange(gradient_steps, batch_size)
        if self.num_timesteps >= self._total_timesteps:
            self._learner.wait()  # learn()'s last update: no env step is left to overlap, and on_training_end must see it

    def _train_rl(self, indices: BatchIndices) -> None:
        """
        ``update_process="filter"``'s updates in this process: the losses of T, Q, π and α (Algorithm 2, line 6) and
        the target critic's average, one update per batch of ``indices`` (slot and env indices, (B,) each); the
        filter's networks (Z, P) get no gradient here, so the optimizer step leaves them (and their moments) to the
        learner.
        """
        self.policy.set_training_mode(True)
        optimizers = self._update_optimizers()
        self._update_learning_rate(optimizers)
        logs: dict[str, list[float]] = {}
        generator = th.Generator(device=self.device)
        for batch_inds, env_indices in indices:
            data = self.replay_buffer.samples_at(batch_inds, env_indices)
            for opt in optimizers:
                opt.zero_grad(set_to_none=True)
            generator.manual_seed(int(th.randint(2**62, (1,))))  # the RL losses' noise, as in train()
            self._rl_losses(data, logs, generator).backward()
            self._step_optimizers(optimizers)  # (counted by the learner's filter half of the same update)
        self._record_update_logs(logs)

    def _train_filter(self, indices: BatchIndices) -> None:
        """
        The learner's side of ``update_process="filter"``: the filter's losses (eq. 2: Z's and P's) and their optimizer
        step, one update per batch of ``indices`` (slot and env indices, (B,) each, drawn by the actor); T, Q, π and α
        get no gradient here (the actor trains them, :meth:`_train_rl`).
        """
        policy = self.policy
        policy.set_training_mode(True)
        self._update_learning_rate([policy.optimizer])
        logs: dict[str, list[float]] = {}
        for batch_inds, env_indices in indices:
            data = self.replay_buffer.samples_at(batch_inds, env_indices)
            policy.optimizer.zero_grad(set_to_none=True)
            _backward_all(self._filter_losses(data, logs))
            policy.optimizer.step()
            self._n_updates += 1
        self._record_update_logs(logs)

    def _stop_learner(self, keep_state: bool) -> None:
        """End the update process; ``keep_state``: first take in its last update and its optimizer states."""
        learner, self._learner = self._learner, None
        if learner is None:
            return
        try:
            if keep_state:
                learner.fetch_state()
        finally:
            learner.close()

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.update_process and self._thread_budget is not None:  # inside learn(): the learner process updates
            self._train_in_learner(gradient_steps, batch_size)
            return
        # (outside learn(), e.g. updates on a loaded replay buffer, there is no acting to overlap: they run here)
        self._finish_update()  # the update that async_update left running during the last env step
        policy = self.policy
        policy.set_training_mode(True)
        optimizers = self._update_optimizers()
        self._update_learning_rate(optimizers)
        logs: dict[str, list[float]] = {}
        per_thread = self._parallel_threads()
        if (per_thread is not None or self.async_update) and self._update_pool is None:
            self._update_pool = ThreadPoolExecutor(1, thread_name_prefix="dualsmc-update")
        generator = th.Generator(device=self.device)

        for step in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[arg-type]
            for opt in optimizers:
                opt.zero_grad(set_to_none=True)
            # The update's losses train disjoint sets of parameters, so their gradients can be computed separately
            # (and, with parallel_update, the filter's and the rest on two threads) with exactly the same result as one
            # backward pass of their sum. All randomness is drawn from the global RNG before they run: the RL losses'
            # noise from a generator seeded from it, so that the run is the same in either mode.
            generator.manual_seed(int(th.randint(2**62, (1,))))
            if self.filter_type == "lstm" and not self.full_observation:
                terms = [LossTerm(partial(self._lstm_filter_loss, data, logs))]
            elif not self.full_observation:
                terms = self._filter_losses(data, logs)
            else:
                terms = []
            terms.append(LossTerm(partial(self._rl_losses, data, logs, generator)))
            if self.async_update and step == gradient_steps - 1:
                # Every random draw and every forward pass runs here; the backward pass (which reads the saved
                # tensors and writes only .grad) overlaps the next env step, and the optimizer step waits for it.
                losses = [(term.compute(), term.parameters) for term in terms]
                pool = self._update_pool
                assert pool is not None
                future = pool.submit(_backward_losses, losses, self._split_threads())
                self._pending_update = _PendingUpdate(future, optimizers, logs)
                if self.num_timesteps >= self._total_timesteps:
                    # learn()'s last update: no env step is left to overlap, and on_training_end must see it applied
                    self._finish_update()
                return
            if per_thread is not None and len(terms) > 1:
                threads = th.get_num_threads()
                th.set_num_threads(per_thread)  # two teams of the full budget would oversubscribe the cores
                try:
                    pending = self._update_pool.submit(_backward_all, terms[1:], per_thread)  # type: ignore[union-attr]
                    try:
                        _backward(terms[0])  # Z's loss: the largest batch (B × (1 + 2 × negatives) rows)
                    finally:
                        pending.result()
                finally:
                    th.set_num_threads(threads)
            else:
                _backward_all(terms)
            self._apply_update(optimizers)
        self._record_update_logs(logs)

    # --- acting as a user does -----------------------------------------------------------------------------------
    def _check_observation(self, observation: Any) -> tuple[np.ndarray | dict[str, np.ndarray], bool]:
        """Validate an observation (or a batch) against the observation space; return it batched, and whether it was."""
        if isinstance(self.observation_space, spaces.Dict):
            if not isinstance(observation, dict) or set(observation) != set(self.observation_space.spaces):
                got = sorted(observation) if isinstance(observation, dict) else type(observation).__name__
                raise TypeError(
                    f"DualSMC.predict expects a dict observation with keys {sorted(self.observation_space.spaces)}, got {got}"
                )
            checked = {key: self._check_array(observation[key], self.observation_space[key], key) for key in observation}
            flags = {vectorized for _, vectorized in checked.values()}
            sizes = {array.shape[0] for array, _ in checked.values()}
            if len(flags) != 1 or len(sizes) != 1:
                raise ValueError("The observation's keys disagree on the batch size (some batched, some not)")
            return {key: array for key, (array, _) in checked.items()}, flags.pop()
        if isinstance(observation, dict):
            raise TypeError(f"DualSMC.predict expects a numpy array observation for {self.observation_space}, got a dict")
        array, vectorized = self._check_array(observation, self.observation_space, "observation")
        return array.astype(np.float32), vectorized

    @staticmethod
    def _check_array(observation: Any, space: spaces.Space, name: str) -> tuple[np.ndarray, bool]:
        if not isinstance(observation, np.ndarray | list | tuple | th.Tensor):
            raise TypeError(f"DualSMC.predict expects a numpy array for {name}, got {type(observation).__name__}")
        obs = np.asarray(observation.cpu() if isinstance(observation, th.Tensor) else observation)
        if not (np.issubdtype(obs.dtype, np.floating) or np.issubdtype(obs.dtype, np.integer)):
            raise TypeError(f"{name} has dtype {obs.dtype}; expected a numeric array like {space.dtype}")
        shape = space.shape
        if obs.shape == shape:
            vectorized = False
            obs = obs[None]
        elif obs.shape[1:] == shape and obs.ndim == len(shape) + 1:
            vectorized = True
        else:
            raise ValueError(
                f"{name} has shape {obs.shape}; expected {shape} or (n_envs, {', '.join(map(str, shape))}) "
                f"for the space {space}"
            )
        if np.issubdtype(obs.dtype, np.floating) and not np.all(np.isfinite(obs)):
            raise ValueError(f"{name} contains NaN or inf")
        return obs.astype(space.dtype, copy=False), vectorized

    def _belief_from_state(self, state: Any, n_envs: int) -> Belief:
        model = self.policy.observation_model
        d = self.state_space.shape[0]
        expected = [
            ("particles", (n_envs, self.particle_filter.n_particles, d)),
            ("log_weights", (n_envs, self.particle_filter.n_particles)),
            ("lstm_h", (n_envs, model.lstm_layers, model.lstm_hidden_size)),
            ("lstm_c", (n_envs, model.lstm_layers, model.lstm_hidden_size)),
            ("steps", (n_envs,)),
        ]
        if not isinstance(state, tuple | list) or len(state) != len(expected):
            raise ValueError(
                "state must be the belief tuple returned by DualSMC.predict "
                f"({', '.join(name for name, _ in expected)}), got {type(state).__name__}"
            )
        for (name, shape), array in zip(expected, state, strict=True):
            array = np.asarray(array)
            if array.shape != shape:
                raise ValueError(f"Belief state field {name!r} has shape {array.shape}, expected {shape}")
            if name == "steps":
                if not (np.issubdtype(array.dtype, np.integer) and (array >= 0).all()):
                    raise ValueError(f"Belief state field 'steps' must hold filter steps (integers >= 0), got {array}")
            elif np.isnan(array).any():
                raise ValueError(f"NaN in the belief state field {name!r}")
            # a log-weight may be −inf (a particle of zero weight); a particle or an LSTM state must be finite
            elif (np.isposinf(array) if name == "log_weights" else ~np.isfinite(array)).any():
                raise ValueError(f"inf in the belief state field {name!r}")
        return Belief.from_numpy(state, device=self.device)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        generator: gen.RandomSource = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """
        Filter the observation into the belief and plan an action on it (one step of Algorithm 1).

        :param observation: o_t, shape ``observation_space.shape`` or (n_envs, ...)
        :param state: the belief returned by the previous call (None: start from the prior). The belief is a tuple
            (particles (n, K, D), log-weights (n, K), LSTM h and c (n, layers, hidden), filter steps (n,)), already
            advanced through the transition model with the returned action.
        :param episode_start: (n,) booleans, True where a new episode starts (its belief restarts from the prior)
        :param deterministic: make the action a function of (observation, state): the filter's and the planner's
            noise come from a generator seeded by a fixed seed and the belief's filter steps
            (:func:`deterministic_generator`), and the highest-weight trajectory is executed. Each env draws from
            its own generator, so an env's noise does not depend on the envs beside it (the batched products' float
            rounding does, which the planner can amplify over an episode)
        :param generator: where a stochastic call draws its noise (the filter's, π's and the choice of trajectory):
            None, torch's global RNG (as SB3's ``predict``); a ``torch.Generator`` on the model's device; or an
            :class:`~sb3_dualsmc.common.generators.EnvGenerators` with one generator per env, each env's noise from its
            own, so that a caller who keeps an env's generator over its episode gets noise that does not depend on the
            envs beside it (``evaluate_pomdp(..., agent_seed=...)`` does). The generators advance in place. Not with
            ``deterministic=True``, which seeds its own
        :return: the action (unscaled to the action space) and the next belief state
        """
        obs, vectorized = self._check_observation(observation)
        n_envs = observation_batch_size(obs)
        if generator is not None:
            self._check_generator(generator, n_envs, deterministic)
        self.policy.set_training_mode(False)
        with th.inference_mode():
            belief = None if state is None else self._belief_from_state(state, n_envs)
            starts = None if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(n_envs)
            if deterministic:  # seeded by the filter steps the belief starts from (validated above: state[-1])
                steps = np.zeros(n_envs, dtype=np.int64) if state is None else np.asarray(state[-1], dtype=np.int64)
                if starts is not None:
                    steps = np.where(starts, 0, steps)
                generator = deterministic_generator(steps, self.device)
            if belief is None:
                belief = self.particle_filter.initial_belief(n_envs, self.device, generator)
            elif starts is not None:
                belief = self.particle_filter.reset(belief, th.as_tensor(starts, device=self.device), generator)
            obs_t = self._obs_tensor(obs)
            belief, summary = self.particle_filter.update(belief, obs_t)
            self._count_degenerate(summary.degenerate)
            self.last_belief_mean = summary.mean.cpu().numpy()
            plan = self._plan(summary, deterministic, generator, record=self.record_plans)
            if self.record_plans:
                self.last_plan, self.last_summary = plan, summary
            belief = self.particle_filter.resample(belief, obs_t, generator)
            belief = self.particle_filter.predict(belief, plan.actions, generator)
        actions = np.clip(
            self.policy.unscale_action(plan.actions.cpu().numpy()), self.action_space.low, self.action_space.high
        )
        if not vectorized:
            actions = actions[0]
        return actions, belief.to_numpy()

    def _check_generator(self, generator: Any, n_envs: int, deterministic: bool) -> None:
        """Validate ``predict``'s ``generator`` for a batch of ``n_envs``."""
        if deterministic:
            raise ValueError(
                "predict(deterministic=True) draws from generators seeded by each env's belief; "
                "pass a generator only for stochastic actions"
            )
        if not isinstance(generator, th.Generator | gen.EnvGenerators):
            raise TypeError(f"generator must be a torch.Generator or an EnvGenerators, got {type(generator).__name__}")
        if isinstance(generator, gen.EnvGenerators) and len(generator) != n_envs:
            raise ValueError(f"{len(generator)} generators for a batch of {n_envs} envs: EnvGenerators needs one per env")
        generators = generator.generators if isinstance(generator, gen.EnvGenerators) else [generator]
        devices = sorted({g.device.type for g in generators})
        if devices != [self.device.type]:
            raise ValueError(f"generators on {devices} for a model on {self.device}: they must be on the model's device")

    # --- saving ------------------------------------------------------------------------------------------------
    def _excluded_save_params(self) -> list[str]:
        acting = ["particle_filter", "planner", "_belief", "_summary", "_last_states", "_planner_copies"]
        acting += ["_planner_copies_version", "last_plan", "last_summary", "last_belief_mean", "_update_pool"]
        acting += ["_thread_budget", "_pending_update", "_compiled_plans", "_compiled_transition", "_learner"]
        acting += ["_compiled_filter_losses", "_compiled_rl_losses"]
        acting += ["_learner_kind"]
        return [*super()._excluded_save_params(), *acting]

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto") -> None:
        if not isinstance(load_path_or_dict, dict):
            from stable_baselines3.common.save_util import load_from_zip_file

            _, load_path_or_dict, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)
        if self._learner is not None:
            raise RuntimeError("Cannot set parameters while learn() runs with update_process=True")
        self._discard_update()  # its gradient belongs to the parameters being replaced
        params = dict(load_path_or_dict)
        optimizer = params.get("policy.optimizer")
        if optimizer is not None and len(optimizer.get("param_groups", [])) > 1:
            # Checkpoints of the first sessions kept one parameter group per network, in the order of today's single
            # group: concatenating their parameter indices restores the same per-parameter Adam state.
            groups = optimizer["param_groups"]
            merged = {**groups[0], "params": [i for group in groups for i in group["params"]]}
            params["policy.optimizer"] = {**optimizer, "param_groups": [merged]}
        encoder = getattr(self.policy, "image_encoder", None)
        fc_weight = (params.get("policy") or {}).get("image_encoder.fc.0.weight")
        legacy_stride = encoder is not None and fc_weight is not None and "image_last_stride" not in self.policy_kwargs
        if legacy_stride and fc_weight.shape[1] != encoder.fc[0].in_features:
            # Image checkpoints from before image_last_stride (sessions 9-18) had the third convolution at stride 1
            self.policy_kwargs = {**self.policy_kwargs, "image_last_stride": 1}
            self._setup_model()  # (keeps the replay buffer it has)
        super().set_parameters(params, exact_match=exact_match, device=device)
        self._parameters_version += 1  # the planner's bf16 copies are stale

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        tensors: list[str] = []
        if self.ent_coef_optimizer is not None:
            state_dicts.append("ent_coef_optimizer")
            tensors.append("log_ent_coef")
        return state_dicts, tensors

    @property
    def _tunes_allocator(self) -> bool:
        """Whether ``learn`` (and ``update_process``'s learner) make glibc's malloc keep freed memory."""
        return self.tune_allocator is True or (self.tune_allocator == "auto" and self.device.type == "cpu")

    def learn(
        self: SelfDualSMC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DualSMC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDualSMC:
        if self._tunes_allocator:
            retain_freed_memory()  # the update's large tensors reuse freed pages instead of faulting in new ones
        # With the parallel update, the caller's torch threads are shared out: half of them for acting and for each of
        # the update's two threads (restored afterwards).
        # So does async_update: half for acting, half for the worker's backward pass.
        # So does update_process: half for acting, half for the learner process.
        if self.update_process:
            self._check_update_process()
        self._thread_budget = th.get_num_threads()
        per_thread = self._split_threads()
        if per_thread is not None:
            th.set_num_threads(per_thread)
        finished = False
        try:
            super().learn(
                total_timesteps=total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=tb_log_name,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )
            finished = True
            return self  # with every update applied (the last train() of learn and an early stop finish the pending one)
        finally:
            self._stop_learner(keep_state=finished)  # after an error: the pending update is dropped
            self._discard_update()  # after an error: the pending update is dropped
            self._shutdown_update_pool()
            th.set_num_threads(self._thread_budget)
            self._thread_budget = None

    def _check_update_process(self) -> None:
        if self.device.type != "cpu":
            raise ValueError(f"update_process runs the updates in a second CPU process; this model is on {self.device}")
        if self._vec_normalize_env is not None or (self.env is not None and unwrap_vec_normalize(self.env) is not None):
            raise ValueError("update_process does not support VecNormalize: the learner samples without the env's statistics")

    def save(self, *args: Any, **kwargs: Any) -> None:
        """SB3's ``save``; during ``learn`` with ``update_process``, of the learner's latest update and optimizer
        states (waiting for the pending update), while acting goes on as without the save."""
        if self._learner is None:
            super().save(*args, **kwargs)
            return
        with self._learner.latest_state():
            super().save(*args, **kwargs)

    def _shutdown_update_pool(self) -> None:
        """End the update's worker thread (``parallel_update``, ``async_update``); the next update starts a new one."""
        pool, self._update_pool = self._update_pool, None
        if pool is not None:
            pool.shutdown(wait=True)
