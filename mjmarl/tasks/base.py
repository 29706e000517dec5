"""The seam between a task and the engine, and helpers shared by tasks.

A task is written once, as pure functions over the arrays of **one**
environment; the engine ``vmap``s them over the batch and both physics
backends call them unchanged:

- ``init(key) -> (task_state, qpos, mocap_pos)``: a new episode.
- ``act(task_state, action) -> ctrl``: actions (N, A) to actuator controls.
  Unlike the others it must also run under NumPy, batched: the CPU engine
  calls it on the host with NumPy arrays of shape (B, N, A) and the (B, ...)
  task state (a jitted call cost more than the few array ops it runs, see
  :func:`mjmarl.util.arrays.array_namespace`), and the MJX backend traces it per env.
- ``update(task_state, action, phys) -> Update``: events, rewards and
  termination after the physics substeps, and where mocap bodies go next.
- ``observe(task_state, phys) -> (obs (N, D), global_state (S,))``.

``phys`` is a :class:`Phys`, the backend-neutral view of the physics state
(float32 ``qpos``/``qvel``, and the readings of the sensors the task declares:
``lidar``, a :class:`~mjmarl.sensors.Lidar` or None, see :class:`SensorConfig`).

Everything else the tools need to know about a task is declared on it as data
that they read (so no tool branches on a task's name): ``event_text`` (how
events read in recordings), :meth:`Task.progress` (completion and metrics of
evaluations), :meth:`Task.max_return`, ``scripted_policy`` (a reference to its
scripted baseline) and :meth:`Task.visual` (colours and markers, see
:mod:`mjmarl.tasks.visual`).  The defaults suit a task that declares none.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjmarl.config import field
from mjmarl.scene.arena import SOLVERS
from mjmarl.scene.robots import ROBOT_RADIUS, CameraMount, DriveLimits, motion_bounds, mount_cameras
from mjmarl.sensors import Camera, Lidar
from mjmarl.tasks.groups import AgentGroup, agent_names, single_group
from mjmarl.tasks.visual import Visual
from mjmarl.util.arrays import any_along, array_namespace, min_along, sum_along


def zero_ctrl(model: mujoco.MjModel, action):
    """All-zero float32 controls (..., nu) for continuous actions (..., N, A)."""
    xp = array_namespace(action)
    return xp.zeros(action.shape[:-2] + (model.nu,), xp.float32)


class Phys(NamedTuple):
    """What a task may read of the physics state of one env."""

    qpos: jax.Array
    qvel: jax.Array
    #: (N, task.lidar.dim) float32 lidar block (:meth:`mjmarl.sensors.Lidar.read`),
    #: None when the task has no lidar
    lidar: Any = None


class Progress(NamedTuple):
    """What an evaluation counts of a task's episodes (:mod:`mjmarl.evaluate`).

    The totals over an episode of the named events (each step's event array
    summed over its entities) decide completion and give the metrics.
    """

    #: event whose episode total measures completion
    goal_event: str
    #: the episode is complete at the step where that total reaches this
    goal: int
    #: metric name -> (event, divisor): the event's episode total / divisor
    metrics: dict[str, tuple[str, float]] = {}


class Update(NamedTuple):
    """Result of :meth:`Task.update` for one env."""

    state: Any
    reward_terms: dict  # name -> (N,) float32; they sum to the reward
    events: dict  # name -> array of per-entity booleans / counts
    terminated: jax.Array  # (N,) bool
    mocap_pos: jax.Array  # (nmocap, 3) float32


@dataclasses.dataclass(frozen=True)
class CommonConfig:
    """Fields every task has."""

    n_agents: int = field(4, "Number of agents.", ge=1, le=64)
    max_steps: int = field(250, "Episode length: truncated after this many control steps.", ge=1)
    agent_id_obs: bool = field(True, "Append a one-hot agent id to each observation.")
    timestep: float = field(
        1 / 60,
        "Physics timestep in seconds.  With 3 substeps the control step is 0.05 s (20 Hz); "
        "robots hitting a wall or each other head-on at full speed penetrate <= 0.8 cm "
        "(0.01 s x 5 substeps: 0.7 cm for 1.6x the cost; 0.02 s: 3.8 cm).",
        gt=0.0,
        le=0.05,
    )
    substeps: int = field(
        3, "Physics steps per control step (control dt = timestep * substeps).", ge=1
    )
    solver_iterations: int = field(4, "Constraint solver iterations (opt.iterations).", ge=1)
    ls_iterations: int = field(6, "Line-search iterations (opt.ls_iterations).", ge=1)
    solver: str = field(
        "newton",
        'Constraint solver (opt.solver): "newton" (MuJoCo\'s default; converges in few '
        'iterations) or "cg" (conjugate gradient: no Cholesky factorisation, 1.4x the '
        "raw MJX-JAX speed of picking-4ag on an H200, contacts slightly softer at the "
        "same iterations).  Both backends honour it.",
        choices=tuple(SOLVERS),
    )
    divergence_qvel: float = field(
        100.0,
        "A joint speed above this (m/s or rad/s) counts as a physics divergence: the "
        "step is undone and the episode truncated (see mjmarl.engine).",
        gt=0.0,
    )
    impl: str = field(
        "jax",
        'MJX implementation for backend="mjx": "jax" only; "warp" raises an error '
        'pointing to backend="warp" (MuJoCo Warp).  Ignored by the other backends.',
        choices=("jax", "warp"),
    )
    mjx_max_geom_pairs: int = field(
        0,
        "MJX-JAX has no broadphase: per kind of geom pair (e.g. sphere-sphere), only "
        "this many closest pairs run the narrowphase each step.  0 = auto (3 per "
        "agent, at least 8), -1 = no cap.  MuJoCo C ignores it.",
        ge=-1,
    )
    mjx_max_contacts: int = field(
        0,
        "MJX-JAX contact buffer size: the deepest this many contacts enter the solver. "
        "0 = auto (3 per agent + 4), -1 = no cap.  MuJoCo C ignores it.",
        ge=-1,
    )
    warp_contacts: int = field(
        0,
        'backend="warp": contact slots per env; the batch shares num_envs times this '
        "many, and each env gets the constraint rows of this many contacts.  A step "
        "that runs out is undone and truncated (diverged).  0 = auto (3 per agent + 4).",
        ge=0,
    )
    warp_deterministic: bool = field(
        True,
        'backend="warp": run MuJoCo Warp deterministically (stable contact order, '
        "canonical constraint rows, invariant atomic sums), so that a seed gives the "
        "same trajectory on a GPU run after run; false trades that for speed.  Warp on "
        "the CPU is deterministic either way.",
    )


#: observation modes (``SensorConfig.obs``)
OBS_MODES = ("state", "sensors", "state+sensors")
#: camera modes (``SensorConfig.camera``)
CAMERA_MODES = ("none", "rgb", "depth", "rgb+depth")


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """Sensor fields of the tasks that offer a lidar (:mod:`mjmarl.sensors.lidar`) and
    cameras (:mod:`mjmarl.sensors.camera`): every ground task and coverage.  Off by
    default (no lidar, no camera, ``obs="state"``), so the presets' observations are
    unchanged unless a preset turns them on."""

    lidar_rays: int = field(
        0,
        "Lidar rays per agent, a horizontal fan (0 = no lidar).  The readings are "
        "appended to each observation: the ranges / lidar_range (1.0 = nothing "
        "within range), then with lidar_classes the class ids.",
        ge=0,
        le=256,
    )
    lidar_fov: float = field(
        360.0, "Lidar fan width in degrees, centred on the agent's heading.", gt=0.0, le=360.0
    )
    lidar_range: float = field(3.0, "Lidar range in metres.", gt=0.0, le=100.0)
    lidar_classes: bool = field(
        False,
        "Also observe what each ray hit, as a class id per ray (0 = nothing within "
        "range; the task's docs list its classes).",
    )
    obs: str = field(
        "state",
        'Observation mode: "state" (the task\'s state vector), "sensors" (own state '
        "and sensors only: no slots of items, teammates or other entities) or "
        '"state+sensors" (both).  The sensor modes need a sensor: lidar_rays > 0 '
        'and/or camera != "none".',
        choices=OBS_MODES,
    )
    camera: str = field(
        "none",
        'Egocentric camera on each agent (mjmarl.sensors.camera): "none", "rgb", '
        '"depth" or "rgb+depth".  With a camera, observations are dicts: "state" '
        '(the vector above) and the images ("rgb" uint8 (H, W, 3), "depth" float32 '
        "(H, W, 1) in [0, 1]), row 0 at the top.",
        choices=CAMERA_MODES,
    )
    camera_width: int = field(64, "Camera image width in pixels.", ge=1, le=512)
    camera_height: int = field(64, "Camera image height in pixels.", ge=1, le=512)
    camera_fov: float = field(90.0, "Camera vertical field of view in degrees.", gt=0.0, le=170.0)
    camera_segmentation: bool = field(
        False,
        'Also observe a "segmentation" image: uint8 (H, W, 1) class id per pixel '
        "(0 = nothing / floor, then the task's classes as the lidar's).",
    )
    camera_far: float = field(
        10.0,
        "Depth range in metres: depth = min(distance along the optical axis, "
        "camera_far) / camera_far.",
        gt=0.0,
        le=100.0,
    )

    def validate_sensors(self) -> None:
        """Relations between the sensor fields (each task's ``validate`` calls it)."""
        name = type(self).__qualname__
        if self.obs != "state" and self.lidar_rays == 0 and self.camera == "none":
            raise ValueError(
                f'{name}.obs="{self.obs}" needs a sensor: set lidar_rays > 0 and/or '
                f'camera to one of {CAMERA_MODES[1:]} (or obs="state")'
            )
        if self.camera_segmentation and self.camera == "none":
            raise ValueError(
                f"{name}.camera_segmentation=True needs a camera: set camera to one of "
                f"{CAMERA_MODES[1:]}"
            )
        if self.lidar_classes and self.lidar_rays == 0:
            raise ValueError(f"{name}.lidar_classes=True needs lidar_rays > 0")

    @property
    def state_slots(self) -> bool:
        """Whether observations hold the task's entity slots (``obs`` is not "sensors")."""
        return self.obs != "sensors"


def make_lidar(cfg: SensorConfig, model, bodies, seen, height=None) -> Lidar | None:
    """The lidar of ``cfg`` on ``bodies`` seeing ``seen`` (``(class name, geom ids)``
    pairs, see :meth:`mjmarl.sensors.Lidar.make`), or None when ``lidar_rays`` is 0."""
    if cfg.lidar_rays == 0:
        return None
    return Lidar.make(
        model,
        bodies,
        n_rays=cfg.lidar_rays,
        fov=cfg.lidar_fov,
        max_range=cfg.lidar_range,
        classes=cfg.lidar_classes,
        height=height,
        seen=seen,
    )


def add_cameras(spec: mujoco.MjSpec, cfg: SensorConfig, bodies, mount: CameraMount) -> None:
    """Mount ``cfg``'s camera on each of ``bodies`` (body names in ``spec``, agent
    order) when ``cfg.camera`` is on; the scene is left as it is otherwise."""
    if cfg.camera != "none":
        mount_cameras(spec, bodies, mount, cfg.camera_fov)


def make_camera(cfg: SensorConfig, model, n_agents: int, seen) -> Camera | None:
    """The cameras of ``cfg`` (mounted by :func:`add_cameras`) whose segmentation
    classes are ``seen`` (as :func:`make_lidar` takes them), or None when
    ``cfg.camera`` is "none"."""
    if cfg.camera == "none":
        return None
    return Camera.make(
        model,
        n_agents,
        mode=cfg.camera,
        width=cfg.camera_width,
        height=cfg.camera_height,
        fovy=cfg.camera_fov,
        segmentation=cfg.camera_segmentation,
        far=cfg.camera_far,
        seen=seen,
    )


@dataclasses.dataclass(frozen=True)
class ArenaConfig:
    """An open walled arena with random spawns on a grid (picking, coverage)."""

    arena_size: tuple[float, float] = field(
        (4.0, 4.0), "Arena (width, depth) in metres, walls around it.", gt=0.5
    )
    spawn_clearance: float = field(
        0.6,
        "Spawn grid cell size in metres: agents and objects start in distinct cells, "
        "so no two spawns overlap.",
        ge=0.4,
    )


@dataclasses.dataclass(frozen=True)
class GroundConfig(CommonConfig, SensorConfig):
    """Fields shared by the tasks with ground robots."""

    robot: str = field(
        "planar",
        "Robot model: 'planar' (slide/hinge base, MJX-friendly) or 'wheeled' (two hinge "
        "wheels and a caster on the floor, higher fidelity, slower).",
        choices=("planar", "wheeled"),
    )
    action_mode: str = field(
        "unicycle",
        "How actions are read: (v, w), (left, right) wheel speeds, or Discrete(6) "
        "(no-op, forward, backward, rotate left, rotate right, task action).",
        choices=("unicycle", "wheels", "discrete"),
    )
    max_speed: float = field(1.0, "Forward speed limit in m/s.", gt=0.0, le=5.0)
    max_yaw_rate: float = field(3.0, "Yaw-rate limit in rad/s.", gt=0.0, le=20.0)
    wheel_radius: float = field(0.05, "Wheel radius in metres (wheels mode).", gt=0.0)
    track_width: float = field(0.3, "Distance between the wheels in metres.", gt=0.0)
    lidar_height: float = field(
        0.15,
        "Height (m) of the lidar's plane above the floor.  0.15, the chassis centre, "
        "sees walls, robots and items; delivery's shelf boards are at 0.40-0.50.",
        gt=0.0,
        le=1.0,
    )

    @functools.cached_property
    def limits(self) -> DriveLimits:
        """The drive limits of these fields, made once (the host act reads them every step)."""
        return DriveLimits(self.max_speed, self.max_yaw_rate, self.wheel_radius, self.track_width)


class Task:
    """Base class of tasks; subclasses set ``name``, ``Config`` and the four methods."""

    name: ClassVar[str]
    Config: ClassVar[type]
    description: ClassVar[str] = ""

    cfg: Any
    model: mujoco.MjModel
    n_agents: int
    act_dim: int
    obs_low: np.ndarray
    obs_high: np.ndarray
    state_low: np.ndarray
    state_high: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    #: (k, act_dim) continuous action of each discrete action, or None
    discrete_table: np.ndarray | None = None
    #: the agents' lidar (its readings arrive as ``Phys.lidar``), or None
    lidar: Lidar | None = None
    #: the agents' cameras, or None: the engine renders their images beside the
    #: observations (``obs`` becomes a dict, see :mod:`mjmarl.sensors.camera`)
    camera: Camera | None = None
    #: agent names are f"{agent_prefix}_{i}" (a task of one group, see :attr:`groups`)
    agent_prefix: ClassVar[str] = "robot"
    #: reward terms that only shape training (trainers report returns without them)
    shaping_terms: tuple[str, ...] = ()
    #: how events read in recordings: event name -> (axis kinds, template).  The
    #: axis kinds name the event array's axes (``"agent"`` for an agent axis, any
    #: other word for other entities); the template is formatted per entry that
    #: happened with the entry's indices as ``{0}``, ``{1}``, ... and the agent's
    #: name as ``{agent}`` (a first ``"agent"`` axis).  Events not listed (or of
    #: another rank) read generically: ``"<event>: entity indices [...]"``.
    event_text: ClassVar[dict[str, tuple[tuple[str, ...], str]]] = {}
    #: the scripted baseline, as ``"module:Class"`` or ``"file.py:Class"`` (a path
    #: relative to the task's own module file), resolved lazily by
    #: :func:`mjmarl.baselines.scripted_policy`; None: the task has none
    scripted_policy: ClassVar[str | None] = None

    @functools.cached_property
    def groups(self) -> tuple[AgentGroup, ...]:
        """The task's agent groups along its agent axis (see :mod:`mjmarl.tasks.groups`).

        One group named ``agent_prefix`` unless the task assigns its own in
        ``__init__`` (then ``obs_low``/``obs_high``/``action_low``/``action_high``
        are the padded bounds, :func:`mjmarl.tasks.groups.padded_bounds`)."""
        return single_group(self)

    @property
    def agent_names(self) -> list[str]:
        """Every agent's name along the agent axis (``robot_0``, ..., ``drone_0``, ...)."""
        return agent_names(self.groups)

    @property
    def obs_dim(self) -> int:
        return int(self.obs_low.shape[0])

    @property
    def state_dim(self) -> int:
        return int(self.state_low.shape[0])

    @property
    def max_steps(self) -> int:
        return int(self.cfg.max_steps)

    @property
    def substeps(self) -> int:
        return int(self.cfg.substeps)

    @property
    def agent_bodies(self) -> np.ndarray:
        """(N,) body id of each agent's base (tracking camera, recordings)."""
        return self.robots.body

    @property
    def warp_contacts(self) -> int:
        """Contact slots per env on MuJoCo Warp (config ``warp_contacts``, see
        :func:`warp_contact_slots`)."""
        return warp_contact_slots(self.cfg)

    @property
    def control_dt(self) -> float:
        return float(self.cfg.timestep * self.cfg.substeps)

    def progress(self) -> Progress | None:
        """Completion and per-episode metrics of evaluations; None: the task has none."""
        return None

    def max_return(self) -> float | None:
        """The largest team return (sum over agents) the reward allows, or None."""
        return None

    def init(self, key):  # pragma: no cover - abstract
        raise NotImplementedError

    def act(self, state, action):  # pragma: no cover - abstract
        raise NotImplementedError

    def update(self, state, action, phys: Phys) -> Update:  # pragma: no cover - abstract
        raise NotImplementedError

    def observe(self, state, phys: Phys):  # pragma: no cover - abstract
        raise NotImplementedError

    def visual(self, state, qpos) -> Visual:
        """Colours and markers showing one env's task state (numpy ``state``/``qpos``).

        The default shows the model's own colours; tasks override it to show
        what physics alone does not (see :mod:`mjmarl.tasks.visual`).
        """
        return Visual(self.model.geom_rgba.copy())

    def geom_ids(self, names) -> np.ndarray:
        """Ids of the named geoms (resolved once, for :meth:`visual`)."""
        return np.array([self.model.geom(g).id for g in names], np.int32)


# ---------------------------------------------------------------- helpers


def scene_spec(cfg: CommonConfig, size, **kw) -> mujoco.MjSpec:
    """The arena MjSpec of a task: walls around ``size``, solver options from ``cfg``."""
    from mjmarl.scene.arena import arena_spec

    spec = arena_spec(
        size,
        timestep=cfg.timestep,
        iterations=cfg.solver_iterations,
        ls_iterations=cfg.ls_iterations,
        solver=cfg.solver,
        **kw,
    )
    pairs, contacts = mjx_contact_caps(cfg)
    if pairs > 0:
        spec.add_numeric(name="max_geom_pairs", data=[pairs])
    if contacts > 0:
        spec.add_numeric(name="max_contact_points", data=[contacts])
    return spec


def mjx_contact_caps(cfg: CommonConfig) -> tuple[int, int]:
    """(max_geom_pairs, max_contact_points) for MJX-JAX; -1 means no cap.

    Robots and drones are spheres (one contact per pair); an agent touches at
    most a few things at once (another agent, a wall, an item or a shelf), so 3
    per agent leave room for crowds while keeping the narrowphase and the
    constraint rows linear in N instead of quadratic.
    """
    n = cfg.n_agents
    pairs = max(3 * n, 8) if cfg.mjx_max_geom_pairs == 0 else cfg.mjx_max_geom_pairs
    contacts = auto_contacts(n) if cfg.mjx_max_contacts == 0 else cfg.mjx_max_contacts
    return pairs, contacts


def auto_contacts(n_agents: int) -> int:
    """Contact points one env of ``n_agents`` gets by default on MJX and Warp: 3
    per agent + 4 (see :func:`mjx_contact_caps`)."""
    return 3 * n_agents + 4


def warp_contact_slots(cfg: CommonConfig) -> int:
    """Contact slots per env for MuJoCo Warp: ``cfg.warp_contacts``, or by default
    MJX-JAX's contact cap (:func:`auto_contacts`: 3 per agent + 4, as an agent
    touches a few things at once).  Warp has a real broadphase and keeps every
    contact, so this is a buffer size, not a cap: running out is an overflow."""
    return cfg.warp_contacts if cfg.warp_contacts > 0 else auto_contacts(cfg.n_agents)


def mocap_ids(model: mujoco.MjModel, bodies) -> np.ndarray:
    """Mocap indices of the named bodies."""
    return np.array([model.body_mocapid[model.body(b).id] for b in bodies], np.int32)


def ground_action_bounds(cfg: GroundConfig, n_extra: int) -> tuple[np.ndarray, np.ndarray]:
    """Motion bounds (2 channels) followed by ``n_extra`` channels in [-1, 1]."""
    lo, hi = motion_bounds(cfg.action_mode, cfg.limits)
    ones = np.ones(n_extra, np.float32)
    return np.concatenate([lo, -ones]), np.concatenate([hi, ones])


#: names of the discrete actions of ground robots, in order
GROUND_DISCRETE = ("noop", "forward", "backward", "rotate_left", "rotate_right", "task")


def ground_discrete_table(cfg: GroundConfig) -> np.ndarray | None:
    """(6, 3) unicycle commands of :data:`GROUND_DISCRETE` (task channel last), or None.

    forward/backward drive at ``max_speed``, rotations turn at ``max_yaw_rate``,
    each held for one control step; ``task`` (pick / load-unload) stands still.
    """
    if cfg.action_mode != "discrete":
        return None
    v, w = cfg.max_speed, cfg.max_yaw_rate
    return np.array(
        [[0, 0, -1], [v, 0, -1], [-v, 0, -1], [0, w, -1], [0, -w, -1], [0, 0, 1]], np.float32
    )


class SpawnGrid(NamedTuple):
    """Candidate spawn cells of an arena (static numpy arrays)."""

    centers: np.ndarray  # (C, 2)
    jitter: float  # half-width of the uniform offset within a cell

    @staticmethod
    def make(arena_size, clearance: float, margin: float = ROBOT_RADIUS + 0.05) -> SpawnGrid:
        axes = []
        for extent in arena_size:
            usable = extent - 2 * margin
            n = max(int(math.floor(usable / clearance)), 0)
            axes.append((np.arange(n) - (n - 1) / 2.0) * clearance)
        if not all(len(a) for a in axes):
            return SpawnGrid(np.zeros((0, 2), np.float32), 0.0)
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        centers = np.stack([gx.ravel(), gy.ravel()], -1).astype(np.float32)
        # keep neighbours apart by at least two robot radii plus a little
        jitter = max(0.0, (clearance - 2 * ROBOT_RADIUS - 0.04) / 2)
        return SpawnGrid(centers, jitter)

    @property
    def size(self) -> int:
        return int(self.centers.shape[0])

    def sample(self, key, n: int):
        """(n, 2) positions in n distinct cells."""
        k1, k2 = jax.random.split(key)
        # n distinct cells: the n largest of C uniform scores (cheaper than a
        # permutation on XLA:CPU)
        _, idx = jax.lax.top_k(jax.random.uniform(k1, (self.size,)), n)
        off = jax.random.uniform(k2, (n, 2), minval=-self.jitter, maxval=self.jitter)
        return jnp.asarray(self.centers)[idx] + off


def _offsets(a, b):
    """(N, M) x and y offsets from points ``a`` (N, 2) to points ``b`` (M, 2)."""
    return b[None, :, 0] - a[:, None, 0], b[None, :, 1] - a[:, None, 1]


def sq_dist(a, b):
    """(N, M) squared distances from points ``a`` (N, 2) to points ``b`` (M, 2).

    Computed per coordinate, never through an (N, M, 2) array of differences:
    XLA:CPU sums a size-2 minor axis poorly (same values bit for bit either way;
    docs/performance.md).
    """
    dx, dy = _offsets(a, b)
    return dx * dx + dy * dy


def relative(xy, cos, sin, targets):
    """``targets`` (M, 2) seen from N robot frames at ``xy`` (N, 2) with heading (cos, sin).

    Returns offsets in each robot's frame (N, M, 2) and squared distances
    (N, M); no trigonometry or square roots (they are slow on XLA:CPU), and the
    distances per coordinate as in :func:`sq_dist`.
    """
    dx, dy = _offsets(xy, targets)
    c, s = cos[:, None], sin[:, None]
    rel = jnp.stack([c * dx + s * dy, c * dy - s * dx], -1)
    return rel, dx * dx + dy * dy


def nearest_index(dist, visible, k: int):
    """Indices (..., k) of the k nearest visible entities, nearest first, and the
    (..., k) slot mask (empty slots hold index 0): :func:`nearest_scored` without
    the scores."""
    return _nearest(dist, visible, k, False)


def nearest_scored(dist, visible, k: int):
    """Indices (..., k) of the k nearest visible entities, nearest first, the
    (..., k) slot mask (empty slots hold index 0), and the picked entities'
    ``dist`` (..., k) (+inf in empty slots): exact when M <= 2k, else with the
    ``ceil(log2 M)`` lowest mantissa bits cleared (rounded toward zero by a
    relative error below 2**(ceil(log2 M) - 23)), which is what the selection
    compared.
    The scores come with the selection, so a caller that needs a property
    encoded in ``dist`` (e.g. a flag added as a large offset) reads it there
    instead of gathering it.

    ``dist`` (any increasing, non-negative function of distance) and
    ``visible`` are (..., M).  Ties are broken by index.  Two ways:

    - M <= 2k: each entity's rank comes from pairwise comparisons (M**2
      elements per row, in a few XLA ops) and the entity of rank s fills slot s.
    - M > 2k: k rounds of one min reduction and one masking pass (2kM
      elements per row, but 2k XLA ops, which is what costs at B = 1) over
      int32 keys: the float32 bits of the distance (ordered like the
      distance, for non-negative floats) with the entity index in the lowest
      ceil(log2 M) bits, so one minimum gives both the nearest entity and its
      index; the entity axis is moved first so that XLA:CPU reduces contiguous
      rows.  Distances that agree in
      all but those lowest mantissa bits (relative difference < M * 2**-23,
      7.6e-6 at M = 64) rank as ties.

    Both run several times faster than ``top_k`` on XLA:CPU (docs/performance.md).
    The choice depends on M and k alone, never on B, so a batch and a single env
    pick the same way.
    """
    return _nearest(dist, visible, k, True)


def _nearest(dist, visible, k: int, scores: bool):
    """:func:`nearest_scored`, or without the scores :func:`nearest_index` (a
    smaller graph: the scores cost picking and delivery a few us per step)."""
    m = dist.shape[-1]
    shape = dist.shape[:-1]
    if k == 0:
        empty = jnp.zeros(shape + (0,), jnp.int32)
        return (empty, empty.astype(bool)) + ((empty.astype(jnp.float32),) if scores else ())
    if m > 2 * k:
        low = (1 << (m - 1).bit_length()) - 1
        score = jnp.where(visible, jnp.maximum(dist, 0.0), jnp.inf).astype(jnp.float32)
        bits = jax.lax.bitcast_convert_type(jnp.moveaxis(score, -1, 0), jnp.int32)
        ids = jnp.arange(m, dtype=jnp.int32).reshape((m,) + (1,) * len(shape))
        key = (bits & ~low) | ids
        inf_key = 0x7F800000  # keys of +inf (and taken entries) are >= this
        picks, oks, mins = [], [], []
        for _ in range(k):
            kmin = min_along(key, 0)
            oks.append(kmin < inf_key)
            picks.append(jnp.where(oks[-1], kmin & low, 0))
            mins.append(kmin)
            key = jnp.where(key == kmin, jnp.int32(0x7FFFFFFF), key)
        idx, ok = jnp.stack(picks, -1), jnp.stack(oks, -1)
        if not scores:
            return idx, ok
        picked = jax.lax.bitcast_convert_type(jnp.stack(mins, -1) & ~low, jnp.float32)
        return idx, ok, jnp.where(ok, picked, jnp.inf)
    score = jnp.where(visible, dist, jnp.inf)
    ids = jnp.arange(m)
    before = (score[..., None, :] < score[..., :, None]) | (
        (score[..., None, :] == score[..., :, None]) & (ids[None, :] < ids[:, None])
    )
    rank = sum_along(before, -1)  # (..., M)
    slot = rank[..., None, :] == jnp.arange(k)[:, None]  # (..., k, M)
    idx = sum_along(jnp.where(slot, ids, 0), -1).astype(jnp.int32)  # entity in each slot
    ok = any_along(slot & visible[..., None, :], -1)
    idx = jnp.where(ok, idx, 0)
    if not scores:
        return idx, ok
    picked = jnp.take_along_axis(score, idx, -1)
    return idx, ok, jnp.where(ok, picked, jnp.inf).astype(jnp.float32)


def nearest(dist, visible, feats, k: int):
    """Features (..., k, F) of the k nearest visible entities, nearest first (zero in
    empty slots), and the (..., k) slot mask; ``feats`` is (..., M, F) and the
    selection is :func:`nearest_index`'s."""
    idx, ok = nearest_index(dist, visible, k)
    out = jnp.take_along_axis(feats, idx[..., None], -2) * ok[..., None]
    return out, ok


def offset_slots(xy, picked_xy, ok, *flags):
    """(N, k * (2 + len(flags) + 1)) observation slots of k picked entities at
    ``picked_xy`` (N, k, 2) seen from ``xy`` (N, 2): world-frame offset x, y, the
    (N, k) ``flags``, and the (N, k) mask ``ok``; zeros in empty slots."""
    rel = picked_xy - xy[:, None, :]
    cols = [rel, *(f[..., None] for f in flags), jnp.ones_like(rel[..., :1])]
    return (jnp.concatenate(cols, -1) * ok[..., None]).reshape(xy.shape[0], -1)


def clipped_concat(parts, low, high, mask=None):
    """``clip(concatenate(parts, -1) * mask, low, high)`` as float32 (``mask`` an
    (N, 1) multiplier or None), with each part clipped to its own slice of
    ``low``/``high`` before one concatenation that ends the computation.

    Same values; XLA:CPU then writes the concatenation part by part instead of
    computing every element of a clipped concatenation through a chain of
    per-part branches (docs/performance.md)."""
    out, at = [], 0
    for part in parts:
        w = part.shape[-1]
        if mask is not None:
            part = part * mask
        out.append(jnp.clip(part, low[at : at + w], high[at : at + w]).astype(jnp.float32))
        at += w
    if at != len(low):
        raise ValueError(f"observation parts have {at} columns, the bounds {len(low)}")
    return jnp.concatenate(out, -1)


def _mix32(x):
    """Wellons' ``lowbias32``: a bijective, well-avalanching mix of uint32 words."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def step_uniform(key, n: int):
    """The next raw (2,) uint32 key and ``n`` uniform float32 in [0, 1) drawn from
    ``key``, for randomness a task needs in *every* step (one env, traced).

    A counter-based hash, ``mix(mix(i * golden ^ key[0]) + key[1])`` for the
    counters i = 0 .. n + 1: the first two words are the next key, the others
    give the floats (their top 23 bits as the mantissa, as ``jax.random.uniform``
    makes them).  It is a few integer ops that XLA fuses into one kernel, where
    ``jax.random.split`` and ``uniform`` run threefry, which XLA:CPU executes as
    a rolled loop (5 iterations of ~20 small kernels per call) -- most of the
    delivery task's per-step logic at B = 1.  Episode set-up (``init``) keeps
    using ``jax.random``."""
    ctr = jnp.arange(n + 2, dtype=jnp.uint32) * jnp.uint32(0x9E3779B9)
    key = jnp.asarray(key, jnp.uint32)
    h = _mix32(_mix32(ctr ^ key[0]) + key[1])
    mant = (h[2:] >> 9) | jnp.uint32(0x3F800000)  # a float in [1, 2)
    return h[:2], jax.lax.bitcast_convert_type(mant, jnp.float32) - 1.0
