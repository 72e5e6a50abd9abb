"""
The 3-D light-dark navigation domain of DualSMC (Wang et al., IJCAI 2020, Section 5.2), in a MuJoCo maze.

The paper's version runs in DeepMind Lab; this one builds the walled maze with gymnasium-robotics' MuJoCo maze machinery
(``Maze.make_maze``, the builder of PointMaze and AntMaze) and renders a first-person camera off-screen with EGL.
Call :func:`register` to register ``LightDark3D-v0`` with Gymnasium.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import contextlib
import functools
import io
import math
import tempfile
import xml.etree.ElementTree as ET
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

ENV_ID = "LightDark3D-v0"

# ---------------------------------------------------------------------------------------------------------- geometry
#: Cell codes of the map (gymnasium-robotics' convention: 1 wall, 0 free, "r" reset cell, "g" goal cell). "t" marks a
#: trap; ``Maze.make_maze`` ignores codes it does not know (no wall there), so traps are free cells to it.
_R, _G, _T = "r", "g", "t"
#: The maze, row 0 at the top (north, +y). Four start platforms in alcoves at the bottom, the goal cave in the centre
#: (open to the north and to the south), four traps between the platforms and the cave. Going straight up from any
#: platform is safe; the short dark routes to the cave are not, unless one knows which platform one started on.
MAZE_MAP: list[list[int | str]] = [
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1],
    [1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1],
    [1, 0, 0, 0, 1, 0, 1, 0, 0, 0, 1],
    [1, 0, 0, 0, 1, _G, 1, 0, 0, 0, 1],
    [1, 0, _T, 0, 0, 0, 0, 0, _T, 0, 1],
    [1, 0, 0, 0, _T, 0, _T, 0, 0, 0, 1],
    [1, _R, 1, _R, 1, 1, 1, _R, 1, _R, 1],
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
]
#: Side of a map cell in metres (``maze_size_scaling``) and wall height in cells (``maze_height``).
CELL_SIZE = 1.0
WALL_HEIGHT = 1.0
MAP_ROWS, MAP_COLS = len(MAZE_MAP), len(MAZE_MAP[0])
#: World extent of the map (gymnasium-robotics centres the maze on the origin): x ∈ [-5.5, 5.5], y ∈ [-4.5, 4.5].
HALF_WIDTH, HALF_HEIGHT = MAP_COLS * CELL_SIZE / 2, MAP_ROWS * CELL_SIZE / 2


def cell_center(row: int, col: int) -> np.ndarray:
    """World ``(x, y)`` of the centre of map cell ``(row, col)`` (``Maze.cell_rowcol_to_xy``)."""
    return np.array([(col + 0.5) * CELL_SIZE - HALF_WIDTH, HALF_HEIGHT - (row + 0.5) * CELL_SIZE])


def _cells(code: int | str) -> np.ndarray:
    return np.array([cell_center(i, j) for i, row in enumerate(MAZE_MAP) for j, c in enumerate(row) if c == code])


#: The robot is an axis-aligned square of this half side (m) for wall collisions (drawn as a disc of this radius).
ROBOT_HALF_SIZE = 0.2
#: Forward speed (m per step) and the largest heading change per step (rad; action ±1).
SPEED = 0.2
MAX_TURN = math.pi / 4
#: The upper part (y ≥ LIGHT_Y, the blue floor) is lit; the robot is in the dark below it.
LIGHT_Y = 0.5
#: Start platforms (centres, from the "r" cells, left to right); starts are uniform on a square of this half side.
PLATFORM_CENTERS = _cells(_R)
PLATFORM_HALF_SIZE = 0.25
#: The goal area: the robot's centre within this half side of the goal cave's centre (orange tile).
GOAL_CENTER = _cells(_G)[0]
GOAL_HALF_SIZE = 0.4
#: Traps: the robot's centre within this half side of a trap's centre (dark red tile with a red cross).
TRAP_CENTERS = _cells(_T)
TRAP_HALF_SIZE = 0.4
_TRAPS = tuple((float(x), float(y)) for x, y in TRAP_CENTERS)
GOAL_REWARD = 100.0
TRAP_REWARD = -100.0
#: Step limit of the registered environment. An informed route (straight up into the light, along the decals, down into
#: the cave) takes 45-56 steps (the paper's DualSMC: 67.5 on average); 200 leaves room to explore and get lost (the
#: paper's baselines average up to 98 steps) while keeping the paper's 2,000 training episodes under 400,000 steps.
MAX_EPISODE_STEPS = 200
#: Wall boxes ``(x_lo, x_hi, y_lo, y_hi)``, one per wall cell.
WALLS = np.array([[x - 0.5, x + 0.5, y - 0.5, y + 0.5] for x, y in _cells(1) / CELL_SIZE]) * CELL_SIZE
#: Range of the robot's centre: the inside of the outer walls, less the robot's half size.
POSITION_LOW = np.array([-HALF_WIDTH + CELL_SIZE + ROBOT_HALF_SIZE, -HALF_HEIGHT + CELL_SIZE + ROBOT_HALF_SIZE])
POSITION_HIGH = -POSITION_LOW
#: Names of the state components (``info["state"]``).
STATE_LABELS = ("x", "y", "cos_heading", "sin_heading", "speed")
_EPS = 1e-6
# A step moves the robot's square by at most SPEED + ROBOT_HALF_SIZE beyond its centre's cell: within the 3 x 3 cells.
assert SPEED + ROBOT_HALF_SIZE < CELL_SIZE / 2
_SQRT_HALF = math.sqrt(0.5)
_HIDDEN_GROUP = 5  # a geom group no view enables (first-person culling)

# ---------------------------------------------------------------------------------------------------------- rendering
IMAGE_SIZE = 64
CAMERA_HEIGHT = 0.4
CAMERA_FOVY = 90.0
#: Top-down view: pixels per map cell (352 x 288 for the 11 x 9 map).
TOP_DOWN_PIXELS_PER_CELL = 32
TOP_DOWN_WIDTH, TOP_DOWN_HEIGHT = MAP_COLS * TOP_DOWN_PIXELS_PER_CELL, MAP_ROWS * TOP_DOWN_PIXELS_PER_CELL
#: A far perspective camera (nearly orthographic: the floor fills the image, wall tops are 2.5 % larger).
TOP_DOWN_CAMERA_HEIGHT = 40.0
_TOP_DOWN_FOVY = math.degrees(2 * math.atan(HALF_HEIGHT / TOP_DOWN_CAMERA_HEIGHT))
#: Position decals on the top (north) wall, one per cell face: 4 x 4 binary codes with eight white squares each (the
#: same mean colour, so they only differ once the squares are resolved, i.e. up close), pairwise at least 6 squares
#: apart, also from each other's mirror images.
DECAL_CODES = (
    "0101101010100011",
    "1000111001010011",
    "1110000011100011",
    "1000001111100101",
    "0101100110011010",
    "1110101001100100",
    "0001101101110100",
    "0011111000010101",
    "1101001101101000",
)
DECAL_HALF_SIZE = 0.3
DECAL_Z = 0.45
_DECAL_TEXELS = 8  # texels per code square; the texture is a 6 x 6 grid (black border around the 4 x 4 code)
_TOP_ROW_FACE_Y = HALF_HEIGHT - CELL_SIZE  # the south faces of the top row of walls
DECAL_CENTERS = np.array(
    [cell_center(1, j) * [1, 0] + [0, _TOP_ROW_FACE_Y] for j in range(MAP_COLS) if MAZE_MAP[1][j] != 1 and MAZE_MAP[0][j] == 1]
)
assert len(DECAL_CENTERS) == len(DECAL_CODES)


def _decal_texture(code: str) -> np.ndarray:
    grid = np.zeros((6, 6), dtype=np.uint8)
    grid[1:5, 1:5] = np.array([int(c) for c in code], dtype=np.uint8).reshape(4, 4)
    img = np.where(np.kron(grid, np.ones((_DECAL_TEXELS, _DECAL_TEXELS), dtype=np.uint8))[..., None] > 0, 240, 15)
    return np.repeat(img, 3, axis=-1).astype(np.uint8)


def _f(values: Any) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(values))


def _tag(tag: str, **attrs: Any) -> str:
    """An XML element ``<tag .../>``; arrays and numbers are written as space-separated numbers."""
    text = " ".join(f'{k}="{v if isinstance(v, str) else _f(v)}"' for k, v in attrs.items())
    return f"<{tag} {text}/>"


def _agent_xml() -> str:
    """The world around the maze walls: floors, marks, decals, lights, cameras and the robot (``make_maze``'s agent)."""
    side = _DECAL_TEXELS * 6
    y_bottom, y_top = -HALF_HEIGHT, HALF_HEIGHT
    dark_half, lit_half = (LIGHT_Y - y_bottom) / 2, (y_top - LIGHT_Y) / 2
    floors = [
        _tag("geom", name=name, type="plane", pos=[0, yc, 0], size=[HALF_WIDTH, half, 0.25], material=name)
        for name, yc, half in (
            ("floor_dark", (y_bottom + LIGHT_Y) / 2, dark_half),
            ("floor_lit", (LIGHT_Y + y_top) / 2, lit_half),
        )
    ]
    marks = []
    for k, (x, y) in enumerate(PLATFORM_CENTERS):
        size = [PLATFORM_HALF_SIZE + 0.05, PLATFORM_HALF_SIZE + 0.05, 0.01]
        marks.append(_tag("geom", name=f"platform_{k}", type="box", pos=[x, y, 0.01], size=size, material="platform"))
    marks.append(
        _tag("geom", name="goal", type="box", pos=[*GOAL_CENTER, 0.01], size=[GOAL_HALF_SIZE] * 2 + [0.01], material="goal")
    )
    for k, (x, y) in enumerate(TRAP_CENTERS):
        marks.append(
            _tag("geom", name=f"trap_{k}", type="box", pos=[x, y, 0.01], size=[TRAP_HALF_SIZE] * 2 + [0.01], material="trap")
        )
        for a, angle in enumerate((45, -45)):
            size = [TRAP_HALF_SIZE * 1.25, 0.06, 0.012]
            marks.append(
                _tag(
                    "geom",
                    name=f"trap_{k}_cross_{a}",
                    type="box",
                    pos=[x, y, 0.012],
                    size=size,
                    euler=[0, 0, angle],
                    material="cross",
                )
            )
    decal_assets, decals = [], []
    for k, (x, y) in enumerate(DECAL_CENTERS):
        decal_assets.append(
            _tag("texture", name=f"decal_{k}", type="2d", builtin="flat", width=side, height=side, rgb1=[1, 1, 1])
        )
        decal_assets.append(_tag("material", name=f"decal_{k}", texture=f"decal_{k}", specular=0, shininess=0))
        size = [DECAL_HALF_SIZE, 0.004, DECAL_HALF_SIZE]
        decals.append(
            _tag("geom", name=f"decal_{k}", type="box", pos=[x, y - 0.004, DECAL_Z], size=size, material=f"decal_{k}")
        )
    # The robot's torch, on in the dark only: a spot light at the camera, pointing forward and down.
    torch = _tag(
        "light",
        name="torch",
        mode="fixed",
        pos=[0, 0, CAMERA_HEIGHT],
        dir=[1, 0, -0.8],
        directional="false",
        cutoff=75,
        exponent=1,
        diffuse=[0.9, 0.9, 0.85],
        attenuation=[1, 0, 0],
        castshadow="false",
        active="false",
    )
    nl = "\n    "
    return f"""<mujoco model="light_dark_3d">
  <compiler angle="degree"/>
  <option timestep="0.01" gravity="0 0 0"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{max(TOP_DOWN_WIDTH, IMAGE_SIZE)}" offheight="{max(TOP_DOWN_HEIGHT, IMAGE_SIZE)}"/>
    <map znear="0.005" zfar="10"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
  </visual>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <asset>
    <texture name="floor_dark" type="2d" builtin="checker" rgb1="0.62 0.62 0.6" rgb2="0.46 0.46 0.45" width="64" height="64"/>
    <texture name="floor_lit" type="2d" builtin="checker" rgb1="0.35 0.5 0.85" rgb2="0.25 0.4 0.7" width="64" height="64"/>
    <material name="floor_dark" texture="floor_dark" texrepeat="1 1" texuniform="true" specular="0"/>
    <material name="floor_lit" texture="floor_lit" texrepeat="1 1" texuniform="true" specular="0"/>
    <material name="wall" rgba="0.7 0.66 0.58 1" specular="0"/>
    <material name="cave_wall" rgba="0.95 0.6 0.25 1" specular="0"/>
    <material name="goal" rgba="1 0.5 0 1" specular="0"/>
    <material name="platform" rgba="0.8 0.8 0.85 1" specular="0"/>
    <material name="trap" rgba="0.3 0.05 0.05 1" specular="0"/>
    <material name="cross" rgba="0.95 0.1 0.1 1" specular="0"/>
    {nl.join(decal_assets)}
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 10" dir="0.3 0.2 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <camera name="top_down" pos="0 0 {TOP_DOWN_CAMERA_HEIGHT:g}" xyaxes="1 0 0 0 1 0" fovy="{_TOP_DOWN_FOVY:.6g}"/>
    {nl.join(floors)}
    {nl.join(marks)}
    {nl.join(decals)}
    <body name="robot">
      <joint name="robot_x" type="slide" axis="1 0 0"/>
      <joint name="robot_y" type="slide" axis="0 1 0"/>
      <joint name="robot_heading" type="hinge" axis="0 0 1"/>
      <geom name="robot_body" type="cylinder" size="{ROBOT_HALF_SIZE:g} 0.15" pos="0 0 0.15" group="3" rgba="0.1 0.3 0.95 1"/>
      <geom name="robot_nose" type="box" size="0.1 0.04 0.02" pos="0.1 0 0.32" group="3" rgba="1 1 1 1"/>
      <camera name="eye" pos="0 0 {CAMERA_HEIGHT:g}" xyaxes="0 -1 0 0 0 1" fovy="{CAMERA_FOVY:g}"/>
      {torch}
    </body>
  </worldbody>
</mujoco>
"""


@functools.lru_cache(maxsize=1)
def model_xml() -> str:
    """
    The MJCF of the domain: gymnasium-robotics' ``Maze.make_maze`` adds a box per wall cell of :data:`MAZE_MAP` to the
    agent's world (:func:`_agent_xml`); the walls then get this domain's materials and the maze's red target sphere is
    removed (the goal is the orange cave).
    """
    # gymnasium_robotics prints an unrelated notice (about its Adroit environments) on import: keep stderr clean.
    with contextlib.redirect_stderr(io.StringIO()):
        from gymnasium_robotics.envs.maze.maze_v4 import Maze

    with tempfile.TemporaryDirectory() as tmp:
        agent_path = os.path.join(tmp, "light_dark_agent.xml")
        with open(agent_path, "w") as f:
            f.write(_agent_xml())
        maze, maze_path = Maze.make_maze(agent_path, MAZE_MAP, CELL_SIZE, WALL_HEIGHT)
    try:
        tree = ET.parse(maze_path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(maze_path)  # make_maze leaves its output in the system's temporary folder
    # The maze's own bookkeeping must agree with this module's geometry.
    if not (
        np.allclose(np.array(maze.unique_reset_locations), PLATFORM_CENTERS)
        and np.allclose(np.array(maze.unique_goal_locations), GOAL_CENTER[None])
    ):
        raise RuntimeError("gymnasium-robotics' maze coordinates differ from this module's")
    worldbody = tree.find(".//worldbody")
    if worldbody is None:
        raise RuntimeError("Maze.make_maze returned a model without a worldbody")
    goal_cells = [(i, j) for i, row in enumerate(MAZE_MAP) for j, c in enumerate(row) if c == _G]
    cave = {(i + di, j + dj) for i, j in goal_cells for di in (-1, 0) for dj in (-1, 1)}  # the cave's side walls
    for geom in worldbody.findall("geom"):
        name = geom.get("name", "")
        if name.startswith("block_"):
            i, j = (int(v) for v in name.split("_")[1:])
            geom.set("material", "cave_wall" if (i, j) in cave else "wall")
            geom.attrib.pop("rgba", None)
            geom.set("contype", "0")
            geom.set("conaffinity", "0")
    for site in worldbody.findall("site"):
        if site.get("name") == "target":
            worldbody.remove(site)
    return ET.tostring(tree.getroot(), encoding="unicode")


def make_model() -> mujoco.MjModel:
    """Compile the domain's MuJoCo model and write the decal textures into it."""
    model = mujoco.MjModel.from_xml_string(model_xml())
    for k, code in enumerate(DECAL_CODES):
        tex = model.texture(f"decal_{k}")
        adr, size = int(model.tex_adr[tex.id]), int(model.tex_width[tex.id] * model.tex_height[tex.id] * 3)
        assert int(model.tex_nchannel[tex.id]) == 3
        model.tex_data[adr : adr + size] = _decal_texture(code).reshape(-1)
    return model


# ---------------------------------------------------------------------------------------------------------- dynamics
def _clamp_axis(p: np.ndarray, q: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, qlo: np.ndarray, qhi: np.ndarray):
    """Move ``p`` by ``d`` along one axis, stopping the robot's square against the first wall box on its way."""
    r = ROBOT_HALF_SIZE
    across = (q[:, None] + r > qlo + _EPS) & (q[:, None] - r < qhi - _EPS)  # walls the square overlaps on the other axis
    ahead = across & (lo >= p[:, None] + r - _EPS)
    behind = across & (hi <= p[:, None] - r + _EPS)
    upper = np.min(np.where(ahead, lo - r, np.inf), axis=1)
    lower = np.max(np.where(behind, hi + r, -np.inf), axis=1)
    return np.minimum(np.maximum(p + d, lower), upper)


def slide(positions: np.ndarray, displacements: np.ndarray) -> np.ndarray:
    """
    Move robots (axis-aligned squares of half side :data:`ROBOT_HALF_SIZE`) by ``displacements``, first along x, then
    along y, each stopped by the walls: a move into a wall slides along it. Vectorised over the leading dimensions.
    """
    positions = np.asarray(positions, dtype=np.float64)
    shape = positions.shape
    p = positions.reshape(-1, 2)
    d = np.broadcast_to(np.asarray(displacements, dtype=np.float64), shape).reshape(-1, 2)
    xlo, xhi, ylo, yhi = WALLS.T
    x = _clamp_axis(p[:, 0], p[:, 1], d[:, 0], xlo, xhi, ylo, yhi)
    y = _clamp_axis(p[:, 1], x, d[:, 1], ylo, yhi, xlo, xhi)
    return np.stack([x, y], axis=-1).reshape(shape)


def _neighbour_walls() -> dict[tuple[int, int], tuple[tuple[float, float, float, float], ...]]:
    """For each map cell, the wall boxes among its 3 x 3 neighbourhood: all a robot centred in the cell can touch in a step."""
    centres = (WALLS[:, [0, 2]] + WALLS[:, [1, 3]]) / 2
    out = {}
    for i in range(MAP_ROWS):
        for j in range(MAP_COLS):
            near = np.all(np.abs(centres - cell_center(i, j)) < 1.5 * CELL_SIZE, axis=1)
            out[(i, j)] = tuple(tuple(float(v) for v in wall) for wall in WALLS[near])
    return out


_NEIGHBOUR_WALLS = _neighbour_walls()


def _clamp_axis_one(p: float, q: float, d: float, walls: tuple[tuple[float, float, float, float], ...], axis: int) -> float:
    """Scalar :func:`_clamp_axis` over a few walls (the environment's own step)."""
    r, lower, upper = ROBOT_HALF_SIZE, -math.inf, math.inf
    for w in walls:
        lo, hi, qlo, qhi = (w[0], w[1], w[2], w[3]) if axis == 0 else (w[2], w[3], w[0], w[1])
        if q + r > qlo + _EPS and q - r < qhi - _EPS:
            if lo >= p + r - _EPS:
                upper = min(upper, lo - r)
            if hi <= p - r + _EPS:
                lower = max(lower, hi + r)
    return min(max(p + d, lower), upper)


def _move_one(x: float, y: float, c: float, s: float, action: float) -> tuple[float, float, float, float, float]:
    """Scalar :meth:`LightDark3DEnv.move` of one (valid) state, in plain Python for speed; same arithmetic."""
    turn = min(max(action, -1.0), 1.0) * MAX_TURN
    norm = max(math.hypot(c, s), 1e-12)
    c, s = c / norm, s / norm
    ct, st = math.cos(turn), math.sin(turn)
    c, s = c * ct - s * st, s * ct + c * st
    norm = math.hypot(c, s)
    c, s = c / norm, s / norm
    walls = _NEIGHBOUR_WALLS[(math.floor((HALF_HEIGHT - y) / CELL_SIZE), math.floor((x + HALF_WIDTH) / CELL_SIZE))]
    nx = _clamp_axis_one(x, y, SPEED * c, walls, 0)
    ny = _clamp_axis_one(y, nx, SPEED * s, walls, 1)
    speed = min(max(math.hypot(nx - x, ny - y), 0.0), SPEED)
    return nx, ny, c, s, speed


def overlaps_wall(positions: np.ndarray) -> np.ndarray:
    """Whether the robot's square at ``positions`` (..., 2) overlaps a wall (touching is allowed)."""
    p = np.asarray(positions, dtype=np.float64)[..., None, :]
    r = ROBOT_HALF_SIZE
    ox = (p[..., 0] + r > WALLS[:, 0] + _EPS) & (p[..., 0] - r < WALLS[:, 1] - _EPS)
    oy = (p[..., 1] + r > WALLS[:, 2] + _EPS) & (p[..., 1] - r < WALLS[:, 3] - _EPS)
    return np.any(ox & oy, axis=-1)


def is_lit(positions: np.ndarray) -> np.ndarray:
    """Whether positions (..., 2) lie in the lit upper part of the maze."""
    return np.asarray(positions)[..., 1] >= LIGHT_Y


def _box(low: Any, high: Any) -> spaces.Box:
    return spaces.Box(low=np.asarray(low, dtype=np.float32), high=np.asarray(high, dtype=np.float32), dtype=np.float32)


class LightDark3DEnv(gym.Env):
    """
    3-D light-dark navigation (DualSMC, Wang et al., IJCAI 2020, Section 5.2) in a walled MuJoCo maze, seen first-person.

    The maze (:data:`MAZE_MAP`, 1 m cells, 1 m high walls, x ∈ [-5.5, 5.5], y ∈ [-4.5, 4.5] with +y "up"/north) is
    built by gymnasium-robotics' ``Maze.make_maze``. The robot starts uniformly on one of four platforms at the bottom
    (in alcoves, centres ``(±2, -3)``, ``(±4, -3)``, each a 0.5 m square), facing north. The goal is the orange cave in
    the centre (``(0, 0)``, open to the north and the south); four traps marked with red crosses lie at ``(±3, -1)`` and
    ``(±1, -2)``. The upper part (``y ≥ 0.5``, blue floor) is lit; the lower part is dark. Decals with distinct binary
    codes hang on the top wall, one per cell (``y = 3.5``); their codes can only be read from about 1.5 m or closer.

    * **Action** ``a ∈ [-1, 1]`` (shape ``(1,)``, clipped): the heading turns by ``a · π/4``, then the robot moves
      forward by 0.2 m. The robot is a 0.4 m square for collisions (kinematic, against the wall cells of the map, not
      MuJoCo's contacts): a move into a wall is stopped at the wall and slides along it (x first, then y).
    * **State** ``s = (x, y, cos θ, sin θ, v)`` (float32), in ``info["state"]`` after ``reset`` and every ``step``:
      position (m), heading θ as a unit vector (no wrap-around for learned models), and the speed ``v`` (m per step)
      achieved by the last step (0 after ``reset``, 0.2 in free motion, less against a wall). ``(x, y, θ)`` is Markov;
      ``v`` is in the state because it is observed.
    * **Observation** ``Dict(image=Box(0, 255, (3, 64, 64), uint8), vector=Box([0, -1, -1], [0.2, 1, 1], float32))``:
      the first-person 64 x 64 RGB image, channel-first (what SB3's ``MultiInputPolicy`` / a CNN consumes without a
      transpose wrapper), and ``(v, cos θ, sin θ)``, exact. In the light the image shows the whole maze. In the dark
      (``y < 0.5``) the scene is lit only by dim ambient light and the robot's torch, every pixel farther than
      ``dark_depth`` (distance from the camera) is black, and Gaussian pixel noise of standard deviation
      ``dark_noise_std`` is added. With ``render_images=False`` the image is all zeros and nothing is rendered (for
      uses that discard it, e.g. ``FullyObserved``, at a fraction of the cost).
    * **Reward** after each move: +100 and ``terminated`` with ``info["is_success"] = True`` when the robot's centre is
      within 0.4 m (per axis) of the goal's centre; −100 and ``terminated`` when within 0.4 m of a trap's centre; else 0.
      The registered ``LightDark3D-v0`` truncates at 200 steps (``TimeLimit``).

    Attributes read by the algorithm: ``state_space`` (``x ∈ [-4.3, 4.3]``, ``y ∈ [-3.3, 3.3]``, ``cos θ, sin θ ∈
    [-1, 1]``, ``v ∈ [0, 0.2]``) and ``initial_state_space`` (a tuple of four boxes, one per platform: uniform over one
    of them, chosen with equal probability, is exactly the start distribution).

    :param dark_depth: how far (m) the camera sees in the dark
    :param dark_noise_std: standard deviation of the pixel noise in the dark (intensity units, 0-255)
    :param light_noise_std: standard deviation of the pixel noise in the light
    :param render_images: render the first-person image observation (else it is all zeros)
    :param render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` draws the top-down view)
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        dark_depth: float = 1.5,
        dark_noise_std: float = 20.0,
        light_noise_std: float = 0.0,
        render_images: bool = True,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if dark_depth <= 0:
            raise ValueError(f"dark_depth must be positive, got {dark_depth}")
        if dark_noise_std < 0 or light_noise_std < 0:
            raise ValueError("noise standard deviations must be non-negative")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Unsupported render_mode {render_mode!r}, expected one of {self.metadata['render_modes']}")
        self.dark_depth = float(dark_depth)
        self.dark_noise_std = float(dark_noise_std)
        self.light_noise_std = float(light_noise_std)
        self.render_images = bool(render_images)
        self.render_mode = render_mode

        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (3, IMAGE_SIZE, IMAGE_SIZE), dtype=np.uint8),
                "vector": _box([0.0, -1.0, -1.0], [SPEED, 1.0, 1.0]),
            }
        )
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(1,), dtype=np.float32)
        self.state_space = _box([*POSITION_LOW, -1.0, -1.0, 0.0], [*POSITION_HIGH, 1.0, 1.0, SPEED])
        h = PLATFORM_HALF_SIZE
        self.initial_state_space = tuple(
            _box([x - h, y - h, 0.0, 1.0, 0.0], [x + h, y + h, 0.0, 1.0, 0.0]) for x, y in PLATFORM_CENTERS
        )

        self.position: np.ndarray | None = None  # float64 (x, y)
        self.heading = np.array([0.0, 1.0])  # float64 unit vector (cos θ, sin θ)
        self.speed = 0.0
        self.platform = -1
        self._model = make_model()
        self._data = mujoco.MjData(self._model)
        self._eye_cam = self._fixed_camera("eye")
        self._top_cam = self._fixed_camera("top_down")
        self._eye_option = mujoco.MjvOption()  # geom groups 0-2: the robot's own geoms (group 3) are hidden
        self._top_option = mujoco.MjvOption()
        self._top_option.geomgroup[3] = 1
        self._sun, self._torch = self._model.light("sun").id, self._model.light("torch").id
        self._gl: Any = None
        self._mjr: mujoco.MjrContext | None = None
        self._eye_scene: mujoco.MjvScene | None = None
        self._top_scene: mujoco.MjvScene | None = None
        self._render_particles: np.ndarray | None = None
        self._render_weights: np.ndarray | None = None
        # Culling data of the static geoms (all but the planes and the robot's own): bounding spheres, groups.
        model = self._model
        static = (model.geom_bodyid == 0) & (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
        self._cull_ids = np.flatnonzero(static)
        mujoco.mj_kinematics(model, self._data)
        self._cull_center = self._data.geom_xpos[self._cull_ids, :2].copy()
        self._cull_z = self._data.geom_xpos[self._cull_ids, 2].copy()
        self._cull_radius = model.geom_rbound[self._cull_ids].copy()
        self._cull_groups = model.geom_group[self._cull_ids].copy()
        # Sky: a vertical gradient, light at the top.
        rows = np.linspace(0.0, 1.0, IMAGE_SIZE)[:, None, None]
        sky = (1 - rows) * np.array([140, 190, 240]) + rows * np.array([70, 110, 170])
        self._sky = np.broadcast_to(np.rint(sky), (IMAGE_SIZE, IMAGE_SIZE, 3)).astype(np.uint8)
        # Camera distance of each pixel's ray per unit of depth along the optical axis.
        t = math.tan(math.radians(CAMERA_FOVY) / 2)
        u = (2 * (np.arange(IMAGE_SIZE) + 0.5) / IMAGE_SIZE - 1) * t
        self._ray_scale = np.sqrt(1 + u[:, None] ** 2 + u[None, :] ** 2).astype(np.float32)
        extent = self._model.stat.extent
        self._znear, self._zfar = self._model.vis.map.znear * extent, self._model.vis.map.zfar * extent

    # ------------------------------------------------------------------ models (vectorised, noise-free)
    @staticmethod
    def move(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """
        Transition of a batch of states ``(..., 5)`` under actions ``(..., 1)`` (clipped to [-1, 1]): turn by
        ``a · π/4``, move 0.2 m forward, stopped by and sliding along the walls.

        :return: float64 array of next states ``(x, y, cos θ, sin θ, v)``
        """
        states = np.asarray(states, dtype=np.float64)
        turn = np.clip(np.asarray(actions, dtype=np.float64)[..., 0], -1.0, 1.0) * MAX_TURN
        c, s = states[..., 2], states[..., 3]
        norm = np.maximum(np.hypot(c, s), 1e-12)
        c, s = c / norm, s / norm
        ct, st = np.cos(turn), np.sin(turn)
        heading = np.stack([c * ct - s * st, s * ct + c * st], axis=-1)
        heading /= np.linalg.norm(heading, axis=-1, keepdims=True)
        old = states[..., :2]
        new = slide(old, SPEED * heading)
        speed = np.clip(np.linalg.norm(new - old, axis=-1), 0.0, SPEED)
        return np.concatenate([new, heading, speed[..., None]], axis=-1)

    @staticmethod
    def reward_and_done(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Reward and termination for arriving at positions ``(..., 2)`` (a state's first two components).

        :return: ``(reward, terminated)``: +100 in the goal area, −100 in a trap (both terminal), else 0
        """
        p = np.asarray(positions, dtype=np.float64)[..., :2]
        in_goal = np.all(np.abs(p - GOAL_CENTER) <= GOAL_HALF_SIZE, axis=-1)
        in_trap = np.any(np.all(np.abs(p[..., None, :] - TRAP_CENTERS) <= TRAP_HALF_SIZE, axis=-1), axis=-1)
        reward = np.where(in_goal, GOAL_REWARD, np.where(in_trap, TRAP_REWARD, 0.0))
        return reward, in_goal | in_trap

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> np.ndarray:
        """The current state ``(x, y, cos θ, sin θ, v)`` (float32 copy)."""
        if self.position is None:
            raise RuntimeError("Call reset() first")
        return np.array([*self.position, *self.heading, self.speed], dtype=np.float32)

    def _get_obs(self) -> dict[str, np.ndarray]:
        if self.render_images:
            image = self.observe_image(np.array([*self.position, *self.heading]))
        else:
            image = np.zeros(self.observation_space["image"].shape, dtype=np.uint8)
        vector = np.clip(np.array([self.speed, *self.heading], dtype=np.float32), [0.0, -1.0, -1.0], [SPEED, 1.0, 1.0])
        return {"image": image, "vector": vector.astype(np.float32)}

    def _get_info(self, is_success: bool = False, in_trap: bool = False) -> dict[str, Any]:
        return {
            "state": self.state,
            "is_success": is_success,
            "in_trap": in_trap,
            "lit": bool(is_lit(self.position)),
            "platform": self.platform,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """
        Start a new episode on a random platform.

        :param seed: seed of ``self.np_random`` (start position and pixel noise)
        :param options: optional ``{"platform": k}`` to start on platform ``k`` (0-3, left to right), or
            ``{"state": s}`` to start from ``s = (x, y)`` (facing north) or ``(x, y, cos θ, sin θ)`` (the heading is
            normalised); the position must not overlap a wall
        :return: ``(observation, info)``
        """
        super().reset(seed=seed)
        options = options or {}
        self.heading = np.array([0.0, 1.0])
        self.speed = 0.0
        if options.get("state") is not None:
            state = np.asarray(options["state"], dtype=np.float64).reshape(-1)
            if state.shape not in ((2,), (4,)) or not np.all(np.isfinite(state)):
                raise ValueError(f"options['state'] must be a finite (x, y) or (x, y, cos θ, sin θ), got {options['state']}")
            if overlaps_wall(state[:2]) or np.any(state[:2] < POSITION_LOW) or np.any(state[:2] > POSITION_HIGH):
                raise ValueError(f"options['state'] position {tuple(state[:2])} overlaps a wall")
            if state.shape == (4,):
                norm = float(np.hypot(state[2], state[3]))
                if norm < 1e-9:
                    raise ValueError("options['state'] heading must be a non-zero vector")
                self.heading = state[2:] / norm
            self.position = state[:2].copy()
            self.platform = -1
        else:
            k = options.get("platform")
            k = int(self.np_random.integers(len(PLATFORM_CENTERS))) if k is None else int(k)
            if not 0 <= k < len(PLATFORM_CENTERS):
                raise ValueError(f"options['platform'] must be in [0, {len(PLATFORM_CENTERS)}), got {k}")
            box = self.initial_state_space[k]
            self.position = self.np_random.uniform(box.low[:2].astype(np.float64), box.high[:2].astype(np.float64))
            self.platform = k
        return self._get_obs(), self._get_info()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """
        Turn by ``action · π/4`` and move forward.

        :return: ``(observation, reward, terminated, truncated, info)``; ``truncated`` is always ``False`` here (the
            registered environment's ``TimeLimit`` truncates after 200 steps)
        """
        if self.position is None:
            raise RuntimeError("Call reset() before step()")
        a = float(np.asarray(action, dtype=np.float64).reshape(1)[0])
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {action}")
        x, y, c, s, self.speed = _move_one(float(self.position[0]), float(self.position[1]), *map(float, self.heading), a)
        self.position, self.heading = np.array([x, y]), np.array([c, s])
        in_goal = abs(x - GOAL_CENTER[0]) <= GOAL_HALF_SIZE and abs(y - GOAL_CENTER[1]) <= GOAL_HALF_SIZE
        in_trap = not in_goal and any(abs(x - tx) <= TRAP_HALF_SIZE and abs(y - ty) <= TRAP_HALF_SIZE for tx, ty in _TRAPS)
        reward = GOAL_REWARD if in_goal else TRAP_REWARD if in_trap else 0.0
        return self._get_obs(), reward, in_goal or in_trap, False, self._get_info(in_goal, in_trap)

    # ------------------------------------------------------------------ rendering
    def _fixed_camera(self, name: str) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        cam.fixedcamid = self._model.camera(name).id
        return cam

    def _ensure_context(self) -> None:
        if self._mjr is None:
            self._gl = _gl_context_class()(self._model.vis.global_.offwidth, self._model.vis.global_.offheight)
            self._gl.make_current()
            self._mjr = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
            self._mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
            self._eye_scene = mujoco.MjvScene(self._model, maxgeom=500)
            self._top_scene = mujoco.MjvScene(self._model, maxgeom=5000)
            self._eye_rect = mujoco.MjrRect(0, 0, IMAGE_SIZE, IMAGE_SIZE)
            self._top_rect = mujoco.MjrRect(0, 0, TOP_DOWN_WIDTH, TOP_DOWN_HEIGHT)
            self._eye_rgb = np.empty((IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
            self._eye_depth = np.empty((IMAGE_SIZE, IMAGE_SIZE), dtype=np.float32)
        else:
            self._gl.make_current()

    def _set_pose(self, position: np.ndarray, heading: np.ndarray) -> None:
        self._data.qpos[:] = (position[0], position[1], math.atan2(heading[1], heading[0]))
        mujoco.mj_kinematics(self._model, self._data)
        mujoco.mj_camlight(self._model, self._data)

    def _set_lighting(self, lit: bool) -> None:
        vis = self._model.vis.headlight
        if lit:
            vis.ambient[:], vis.diffuse[:] = 0.35, 0.45
        else:  # no sun: dim ambient light and the robot's torch
            vis.ambient[:], vis.diffuse[:] = 0.2, 0.15
        self._model.light_active[self._sun] = lit
        self._model.light_active[self._torch] = not lit

    def _cull(self, position: np.ndarray, heading: np.ndarray, lit: bool) -> None:
        """
        Hide (move to a disabled geom group) the static geoms that cannot show in the first-person image: outside the
        camera's 90° horizontal field of view and, in the dark, farther than ``dark_depth`` (their pixels would be
        black anyway). Exact, since hidden geoms cover no pixel; it saves most of the software renderer's per-geom cost.
        """
        rel = self._cull_center - position
        a = rel @ heading  # along the optical axis
        b = rel @ np.array([-heading[1], heading[0]])  # to the left
        rho = self._cull_radius
        visible = ((a - b) * _SQRT_HALF >= -rho) & ((a + b) * _SQRT_HALF >= -rho)
        if not lit:
            dz = self._cull_z - CAMERA_HEIGHT
            visible &= np.sqrt(a * a + b * b + dz * dz) - rho <= self.dark_depth
        self._model.geom_group[self._cull_ids] = np.where(visible, self._cull_groups, _HIDDEN_GROUP)

    def _uncull(self) -> None:
        self._model.geom_group[self._cull_ids] = self._cull_groups

    def first_person(self, state: np.ndarray, lit: bool | None = None) -> np.ndarray:
        """
        Noise-free first-person view from a state: in the dark, everything farther than ``dark_depth`` (distance from
        the camera) is black; in the light, the sky is a blue gradient.

        :param state: ``(x, y)`` (facing north) or ``(x, y, cos θ, sin θ, ...)``
        :param lit: lighting; by default that of the state's position
        :return: uint8 image ``(64, 64, 3)``, row 0 at the top
        """
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        position = state[:2]
        heading = state[2:4] / max(float(np.hypot(state[2], state[3])), 1e-12) if state.size >= 4 else np.array([0.0, 1.0])
        lit = bool(is_lit(position)) if lit is None else bool(lit)
        self._ensure_context()
        assert self._eye_scene is not None and self._mjr is not None
        self._set_pose(position, heading)
        self._set_lighting(lit)
        self._cull(position, heading, lit)
        mujoco.mjv_updateScene(
            self._model, self._data, self._eye_option, None, self._eye_cam, mujoco.mjtCatBit.mjCAT_ALL, self._eye_scene
        )
        self._uncull()
        mujoco.mjr_render(self._eye_rect, self._eye_scene, self._mjr)
        mujoco.mjr_readPixels(self._eye_rgb, self._eye_depth, self._eye_rect, self._mjr)
        rgb, buf = self._eye_rgb[::-1].copy(), self._eye_depth[::-1]
        if lit:
            sky = buf <= 0.0  # reversed-Z: the cleared depth (far plane) where no geom was drawn
            rgb[sky] = self._sky[sky]
        else:
            # Reversed-Z depth buffer -> distance along the optical axis -> distance from the camera.
            n, f = self._znear, self._zfar
            far = (f * n) / ((f - n) * buf + n) * self._ray_scale > self.dark_depth
            rgb[far] = 0
        return rgb

    def observe_image(self, state: np.ndarray, lit: bool | None = None, noise: bool = True) -> np.ndarray:
        """
        The image observation from a state: :meth:`first_person` plus Gaussian pixel noise (``dark_noise_std`` in the
        dark, ``light_noise_std`` in the light; drawn from ``self.np_random`` when ``noise``).

        :param state: as for :meth:`first_person`
        :param lit: lighting; by default that of the state's position
        :return: uint8 array ``(3, 64, 64)``
        """
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        lit = bool(is_lit(state[:2])) if lit is None else bool(lit)
        rgb = self.first_person(state, lit)
        std = self.light_noise_std if lit else self.dark_noise_std
        if noise and std > 0:
            noisy = self.np_random.standard_normal(size=rgb.shape, dtype=np.float32)
            noisy *= std
            noisy += rgb
            noisy += 0.5  # round to nearest on the cast below
            np.clip(noisy, 0.0, 255.0, out=noisy)
            rgb = noisy.astype(np.uint8)
        return np.ascontiguousarray(rgb.transpose(2, 0, 1))

    def set_render_particles(self, particles: np.ndarray | None, weights: np.ndarray | None = None) -> None:
        """
        Set the belief particles drawn (as purple discs) by the following top-down renders.

        :param particles: array ``(K, d)``, ``d ≥ 2``, whose first two columns are positions, or ``None`` for none
        :param weights: optional non-negative weights ``(K,)``; heavier particles are drawn more opaque
        """
        if particles is None:
            self._render_particles, self._render_weights = None, None
            return
        particles = np.asarray(particles, dtype=np.float64)
        if particles.ndim != 2 or particles.shape[1] < 2:
            raise ValueError(f"particles must have shape (K, d) with d >= 2, got {particles.shape}")
        if weights is not None:
            weights = np.asarray(weights, dtype=np.float64).reshape(-1)
            if weights.shape != (particles.shape[0],):
                raise ValueError(f"weights must have shape ({particles.shape[0]},), got {weights.shape}")
        self._render_particles, self._render_weights = particles[:, :2].copy(), weights

    def _add_particles(self, scene: mujoco.MjvScene) -> None:
        particles = self._render_particles
        if particles is None or len(particles) == 0:
            return
        if self._render_weights is not None and np.max(self._render_weights) > 0:
            w = np.clip(self._render_weights, 0.0, None) / np.max(self._render_weights)
            order = np.argsort(w)  # heavy particles on top
            particles, alpha = particles[order], 0.25 + 0.75 * w[order]
        else:
            alpha = np.full(len(particles), 0.7)
        n = min(len(particles), scene.maxgeom - scene.ngeom)
        eye = np.eye(3).reshape(-1)
        for k in range(n):
            pos = np.array([particles[k, 0], particles[k, 1], 0.03 + 0.2 * k / max(n, 1)])
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom],
                mujoco.mjtGeom.mjGEOM_CYLINDER,
                np.array([0.09, 0.005, 0.0]),
                pos,
                eye,
                np.array([0.6, 0.15, 0.8, alpha[k]], dtype=np.float32),
            )
            scene.ngeom += 1

    def render(self) -> np.ndarray | None:
        """
        Top-down view of the maze in full light: the robot (blue disc with a white nose), the goal (orange), the traps
        (red crosses), the decals (top wall) and the particles set by :meth:`set_render_particles` (purple discs).

        :return: uint8 RGB image ``(288, 352, 3)`` (north up), or ``None`` when ``render_mode`` is ``None``
        """
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; create the env with render_mode='rgb_array'")
            return None
        self._ensure_context()
        assert self._top_scene is not None and self._mjr is not None
        if self.position is None:
            self._set_pose(PLATFORM_CENTERS[0], np.array([0.0, 1.0]))
        else:
            self._set_pose(self.position, self.heading)
        self._set_lighting(True)
        mujoco.mjv_updateScene(
            self._model, self._data, self._top_option, None, self._top_cam, mujoco.mjtCatBit.mjCAT_ALL, self._top_scene
        )
        self._add_particles(self._top_scene)
        mujoco.mjr_render(self._top_rect, self._top_scene, self._mjr)
        img = np.empty((TOP_DOWN_HEIGHT, TOP_DOWN_WIDTH, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(img, None, self._top_rect, self._mjr)
        return img[::-1].copy()

    def close(self) -> None:
        """Free the rendering contexts."""
        if self._mjr is not None:
            with contextlib.suppress(Exception):
                self._gl.make_current()
                self._mjr.free()
            self._mjr = None
        if self._gl is not None:
            with contextlib.suppress(Exception):
                self._gl.free()
            self._gl = None
        super().close()

    def __del__(self) -> None:
        try:  # noqa: SIM105  (at interpreter exit module globals, contextlib among them, may already be None)
            self.close()
        except Exception:
            pass


def _gl_context_class() -> type:
    """
    The OpenGL context class named by ``MUJOCO_GL`` now (``egl``, ``osmesa``, else MuJoCo's default), as Gymnasium's
    MuJoCo renderer chooses it. ``mujoco.GLContext`` is bound when ``mujoco`` is imported, so a program that imported
    ``mujoco`` before this module set ``MUJOCO_GL=egl`` would get GLFW (which needs a display) from it.
    """
    backend = os.environ.get("MUJOCO_GL", "").lower()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco import GLContext
    return GLContext


def register() -> None:
    """Register ``LightDark3D-v0`` with Gymnasium (once)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="dualsmc_envs.light_dark:LightDark3DEnv", max_episode_steps=MAX_EPISODE_STEPS)


# `import dualsmc_envs` registers the env (lazily, by entry point); so does importing this module.
register()
