"""
The DualSMC planner: sequential Monte Carlo planning on the filter's belief (paper Algorithm 2, eq. 3).

The planner knows nothing of the filter's training. It receives, per environment, the belief mean and the top-M
particles with their weights, and three functions: the policy π, the model T (next state and reward) and the critic
Q. It runs N trajectories × M particles × H steps for all E environments in one batch of shape (E, N, M, ·); the
particle-independent variant (PI-SMCP, Appendix A, Algorithm 3) runs M·N single-state trajectories as (E, M·N, 1, ·).
"""

from collections.abc import Callable
from dataclasses import dataclass

import torch as th

from sb3_dualsmc.common import generators as gen
from sb3_dualsmc.common import resampling as rs

PolicyFn = Callable[[th.Tensor, th.Tensor, gen.RandomSource], tuple[th.Tensor, th.Tensor]]
"""(top states (B, M, D), belief mean (B, D), generator) -> (actions (B, A), log π (B,))"""
ModelFn = Callable[[th.Tensor, th.Tensor, gen.RandomSource], tuple[th.Tensor, th.Tensor]]
"""(states (B, M, D), actions (B, 1, A), generator) -> (next states (B, M, D), rewards (B, M))"""
ValueFn = Callable[[th.Tensor, th.Tensor], th.Tensor]
"""(states (B, M, D), actions (B, 1, A)) -> Q (B, M)"""


@dataclass
class PlanResult:
    """
    :param actions: the executed first actions, (E, A)
    :param first_actions: every surviving trajectory's first action, (E, N, A) (N' = M·N trajectories for PI-SMCP)
    :param log_weights: the final normalised planning log-weights, (E, N)
    :param trajectories: the surviving trajectories' particle states, (E, N, H + 1, M, D), when recorded (M = 1 where
        each trajectory carries one state)
    :param chosen: index of the executed trajectory, (E,)
    """

    actions: th.Tensor
    first_actions: th.Tensor
    log_weights: th.Tensor
    trajectories: th.Tensor | None
    chosen: th.Tensor


class SMCPlanner:
    """
    DualSMC-P (Algorithm 2).

    Every trajectory n starts from the same top-M particles and belief mean. At each planning step i,
    a_i^n ~ π(top-M_i^n, mean_i^n) (line 5); every particle advances through T (line 6); the mean is recomputed with
    the fixed initial weights w̃ (line 7); and the trajectory's log-weight grows by Σ_m w̃_m A^{m,n} (line 8) with the
    advantage of eq. 3, A = Q(ŝ_i, a_i) − Q(ŝ_{i−1}, a_{i−1}) + r_{i−1} − log π(a_i | ·) (previous Q and r are 0 at
    i = t). Every ``resample_every`` steps the trajectories are resampled by weight, reindexing every per-trajectory
    array (states, mean, first action, previous Q and reward), and their weights reset (lines 10-12). At the end one
    trajectory is drawn by its weight and its first action executed (line 15: the paper resamples, then draws uniformly,
    which is the same distribution; skipping the last resampling keeps the weights, so that ``deterministic=True`` can
    execute the highest-weight trajectory).

    :param n_trajectories: N
    :param horizon: H, the number of planning steps: actions scored per trajectory. Algorithm 2's loop "for i = t:t+H"
        is read as the H steps t … t+H−1 (the trajectory x_{t:t+H} has H + 1 states), so that H = 1 (the modified
        Reacher's column C) scores the executed action alone
    :param resample_every: resample the trajectories after every ``resample_every``-th planning step
    :param resampling: the resampling scheme's name (see :mod:`sb3_dualsmc.common.resampling`)
    """

    def __init__(self, n_trajectories: int = 30, horizon: int = 10, resample_every: int = 3, resampling: str = "multinomial"):
        if n_trajectories < 1:
            raise ValueError(f"n_trajectories (N) must be >= 1, got {n_trajectories}")
        if horizon < 1:
            raise ValueError(f"planning_horizon (H) must be >= 1, got {horizon}")
        if resample_every < 1:
            raise ValueError(f"planner_resample_every must be >= 1, got {resample_every}")
        if resampling not in rs.SCHEMES:
            raise ValueError(f"Unknown resampling scheme {resampling!r}, choose one of {sorted(rs.SCHEMES)}")
        self.n_trajectories = n_trajectories
        self.horizon = horizon
        self.resample_every = resample_every
        self.resample_scheme = rs.SCHEMES[resampling]

    def plan(
        self,
        mean: th.Tensor,
        top_states: th.Tensor,
        top_weights: th.Tensor,
        policy: PolicyFn,
        model: ModelFn,
        value: ValueFn,
        deterministic: bool = False,
        generator: gen.RandomSource = None,
        record_trajectories: bool = False,
        entropy_coef: float | th.Tensor = 1.0,
        particle_independent: bool = False,
        policy_top_m: int | None = None,
    ) -> PlanResult:
        """
        :param mean: the belief mean, (E, D)
        :param top_states: the top-M particles, (E, M, D)
        :param top_weights: their filter weights, (E, M) (normalised here, line 1)
        :param policy: π
        :param model: T (next states and rewards)
        :param value: Q
        :param deterministic: execute the highest-weight trajectory instead of drawing one
        :param generator: source of all randomness (the global RNG when None)
        :param record_trajectories: keep every planning step's particle states (for plots); off when acting
        :param entropy_coef: α, the weight of −log π in the advantage: A = TD − α log π. Eq. 3 writes α = 1; with a
            critic trained at the entropy temperature α (SAC), α is the scale that makes −log π commensurate with Q
        :param particle_independent: PI-SMCP (Appendix A, Algorithm 3) instead of DualSMC-P: N trajectories from each
            of the M particles, M·N in all, each carrying its root particle alone as if it were the state; trajectory
            m·N + n starts with weight w̃_m (lines 1-2), and the M·N are weighted, resampled and drawn from jointly
            (lines 7-13), so that a particle whose trajectories score higher advantages takes over. ``mean`` is unused
        :param policy_top_m: how many particle inputs π takes, when trajectories carry one state (``top_states`` of
            shape (E, 1, D), or ``particle_independent``) and π was built for M > 1: the state is repeated M times
            for π alone, while T and Q advance and score it once (None: π takes what the trajectory carries)
        """
        n_envs, top_m, state_dim = top_states.shape
        w_tilde = top_weights / top_weights.sum(-1, keepdim=True).clamp_min(1e-30)  # line 1
        if particle_independent:  # Algorithm 3, lines 1-2: M·N single-state trajectories, weighted by their root
            n = top_m * self.n_trajectories
            states = top_states.repeat_interleave(self.n_trajectories, dim=1).unsqueeze(2)  # (E, M·N, 1, D)
            log_w = th.log(w_tilde).repeat_interleave(self.n_trajectories, dim=1)
            top_m, w_tilde = 1, th.ones(n_envs, 1, 1, device=top_states.device)
            belief_mean = states[:, :, 0]
        else:  # Algorithm 2, line 2: every trajectory starts from the same top-M particles and belief mean
            n = self.n_trajectories
            states = top_states.unsqueeze(1).expand(n_envs, n, top_m, state_dim)
            log_w = th.zeros(n_envs, n, device=top_states.device)
            w_tilde = w_tilde.unsqueeze(1)  # (E, 1, M)
            belief_mean = mean.unsqueeze(1).expand(n_envs, n, state_dim)
        repeat_for_policy = policy_top_m is not None and top_m == 1 and policy_top_m > 1
        flat = n_envs * n
        prev_q = th.zeros(n_envs, n, top_m, device=top_states.device)
        prev_r = th.zeros_like(prev_q)
        path = [states] if record_trajectories else []
        first_action = None
        env_index = th.arange(n_envs, device=top_states.device).unsqueeze(-1)
        for i in range(self.horizon):
            s_flat = states.reshape(flat, top_m, state_dim)
            s_policy = s_flat.expand(flat, policy_top_m, state_dim) if repeat_for_policy else s_flat
            action, log_pi = policy(s_policy, belief_mean.reshape(flat, state_dim), generator)  # line 5
            a_flat = action.unsqueeze(1)
            q = value(s_flat, a_flat).view(n_envs, n, top_m)
            advantage = q - prev_q + prev_r - entropy_coef * log_pi.view(n_envs, n, 1)  # eq. 3
            log_w = log_w + (w_tilde * advantage).sum(-1)  # line 8
            action = action.view(n_envs, n, -1)
            if first_action is None:
                first_action = action
            if i + 1 == self.horizon:
                break  # the last step's successors would only feed a step that does not exist (recorded below)
            next_states, reward = model(s_flat, a_flat, generator)  # line 6
            states = next_states.view(n_envs, n, top_m, state_dim)
            belief_mean = (w_tilde.unsqueeze(-1) * states).sum(2)  # line 7
            prev_q, prev_r = q, reward.view(n_envs, n, top_m)
            if record_trajectories:
                path.append(states)
            # lines 10-12; not after the last step, where drawing one trajectory by weight (line 15) is the same draw
            if (i + 1) % self.resample_every == 0 and i + 1 < self.horizon:
                ancestors = self.resample_scheme(th.softmax(log_w, dim=-1), n, generator)
                states, belief_mean = states[env_index, ancestors], belief_mean[env_index, ancestors]
                first_action, prev_q, prev_r = (
                    first_action[env_index, ancestors],
                    prev_q[env_index, ancestors],
                    prev_r[env_index, ancestors],
                )
                path = [p[env_index, ancestors] for p in path]
                log_w = th.zeros_like(log_w)
        assert first_action is not None
        log_w, _ = rs.normalize_log_weights(log_w)
        if deterministic:
            chosen = log_w.argmax(-1)
        else:
            chosen = gen.multinomial(log_w.exp(), 1, generator).squeeze(-1)  # line 15
        actions = first_action[th.arange(n_envs, device=top_states.device), chosen]
        if record_trajectories:  # after the draw, and on a saved RNG state, so that recording changes no later draw
            path.append(self._successors_without_draws(model, s_flat, a_flat, generator).view(n_envs, n, top_m, state_dim))
        return PlanResult(actions, first_action, log_w, th.stack(path, dim=2) if path else None, chosen)

    @staticmethod
    def _successors_without_draws(model: ModelFn, states: th.Tensor, actions: th.Tensor, generator: gen.RandomSource):
        """T's successors of the last planning step (for the recorded trajectories), leaving the RNG as it was."""
        if generator is not None:
            saved = generator.get_state()
            successors = model(states, actions, generator)[0]
            generator.set_state(saved)
            return successors
        with th.random.fork_rng(devices=[states.device] if states.device.type == "cuda" else []):
            return model(states, actions, None)[0]
