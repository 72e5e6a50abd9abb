"""The modified Reacher domain of DualSMC (Wang et al., IJCAI 2020, Section 5.3): Gymnasium's MuJoCo Reacher-v5 with the
target hidden from the observation."""

from __future__ import annotations

import os

# MuJoCo picks its OpenGL backend when it is imported: render off-screen through EGL unless the user chose otherwise.
os.environ.setdefault("MUJOCO_GL", "egl")

from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium import logger, spaces, utils
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

#: Episode length of Reacher-v5 (the ``TimeLimit`` of the registered ``ModifiedReacher-v0``).
MAX_EPISODE_STEPS = 50
#: Reacher-v5 draws the target uniformly in the open disc of this radius around the arm's base.
TARGET_RADIUS = 0.2
#: Reacher-v5 starts the joint angles uniformly in ``±INITIAL_ANGLE`` and the joint velocities in ``±INITIAL_VELOCITY``.
INITIAL_ANGLE = 0.1
INITIAL_VELOCITY = 0.005
#: Lengths of the arm (``reacher.xml``): base to elbow, elbow to fingertip.
LINK_LENGTHS = (0.1, 0.11)
#: The largest fingertip-target distance: the arm's reach plus the target disc's radius.
MAX_DISTANCE = sum(LINK_LENGTHS) + TARGET_RADIUS
#: Standard deviation of the noise on the observed distance (see :class:`ModifiedReacherEnv`).
OBS_NOISE_STD = 0.01
#: Bound of the joint velocities in the state (rad/s), see :class:`ModifiedReacherEnv`.
MAX_JOINT_VELOCITY = 50.0
#: Fingertip-target distance under which a step counts as a success: the fingertip sphere (radius 0.01) and the
#: target sphere (radius 0.009) of ``reacher.xml`` touch.
SUCCESS_DISTANCE = 0.02
#: Layout of the true state ``info["state"]``.
STATE_LABELS = ("cos q0", "cos q1", "sin q0", "sin q1", "dq0", "dq1", "target x", "target y")
STATE_DIM = len(STATE_LABELS)
#: Layout of the observation.
OBSERVATION_LABELS = ("cos q0", "cos q1", "sin q0", "sin q1", "dq0", "dq1", "distance")
#: Colour (RGB in [0, 1]) of the belief particles drawn by :meth:`ModifiedReacherEnv.render`.
PARTICLE_RGB = (0.6, 0.15, 0.8)
#: Radius of the particle markers (the target sphere has radius 0.009).
PARTICLE_SIZE = 0.006
#: The rendering camera: straight down onto the arena (x to the right, y up, 0.75 m across the image), so that the
#: belief over the target's position can be read off. Pass ``default_camera_config`` to change it.
DEFAULT_CAMERA_CONFIG: dict[str, Any] = {"distance": 0.9, "elevation": -90.0, "azimuth": 90.0, "lookat": np.zeros(3)}


def _box(low: list[float], high: list[float]) -> spaces.Box:
    """A float32 box with the given bounds."""
    return spaces.Box(low=np.array(low, dtype=np.float32), high=np.array(high, dtype=np.float32), dtype=np.float32)


class ModifiedReacherEnv(ReacherEnv):
    """
    Modified Reacher (DualSMC, Wang et al., IJCAI 2020, Section 5.3): Gymnasium's MuJoCo ``Reacher-v5`` (this class
    subclasses it: same model, physics, start distribution, reward and random stream) whose observation hides the
    target. The agent has to locate the target from a noisy distance and reach it.

    * **Action** ``a ∈ [-1, 1]²``: the two joint torques, as Reacher-v5.
    * **Observation** (7-D, float32) ``o = (cos q0, cos q1, sin q0, sin q1, q̇0, q̇1, r)``: Reacher-v5's observation
      without the target position and the fingertip−target vector (which reveals the target), plus
      ``r = ‖fingertip − target‖ + ε`` with ``ε ~ N(0, obs_noise_std²)``. The paper writes ``ε ~ N(0, 0.01)`` and calls
      it "a small noise (r is usually on the scale of 0.1)"; read as a variance, 0.01 would be a standard deviation
      of 0.1, as large as r itself, so the default takes 0.01 as the **standard deviation** (10 % of a typical r).
      The joint part is exact, as in Reacher, and is the state's (the velocities clipped to
      ``±max_joint_velocity``). The bounds of ``observation_space`` are finite: cos/sin in ``[-1, 1]``, velocities in
      ``±max_joint_velocity``, ``r`` in ``[-m, 0.41 + m]`` (0.41 m: the arm's reach plus the target disc's radius)
      with ``m = max(0.1, 10 · obs_noise_std)``; ``r`` is clipped to it (a > 10σ event, so in practice never; near the
      target the noisy ``r`` can be slightly negative).
    * **State** (8-D, float32, ``info["state"]`` after ``reset`` and every ``step``)
      ``s = (cos q0, cos q1, sin q0, sin q1, clip(q̇0), clip(q̇1), target x, target y)``: the noise-free observation
      with the distance replaced by the target position, i.e. Reacher-v5's own observation without its redundant
      fingertip−target vector (a function of the rest). This is the full state of the arm and target (the target
      never moves, joint 0 is symmetric under 2π turns of q0), so a transition model on it is Markov. The angles are
      given by cos/sin, not as angles: joint 0 is an unlimited hinge that winds up (q0 reaches ±19 rad within an
      episode of uniformly random actions, 73 rad under full torque), so raw q0 has no finite bound, and a wrapped
      q0 jumps by 2π whenever the arm passes ±π (several times per random-action episode), a discontinuity that
      the filter's learned transition model would have to fit. cos/sin are bounded, continuous, and are what the
      observation (and the policy of fully observed Reacher) sees. The joint part of the state is observed: the
      filter's real job is the target, the last two components. The env says so to a filter: ``static_state_dims``
      (the target) and ``observed_state_dims`` (the first six state components are observation components 0-5,
      without noise).
    * **State bounds** ``state_space``: cos/sin in ``[-1, 1]``, joint velocities in ``±max_joint_velocity``
      (default 50 rad/s; the state's and the observation's velocities are clipped to it), target in
      ``[-0.2, 0.2]²`` (the bounding box of Reacher's target disc). Measured over 200 episodes of 50 steps: uniformly
      random actions reach ``|q̇0| ≤ 41``, ``|q̇1| ≤ 27`` rad/s (99 % below 25 and 17); the clip acts only under
      sustained full torque in one direction (``|q̇0|`` up to 126, ``|q̇1|`` up to 43 rad/s), far faster than
      reaching a target 0.4 m away needs.
    * **Start** (Reacher-v5's ``reset_model``): ``q ~ U[-0.1, 0.1]²``, ``q̇ ~ U[-0.005, 0.005]²``, target uniform in
      the disc of radius 0.2. ``initial_state_space`` is the box of those (the disc by its bounding box), the prior
      of the filter's initial particles.
    * **Reward** exactly Reacher-v5's: ``−‖fingertip − target‖ − ‖a‖²`` (``info`` keeps ``reward_dist`` and
      ``reward_ctrl``); never terminates; the registered ``ModifiedReacher-v0`` truncates at 50 steps.
      ``info["distance"]`` is the noise-free fingertip−target distance and ``info["is_success"]`` is whether it is at
      most ``success_distance`` (default 0.02: the fingertip and target spheres touch) at that step; an episode
      counts as a success when its last step is one (as ``Monitor`` and the evaluation read it).
    * **Noise stream**: the observation noise comes from its own generator, derived from the reset seed, so that
      the arm and target follow Reacher-v5's random stream exactly: with the same seeds and actions, Reacher-v5 and
      this env have the same states and rewards, episode after episode.

    ``reset(options=...)`` takes optional ``"target"`` (x, y) (inside the disc of radius 0.2), ``"qpos"`` (q0, q1)
    and ``"qvel"`` (q̇0, q̇1) that replace the sampled ones (after the usual draws, so the random stream is unchanged).

    Rendering (``render_mode="rgb_array"``): MuJoCo off-screen (EGL by default, ``MUJOCO_GL``) with shadows and
    multisampling off and spheres/capsules tessellated with 12 slices instead of 28 (the model's ``vis.quality``; on
    a CPU-only machine's software OpenGL, 480 × 480 frames render at ~60 fps instead of Reacher-v5's ~27, ~35 fps with
    100 particles; the picture hardly changes), seen from straight above
    (:data:`DEFAULT_CAMERA_CONFIG`); the belief particles set by :meth:`set_render_particles` are drawn as small
    purple spheres (MuJoCo scene geoms) at their target positions, heavier ones more opaque.

    :param obs_noise_std: standard deviation of the Gaussian noise on the observed distance (0: noise-free)
    :param max_joint_velocity: the bound of the state's joint velocities (rad/s)
    :param success_distance: the fingertip−target distance of ``info["is_success"]``
    :param render_mode: ``None`` or ``"rgb_array"``
    :param width: width of the rendered image (pixels)
    :param height: height of the rendered image (pixels)
    :param default_camera_config: the rendering camera's settings (None: :data:`DEFAULT_CAMERA_CONFIG`)
    :param kwargs: passed to Reacher-v5's ``ReacherEnv`` (e.g. ``reward_control_weight``, ``camera_id``)
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        obs_noise_std: float = OBS_NOISE_STD,
        max_joint_velocity: float = MAX_JOINT_VELOCITY,
        success_distance: float = SUCCESS_DISTANCE,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        default_camera_config: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if obs_noise_std < 0:
            raise ValueError(f"obs_noise_std must be non-negative, got {obs_noise_std}")
        if not max_joint_velocity > 0 or not np.isfinite(max_joint_velocity):
            raise ValueError(f"max_joint_velocity must be positive and finite, got {max_joint_velocity}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Unsupported render_mode {render_mode!r}, expected one of {self.metadata['render_modes']}")
        camera = dict(DEFAULT_CAMERA_CONFIG if default_camera_config is None else default_camera_config)
        super().__init__(render_mode=render_mode, width=width, height=height, default_camera_config=camera, **kwargs)
        utils.EzPickle.__init__(
            self,
            obs_noise_std,
            max_joint_velocity,
            success_distance,
            render_mode,
            width,
            height,
            default_camera_config,
            **kwargs,
        )
        # ReacherEnv sets its own (four render modes): this env only renders off-screen.
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": int(np.round(1.0 / self.dt))}
        self.obs_noise_std = float(obs_noise_std)
        self.max_joint_velocity = float(max_joint_velocity)
        self.success_distance = float(success_distance)

        v, g = self.max_joint_velocity, TARGET_RADIUS
        margin = max(0.1, 10.0 * self.obs_noise_std)
        self.observation_space = _box([-1.0] * 4 + [-v, -v, -margin], [1.0] * 4 + [v, v, MAX_DISTANCE + margin])
        self.state_space = _box([-1.0] * 4 + [-v, -v, -g, -g], [1.0] * 4 + [v, v, g, g])
        c, s, v0 = float(np.cos(INITIAL_ANGLE)), float(np.sin(INITIAL_ANGLE)), INITIAL_VELOCITY
        self.initial_state_space = _box([c, c, -s, -s, -v0, -v0, -g, -g], [1.0, 1.0, s, s, v0, v0, g, g])
        #: The state components that never change within an episode (the target's position): a filter's transition
        #: model can keep them instead of learning that they do not move (DualSMC reads this attribute).
        self.static_state_dims = (STATE_LABELS.index("target x"), STATE_LABELS.index("target y"))
        #: Pairs (state index, observation index) of the state components that the observation holds without noise
        #: (the joints' cos/sin and velocities): a filter can take them as observed and track the target alone
        #: (DualSMC reads this attribute).
        self.observed_state_dims = tuple(
            (STATE_LABELS.index(label), OBSERVATION_LABELS.index(label)) for label in STATE_LABELS[:6]
        )

        self._noise_rng: np.random.Generator | None = None
        self._reset_options: dict[str, Any] | None = None
        self._render_particles: np.ndarray | None = None
        self._render_weights: np.ndarray | None = None

    # ------------------------------------------------------------------ models (vectorised, noise-free)
    @staticmethod
    def fingertip_position(states: np.ndarray) -> np.ndarray:
        """
        Fingertip position (forward kinematics of ``reacher.xml``) of a batch of states.

        :param states: array of shape ``(..., 8)`` laid out as ``info["state"]``
        :return: float64 array of shape ``(..., 2)``
        """
        states = np.asarray(states, dtype=np.float64)
        c0, c1, s0, s1 = states[..., 0], states[..., 1], states[..., 2], states[..., 3]
        c01, s01 = c0 * c1 - s0 * s1, s0 * c1 + c0 * s1  # cos, sin of q0 + q1
        l0, l1 = LINK_LENGTHS
        return np.stack([l0 * c0 + l1 * c01, l0 * s0 + l1 * s01], axis=-1)

    @classmethod
    def observe(cls, states: np.ndarray) -> np.ndarray:
        """
        Noise-free observations of a batch of states (the joint part copied, the distance from the kinematics).

        The env's distance is Reacher-v5's, from MuJoCo's body positions: it equals this one up to float32 rounding,
        except while joint 1 presses against its limit (±3 rad), where MuJoCo's body positions lag the joint angles
        by up to a physics substep (differences up to ~0.006 measured).

        :param states: array of shape ``(..., 8)`` laid out as ``info["state"]``
        :return: float32 array of shape ``(..., 7)``
        """
        states = np.asarray(states, dtype=np.float64)
        distance = np.linalg.norm(cls.fingertip_position(states) - states[..., 6:8], axis=-1)
        return np.concatenate([states[..., :6], distance[..., None]], axis=-1).astype(np.float32)

    # ------------------------------------------------------------------ MuJoCo
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model, data = super()._initialize_simulation()
        # No shadow map, no multisampling, coarser spheres: off-screen rendering (software OpenGL on machines without
        # a GPU) is many times faster, and the picture hardly changes.
        model.vis.quality.shadowsize = 0
        model.vis.quality.offsamples = 0
        model.vis.quality.numslices = 12
        model.vis.quality.numstacks = 6
        return model, data

    def _distance(self) -> float:
        return float(np.linalg.norm(self.get_body_com("fingertip") - self.get_body_com("target")))

    def _state(self) -> np.ndarray:
        q = self.data.qpos[:2]
        qvel = np.clip(self.data.qvel[:2], -self.max_joint_velocity, self.max_joint_velocity)
        return np.concatenate([np.cos(q), np.sin(q), qvel, self.data.qpos[2:4]]).astype(np.float32)

    def _get_obs(self) -> np.ndarray:
        """The noise-free observation (Reacher-v5's ``reset_model`` and ``step`` call it; noise is added after)."""
        state = self._state()
        return np.concatenate([state[:6], np.array([self._distance()], dtype=np.float32)])

    def _noisy(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_noise_std > 0:
            if self._noise_rng is None:
                # Its own stream, seeded from the env's seed: the arm and target draws stay those of Reacher-v5.
                seed = self.np_random_seed
                self._noise_rng = np.random.default_rng(None if seed < 0 else np.random.SeedSequence(seed, spawn_key=(1,)))
            obs = obs.copy()
            obs[6] += np.float32(self._noise_rng.normal(0.0, self.obs_noise_std))
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _get_info(self) -> dict[str, Any]:
        distance = self._distance()
        return {"state": self._state(), "distance": distance, "is_success": bool(distance <= self.success_distance)}

    def _get_reset_info(self) -> dict[str, Any]:
        return self._get_info()

    # ------------------------------------------------------------------ gym API
    @staticmethod
    def _check_options(options: dict[str, Any] | None) -> dict[str, np.ndarray]:
        checked: dict[str, np.ndarray] = {}
        for key in ("target", "qpos", "qvel"):
            if options is None or options.get(key) is None:
                continue
            value = np.asarray(options[key], dtype=np.float64).reshape(-1)
            if value.shape != (2,) or not np.all(np.isfinite(value)):
                raise ValueError(f"options[{key!r}] must be two finite numbers, got {options[key]}")
            if key == "target" and np.linalg.norm(value) > TARGET_RADIUS:
                raise ValueError(f"options['target'] = {tuple(value)} lies outside the target disc of radius {TARGET_RADIUS}")
            if key == "qpos" and abs(value[1]) > 3.0:
                raise ValueError(f"options['qpos'][1] = {value[1]} is outside joint 1's range [-3, 3]")
            checked[key] = value
        return checked

    def reset_model(self) -> np.ndarray:
        super().reset_model()  # Reacher-v5's draws, in its order
        options = self._reset_options or {}
        if options:
            qpos, qvel = self.data.qpos.copy(), self.data.qvel.copy()
            if "qpos" in options:
                qpos[:2] = options["qpos"]
            if "qvel" in options:
                qvel[:2] = options["qvel"]
            if "target" in options:
                qpos[2:4] = options["target"]
                self.goal = options["target"].copy()
            self.set_state(qpos, qvel)
        return self._get_obs()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Start a new episode as Reacher-v5 does.

        :param seed: seed of the env's random streams (the arm's and target's, and the derived noise stream)
        :param options: optional ``{"target": (x, y), "qpos": (q0, q1), "qvel": (q̇0, q̇1)}`` (any subset) replacing
            the sampled values
        :return: ``(observation, info)``
        """
        self._reset_options = self._check_options(options)
        if seed is not None:
            self._noise_rng = None  # re-derived from the new seed
        try:
            obs, info = super().reset(seed=seed, options=options)
        finally:
            self._reset_options = None
        return self._noisy(obs), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        Apply the joint torques for one Reacher-v5 step (two MuJoCo steps of 0.01 s).

        :param action: array of shape ``(2,)`` in ``[-1, 1]``
        :return: ``(observation, reward, terminated, truncated, info)``: Reacher-v5's reward, never terminated;
            the ``TimeLimit`` of the registered env truncates after 50 steps
        """
        obs, reward, terminated, truncated, info = super().step(action)
        info.update(self._get_info())
        return self._noisy(obs), float(reward), terminated, truncated, info

    # ------------------------------------------------------------------ rendering
    def set_render_particles(self, particles: np.ndarray | None, weights: np.ndarray | None = None) -> None:
        """
        Set the belief particles drawn (as small purple spheres at their target positions) by the following renders.

        :param particles: states of shape ``(K, 8)`` (laid out as ``info["state"]``) or target positions of shape
            ``(K, 2)``; ``None`` to draw none
        :param weights: optional non-negative weights of shape ``(K,)``; heavier particles are drawn more opaque
        """
        if particles is None:
            self._render_particles, self._render_weights = None, None
            return
        particles = np.asarray(particles, dtype=np.float64)
        if particles.ndim != 2 or particles.shape[1] not in (2, STATE_DIM):
            raise ValueError(f"particles must have shape (K, {STATE_DIM}) or (K, 2), got {particles.shape}")
        if weights is not None:
            weights = np.asarray(weights, dtype=np.float64).reshape(-1)
            if weights.shape != (particles.shape[0],):
                raise ValueError(f"weights must have shape ({particles.shape[0]},), got {weights.shape}")
        self._render_particles, self._render_weights = particles[:, -2:].copy(), weights

    def render(self) -> np.ndarray | None:
        """
        Render the arm and the target from above, with the particles set by :meth:`set_render_particles`.

        :return: uint8 RGB image of shape ``(height, width, 3)``; None (with a warning) without a render mode
        """
        if self.render_mode is None:
            logger.warn("You are calling render method without specifying any render mode (pass render_mode='rgb_array').")
            return None
        targets = self._render_particles
        if targets is not None and len(targets) > 0:
            viewer = self.mujoco_renderer._get_viewer(self.render_mode)
            if self._render_weights is not None and np.max(self._render_weights) > 0:
                w = np.clip(self._render_weights, 0.0, None) / np.max(self._render_weights)
                alpha = 0.25 + 0.75 * w
            else:
                alpha = np.full(len(targets), 0.8)
            # The scene holds max_geom geoms, the model's among them: draw the heaviest particles that fit.
            room = max(0, viewer.scn.maxgeom - self.model.ngeom - 8)
            order = np.argsort(alpha, kind="stable")[::-1][:room]
            z = float(self.get_body_com("target")[2])
            for i in order:
                viewer.add_marker(
                    pos=np.array([targets[i, 0], targets[i, 1], z]),
                    size=np.full(3, PARTICLE_SIZE),
                    rgba=np.array([*PARTICLE_RGB, alpha[i]]),
                    type=mujoco.mjtGeom.mjGEOM_SPHERE,
                )
        return super().render()
