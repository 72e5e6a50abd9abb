"""The floor positioning domain of DualSMC (Wang et al., IJCAI 2020, Section 5.1)."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

# Geometry of the building (all lengths in building units).
WIDTH = 2.0
HEIGHT = 1.0
MIDDLE_WALL_Y = 0.5
STEP_SIZE = 0.05
#: Vertical wall stubs ``(x, y_lo, y_hi)``; a stub occupies the open y interval ``(y_lo, y_hi)``.
STUBS = np.array(
    [
        [0.4, 0.4, 0.5],  # lower floor, top
        [0.4, 0.0, 0.1],  # lower floor, bottom
        [1.2, 0.5, 0.6],  # upper floor, bottom
        [1.2, 0.9, 1.0],  # upper floor, top
    ],
    dtype=np.float64,
)
# States are float32: compare them against the float32-rounded geometry so that boundaries such as y = 0.4 and
# y = 0.9 (not exactly representable) behave identically on both floors.
_STUBS32 = STUBS.astype(np.float32).astype(np.float64)
#: Dashed lines bounding the stubs; between them lie the ambiguous bands.
DASHED_LINES_Y = (0.1, 0.4, 0.6, 0.9)
#: Ambiguous bands ``(y_lo, y_hi)`` (closed), one per floor: observations there do not reveal the floor.
AMBIGUOUS_BANDS = ((0.1, 0.4), (0.6, 0.9))
#: Target centres indexed by floor (0 lower, 1 upper).
TRUE_TARGETS = np.array([[2.0, 0.25], [0.0, 0.75]], dtype=np.float64)
FALSE_TARGETS = np.array([[0.0, 0.25], [2.0, 0.75]], dtype=np.float64)
TARGET_RADIUS = float(np.sqrt(0.005))
TARGET_REWARD = 100.0
FALSE_TARGET_REWARD = -100.0
MAX_EPISODE_STEPS = 200


def _floor_of(y: np.ndarray) -> np.ndarray:
    """Floor index (0 lower, 1 upper) of the y coordinates ``y``."""
    return (np.asarray(y) > MIDDLE_WALL_Y).astype(np.int64)


def _box(low: list[float], high: list[float]) -> spaces.Box:
    """A float32 box with the given bounds."""
    return spaces.Box(low=np.array(low, dtype=np.float32), high=np.array(high, dtype=np.float32), dtype=np.float32)


class FloorPositioningEnv(gym.Env):
    """
    Floor positioning (DualSMC, Wang et al., IJCAI 2020, Section 5.1).

    A robot lives in a two-storey building, ``x ∈ [0, 2]``, ``y ∈ [0, 1]``. A full-width wall at ``y = 0.5``
    separates the lower floor (``y < 0.5``) from the upper floor (``y > 0.5``); the robot never changes floor.
    Four short vertical wall stubs ``(x, y_lo, y_hi)`` are attached to the walls: on the lower floor at
    ``x = 0.4`` over ``(0.4, 0.5)`` and ``(0.0, 0.1)``, on the upper floor at ``x = 1.2`` over ``(0.5, 0.6)`` and
    ``(0.9, 1.0)``. In the middle band of each floor (``y ∈ [0.1, 0.4]`` resp. ``[0.6, 0.9]``) no stub is visible
    and the two floors produce identical observations; near the walls the stubs reveal the floor.

    * **State** ``s = (x, y)`` (float32), hidden. ``info["state"]`` holds a copy of it after ``reset`` and every
      ``step``; ``info["floor"]`` is the floor (0 lower, 1 upper) and ``info["is_success"]`` is ``True`` exactly
      at the step the true target is reached.
    * **Action** ``a ∈ [-1, 1]²`` (clipped), moving the robot by ``0.05 · a``. A move is refused (the state stays
      the same) when the new position leaves the building or the robot's floor (reaching or crossing
      ``y = 0.5``), or when it touches or crosses a stub's x while the old or the new y lies inside that stub's
      (open) y range.
    * **Observation** ``o = (d_left, d_right, d_down, d_up)``: distances to the nearest wall in each direction
      (outer walls, the middle wall and, for the horizontal rays, the stubs whose open y range contains the
      robot's y), plus ``N(0, obs_noise_std²)`` noise per component (float32). E.g. the robot at ``(0.95, 0.3)``
      observes ``(0.95, 1.05, 0.3, 0.2)`` without noise. The noiseless distances lie in ``[0, 2]``; the
      observation space is ``Box(-m, 2 + m)`` with margin ``m = max(0.1, 10 · obs_noise_std)`` and noisy
      observations are clipped to it (a > 10σ event, so in practice never).
    * **Start**: ``x ~ U[0.8, 1.2]``, ``y ~ U[0.1, 0.4]``, plus 0.5 on y with probability 1/2 (always in an
      ambiguous band, so the floor is initially unknown).
    * **Reward**: after each (possibly refused) move, +100 and ``terminated`` when within ``sqrt(0.005)`` of the
      true target of the robot's floor (lower ``(2, 0.25)``, upper ``(0, 0.75)``), else −100 (not terminal)
      when within that radius of the false target (lower ``(0, 0.25)``, upper ``(2, 0.75)``), else 0. The
      registered ``FloorPositioning-v0`` truncates episodes at 200 steps (``TimeLimit``).

    Attributes read by the algorithm (e.g. through ``VecEnv.get_attr``):

    * ``state_space``: ``Box([0, 0], [2, 1], float32)``, the space of true states.
    * ``initial_state_space``: ``(Box([0.8, 0.1], [1.2, 0.4]), Box([0.8, 0.6], [1.2, 0.9]))``, a tuple of boxes
      meaning "uniform over one of these boxes, chosen with equal probability": exactly the start distribution.

    The vectorised, noise-free models :meth:`observe`, :meth:`move` and :meth:`reward_and_done` work on batches
    of states and are what ``step`` uses.

    :param obs_noise_std: standard deviation of the Gaussian observation noise (0 for noiseless observations)
    :param render_mode: ``None`` or ``"rgb_array"``
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    #: pixels per building unit of the rendered image (400 x 200 pixels, y axis up)
    render_scale: int = 200

    def __init__(self, obs_noise_std: float = 0.01, render_mode: str | None = None) -> None:
        super().__init__()
        if obs_noise_std < 0:
            raise ValueError(f"obs_noise_std must be non-negative, got {obs_noise_std}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Unsupported render_mode {render_mode!r}, expected one of {self.metadata['render_modes']}")
        self.obs_noise_std = float(obs_noise_std)
        self.render_mode = render_mode

        margin = max(0.1, 10.0 * self.obs_noise_std)
        self.observation_space = spaces.Box(low=-margin, high=WIDTH + margin, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self.state_space = _box([0.0, 0.0], [WIDTH, HEIGHT])
        self.initial_state_space = (_box([0.8, 0.1], [1.2, 0.4]), _box([0.8, 0.6], [1.2, 0.9]))

        self.state: np.ndarray | None = None
        self.floor: int = 0
        self._render_particles: np.ndarray | None = None
        self._render_weights: np.ndarray | None = None
        self._background: np.ndarray | None = None

    # ------------------------------------------------------------------ models (vectorised, noise-free)
    @staticmethod
    def observe(states: np.ndarray) -> np.ndarray:
        """
        Noise-free observations ``(d_left, d_right, d_down, d_up)`` of a batch of states.

        :param states: array of shape ``(..., 2)`` of positions ``(x, y)``
        :return: float32 array of shape ``(..., 4)``
        """
        states = np.asarray(states, dtype=np.float32).astype(np.float64)
        x, y = states[..., 0], states[..., 1]
        upper = y > MIDDLE_WALL_Y
        left_wall = np.zeros_like(x)
        right_wall = np.full_like(x, WIDTH)
        for sx, lo, hi in _STUBS32:
            in_range = (y > lo) & (y < hi)
            left_wall = np.where(in_range & (sx <= x), np.maximum(left_wall, sx), left_wall)
            right_wall = np.where(in_range & (sx >= x), np.minimum(right_wall, sx), right_wall)
        down_wall = np.where(upper, MIDDLE_WALL_Y, 0.0)
        up_wall = np.where(upper, HEIGHT, MIDDLE_WALL_Y)
        obs = np.stack([x - left_wall, right_wall - x, y - down_wall, up_wall - y], axis=-1)
        return obs.astype(np.float32)

    @staticmethod
    def move(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """
        Deterministic transition of a batch of states: move by ``0.05 · clip(a, -1, 1)`` unless refused.

        :param states: array of shape ``(..., 2)``
        :param actions: array broadcastable to ``states``
        :return: float32 array of next states, same shape as ``states``
        """
        old = np.asarray(states, dtype=np.float32).astype(np.float64)
        actions = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        # Candidate rounded to float32 (the state dtype) before checking, so the stored state is the checked one.
        new = (old + STEP_SIZE * actions).astype(np.float32).astype(np.float64)
        old, new = np.broadcast_arrays(old, new)
        ox, oy, nx, ny = old[..., 0], old[..., 1], new[..., 0], new[..., 1]
        upper = oy > MIDDLE_WALL_Y
        y_lo = np.where(upper, MIDDLE_WALL_Y, 0.0)
        y_hi = np.where(upper, HEIGHT, MIDDLE_WALL_Y)
        # Outer walls may be touched (the targets lie against them); the middle wall may not.
        valid = (nx >= 0.0) & (nx <= WIDTH)
        valid &= np.where(upper, (ny > y_lo) & (ny <= y_hi), (ny >= y_lo) & (ny < y_hi))
        for sx, lo, hi in _STUBS32:
            crosses_x = (ox - sx) * (nx - sx) <= 0.0
            in_range = ((oy > lo) & (oy < hi)) | ((ny > lo) & (ny < hi))
            valid &= ~(crosses_x & in_range)
        return np.where(valid[..., None], new, old).astype(np.float32)

    @staticmethod
    def reward_and_done(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Reward and termination for arriving at (a batch of) states.

        :param states: array of shape ``(..., 2)``
        :return: ``(reward, terminated)``: float64 and bool arrays of shape ``states.shape[:-1]``; +100 and
            terminated within the true target of the state's floor, −100 (not terminated) within the false one
        """
        states = np.asarray(states, dtype=np.float64)
        floor = _floor_of(states[..., 1])
        d_true = np.linalg.norm(states - TRUE_TARGETS[floor], axis=-1)
        d_false = np.linalg.norm(states - FALSE_TARGETS[floor], axis=-1)
        at_true = d_true <= TARGET_RADIUS
        at_false = (d_false <= TARGET_RADIUS) & ~at_true
        reward = np.where(at_true, TARGET_REWARD, np.where(at_false, FALSE_TARGET_REWARD, 0.0))
        return reward, at_true

    # ------------------------------------------------------------------ gym API
    def _get_obs(self) -> np.ndarray:
        assert self.state is not None
        obs = self.observe(self.state)
        if self.obs_noise_std > 0:
            obs = obs + self.np_random.normal(0.0, self.obs_noise_std, size=4)
        return np.clip(obs, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def _get_info(self, is_success: bool = False) -> dict[str, Any]:
        assert self.state is not None
        return {"state": self.state.copy(), "floor": self.floor, "is_success": is_success}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """
        Start a new episode.

        :param seed: seed of ``self.np_random``
        :param options: optional ``{"state": (x, y)}`` to start from a given position inside the building
            (not on the middle wall) instead of sampling the start distribution
        :return: ``(observation, info)``
        """
        super().reset(seed=seed)
        if options is not None and options.get("state") is not None:
            state = np.asarray(options["state"], dtype=np.float32).reshape(-1)
            if state.shape != (2,) or not np.all(np.isfinite(state)):
                raise ValueError(f"options['state'] must be a finite (x, y) pair, got {options['state']}")
            x, y = float(state[0]), float(state[1])
            if not (0.0 <= x <= WIDTH and 0.0 <= y <= HEIGHT) or y == MIDDLE_WALL_Y:
                raise ValueError(f"options['state'] = {(x, y)} is not inside the building (or lies on the middle wall)")
        else:
            box = self.initial_state_space[int(self.np_random.integers(2))]
            state = self.np_random.uniform(box.low, box.high).astype(np.float32)
        self.state = state
        self.floor = int(_floor_of(state[1]))
        return self._get_obs(), self._get_info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        Move the robot.

        :param action: array of shape ``(2,)`` in ``[-1, 1]`` (clipped)
        :return: ``(observation, reward, terminated, truncated, info)``; ``truncated`` is always ``False`` here,
            the ``TimeLimit`` of the registered environment truncates after 200 steps
        """
        if self.state is None:
            raise RuntimeError("Call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(2)
        self.state = self.move(self.state, action)
        reward, terminated = self.reward_and_done(self.state)
        success = bool(terminated)
        return self._get_obs(), float(reward), success, False, self._get_info(is_success=success)

    # ------------------------------------------------------------------ rendering
    def set_render_particles(self, particles: np.ndarray | None, weights: np.ndarray | None = None) -> None:
        """
        Set the belief particles drawn (as small dots) by the following renders.

        :param particles: array of shape ``(K, 2)`` of positions, or ``None`` to draw none
        :param weights: optional non-negative weights of shape ``(K,)``; heavier particles are drawn more opaque
        """
        if particles is None:
            self._render_particles, self._render_weights = None, None
            return
        particles = np.asarray(particles, dtype=np.float64)
        if particles.ndim != 2 or particles.shape[1] != 2:
            raise ValueError(f"particles must have shape (K, 2), got {particles.shape}")
        if weights is not None:
            weights = np.asarray(weights, dtype=np.float64).reshape(-1)
            if weights.shape != (particles.shape[0],):
                raise ValueError(f"weights must have shape ({particles.shape[0]},), got {weights.shape}")
        self._render_particles, self._render_weights = particles.copy(), weights

    def _to_pixels(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices of building positions (clipped to the image)."""
        s = self.render_scale
        cols = np.clip(np.floor(points[..., 0] * s), 0, int(WIDTH * s) - 1).astype(np.int64)
        rows = np.clip(np.floor((HEIGHT - points[..., 1]) * s), 0, int(HEIGHT * s) - 1).astype(np.int64)
        return rows, cols

    def _make_background(self) -> np.ndarray:
        s = self.render_scale
        h, w = int(HEIGHT * s), int(WIDTH * s)
        img = np.full((h, w, 3), 255, dtype=np.uint8)
        xs = (np.arange(w) + 0.5) / s
        ys = HEIGHT - (np.arange(h) + 0.5) / s
        grid_x, grid_y = np.meshgrid(xs, ys)
        for lo, hi in AMBIGUOUS_BANDS:
            img[(grid_y >= lo) & (grid_y <= hi)] = (215, 215, 215)
        dash = (np.arange(w) // 8) % 2 == 0
        for yl in DASHED_LINES_Y:
            row = int(np.argmin(np.abs(ys - yl)))
            img[row, dash] = (140, 140, 140)
        for targets, color in ((TRUE_TARGETS, (40, 170, 60)), (FALSE_TARGETS, (220, 50, 50))):
            for cx, cy in targets:
                img[(grid_x - cx) ** 2 + (grid_y - cy) ** 2 <= TARGET_RADIUS**2] = color
        t = 1.5 / s  # wall half-thickness
        walls = (grid_x <= 2 * t) | (grid_x >= WIDTH - 2 * t) | (grid_y <= 2 * t) | (grid_y >= HEIGHT - 2 * t)
        walls |= np.abs(grid_y - MIDDLE_WALL_Y) <= t
        for sx, lo, hi in STUBS:
            walls |= (np.abs(grid_x - sx) <= t) & (grid_y >= lo) & (grid_y <= hi)
        img[walls] = (0, 0, 0)
        return img

    @staticmethod
    def _disc_offsets(radius: int) -> tuple[np.ndarray, np.ndarray]:
        d = np.arange(-radius, radius + 1)
        dr, dc = np.meshgrid(d, d, indexing="ij")
        inside = dr**2 + dc**2 <= radius**2 + radius
        return dr[inside], dc[inside]

    def _stamp(self, img: np.ndarray, points: np.ndarray, radius: int, color: tuple[int, int, int], alpha: np.ndarray) -> None:
        """Alpha-blend discs of ``radius`` pixels centred at ``points`` (K, 2) into ``img`` in place."""
        rows, cols = self._to_pixels(points)
        dr, dc = self._disc_offsets(radius)
        rr = (rows[:, None] + dr[None, :]).ravel()
        cc = (cols[:, None] + dc[None, :]).ravel()
        aa = np.repeat(alpha, dr.size)
        keep = (rr >= 0) & (rr < img.shape[0]) & (cc >= 0) & (cc < img.shape[1])
        rr, cc, aa = rr[keep], cc[keep], aa[keep, None]
        blended = img[rr, cc].astype(np.float64) * (1.0 - aa) + np.asarray(color, dtype=np.float64) * aa
        img[rr, cc] = np.clip(np.rint(blended), 0, 255).astype(np.uint8)

    def render(self) -> np.ndarray:
        """
        Draw the building, the targets (true green, false red), the particles set by :meth:`set_render_particles`
        (purple dots) and the robot (blue dot).

        :return: uint8 RGB image of shape ``(200, 400, 3)`` (y axis up)
        """
        if self._background is None:
            self._background = self._make_background()
        img = self._background.copy()
        if self._render_particles is not None and len(self._render_particles) > 0:
            particles = self._render_particles
            if self._render_weights is not None and np.max(self._render_weights) > 0:
                w = np.clip(self._render_weights, 0.0, None) / np.max(self._render_weights)
                order = np.argsort(w)  # heavy particles on top
                particles, alpha = particles[order], 0.2 + 0.8 * w[order]
            else:
                alpha = np.full(len(particles), 0.7)
            self._stamp(img, particles, 2, (150, 40, 200), alpha)
        if self.state is not None:
            self._stamp(img, self.state[None].astype(np.float64), 5, (30, 80, 230), np.ones(1))
        return img
