"""Ground robots: MJCF loading and the differential-drive kinematics.

The default robot (``assets/diff_drive.xml``) is planar: slide x, slide y and
hinge yaw joints, so its pose is read straight from ``qpos``.  Actions reach it
as two velocity commands in the robot frame, forward speed ``v`` (m/s) and yaw
rate ``w`` (rad/s), which its velocity actuators track.

Action modes (``action_mode`` config field):

- ``"unicycle"``: motion = (v, w), clipped to ``[-max_speed, max_speed]`` and
  ``[-max_yaw_rate, max_yaw_rate]``.
- ``"discrete"``: ``Discrete(k)`` actions looked up in the task's table of
  unicycle commands (see :func:`mjmarl.tasks.base.ground_discrete_table`).
- ``"wheels"``: motion = (left, right) wheel angular speeds in rad/s, clipped to
  ``[-max_wheel_speed, max_wheel_speed]`` where ``max_wheel_speed =
  max_speed / wheel_radius``; then ``v = r (wl + wr) / 2`` and
  ``w = r (wr - wl) / track_width``, with ``w`` clipped to ``max_yaw_rate``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import jax.numpy as jnp
import mujoco
import numpy as np

from mjmarl.util.arrays import clip, set_last, take
from mjmarl.util.paths import assets_dir

#: collision bits shared by every scene
ROBOT_BIT, WALL_BIT, ITEM_BIT, SHELF_BIT, DRONE_BIT, FLOOR_BIT = 1, 2, 4, 8, 16, 32

ROBOT_RADIUS = 0.15


@dataclass(frozen=True)
class DriveLimits:
    """Velocity limits and wheel geometry of a differential drive."""

    max_speed: float
    max_yaw_rate: float
    wheel_radius: float
    track_width: float

    @property
    def max_wheel_speed(self) -> float:
        return self.max_speed / self.wheel_radius


@functools.lru_cache(maxsize=64)
def motion_bounds(mode: str, lim: DriveLimits) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (read-only float32) of the 2 motion channels of an action."""
    if mode in ("unicycle", "discrete"):  # discrete actions map to unicycle commands
        hi = np.array([lim.max_speed, lim.max_yaw_rate], np.float32)
    elif mode == "wheels":
        hi = np.full(2, lim.max_wheel_speed, np.float32)
    else:
        raise ValueError(f"unknown action_mode {mode!r}")
    lo = -hi
    hi.flags.writeable = lo.flags.writeable = False
    return lo, hi


def clip_motion(mode: str, lim: DriveLimits, motion):
    """(..., 2) motion channels clipped to :func:`motion_bounds` (NumPy or JAX, like
    ``motion``: see :mod:`mjmarl.util.arrays`)."""
    return clip(motion, *motion_bounds(mode, lim))


def motion_to_twist(mode: str, lim: DriveLimits, motion):
    """(..., 2) motion channels -> float32 (v, w) arrays, clipped as documented
    (NumPy or JAX, like ``motion``)."""
    m = clip_motion(mode, lim, motion)
    if mode in ("unicycle", "discrete"):
        return m[..., 0], m[..., 1]
    wl, wr = m[..., 0], m[..., 1]
    # one multiply by a float32 constant each: XLA and NumPy round it alike
    # (XLA rewrote r * d / track_width into other roundings)
    v = np.float32(lim.wheel_radius / 2.0) * (wl + wr)
    w = np.float32(lim.wheel_radius / lim.track_width) * (wr - wl)
    wmax = np.float32(lim.max_yaw_rate)
    return v, clip(w, -wmax, wmax)


def diff_drive_spec(lim: DriveLimits, rgba=None) -> mujoco.MjSpec:
    """The planar robot's MjSpec with ctrl ranges set from ``lim``."""
    spec = mujoco.MjSpec.from_file(str(assets_dir() / "diff_drive.xml"))
    spec.actuator("forward").ctrlrange = [-lim.max_speed, lim.max_speed]
    spec.actuator("turn").ctrlrange = [-lim.max_yaw_rate, lim.max_yaw_rate]
    if rgba is not None:
        spec.geom("body_vis").rgba = rgba
    return spec


@dataclass(frozen=True)
class PlanarRobotIds:
    """Indices of N planar robots in a compiled model (resolved once)."""

    qpos: np.ndarray  # (N, 3) x, y, yaw
    dof: np.ndarray  # (N, 3)
    ctrl: np.ndarray  # (N, 2) forward, turn
    body: np.ndarray  # (N,)
    lim: DriveLimits | None = None

    @classmethod
    def resolve(cls, model: mujoco.MjModel, prefixes, lim: DriveLimits | None = None):
        qpos, dof, ctrl, body = [], [], [], []
        for p in prefixes:
            joints = [model.joint(f"{p}{j}") for j in ("x", "y", "yaw")]
            qpos.append([int(j.qposadr[0]) for j in joints])
            dof.append([int(j.dofadr[0]) for j in joints])
            ctrl.append([model.actuator(f"{p}{a}").id for a in ("forward", "turn")])
            body.append(model.body(f"{p}base").id)
        return cls(*(np.asarray(a, np.int32) for a in (qpos, dof, ctrl, body)), lim)

    def pose(self, qpos):
        """(N, 2) positions and (N,) headings from a qpos vector."""
        q = take(qpos, self.qpos)
        return q[:, :2], q[:, 2]

    def velocity(self, qvel):
        """(N, 2) world-frame linear velocity and (N,) yaw rate."""
        v = take(qvel, self.dof)
        return v[:, :2], v[:, 2]

    def write_pose(self, qpos, xy, yaw):
        """qpos with robots placed at ``xy`` (N, 2) and ``yaw`` (N,)."""
        qpos = qpos.at[self.qpos[:, 0]].set(jnp.asarray(xy[:, 0], qpos.dtype))
        qpos = qpos.at[self.qpos[:, 1]].set(jnp.asarray(xy[:, 1], qpos.dtype))
        return qpos.at[self.qpos[:, 2]].set(jnp.asarray(yaw, qpos.dtype))

    def write_ctrl(self, ctrl, v, w):
        """``ctrl`` (..., nu) with each robot's (..., N) commands written in."""
        return set_last(set_last(ctrl, self.ctrl[:, 0], v), self.ctrl[:, 1], w)

    @staticmethod
    def twist(cfg, motion):
        """(v, w) commands from the motion channels of a ground task's actions."""
        return motion_to_twist(cfg.action_mode, cfg.limits, motion)

    def command(self, cfg, ctrl, motion):
        """``ctrl`` (..., nu) with the commands of the (..., N, 2) motion channels
        written in (NumPy or JAX).  (v, w) modes write the clipped motion as it
        is: the actuators are (forward, turn), in that order."""
        if cfg.action_mode == "wheels":
            return self.write_ctrl(ctrl, *self.twist(cfg, motion))
        return set_last(ctrl, self.ctrl, clip_motion(cfg.action_mode, cfg.limits, motion))

    def kinematics(self, cfg, phys):
        """xy, cos, sin, forward speed, yaw rate, world velocity (speeds clipped to 2x limits)."""
        xy, yaw = self.pose(phys.qpos)
        vel, wz = self.velocity(phys.qvel)
        cos, sin = jnp.cos(yaw), jnp.sin(yaw)
        vmax, wmax = 2 * cfg.max_speed, 2 * cfg.max_yaw_rate
        fwd = jnp.clip(vel[:, 0] * cos + vel[:, 1] * sin, -vmax, vmax)
        return xy, cos, sin, fwd, jnp.clip(wz, -wmax, wmax), jnp.clip(vel, -vmax, vmax)


@dataclass(frozen=True)
class WheeledRobotIds(PlanarRobotIds):
    """Indices of N wheeled robots (free base, two wheel actuators)."""

    @classmethod
    def resolve(cls, model: mujoco.MjModel, prefixes, lim: DriveLimits | None = None):
        qpos, dof, ctrl, body = [], [], [], []
        for p in prefixes:
            root = model.joint(f"{p}root")
            qpos.append(int(root.qposadr[0]) + np.arange(7))
            dof.append(int(root.dofadr[0]) + np.arange(6))
            ctrl.append([model.actuator(f"{p}wheel_{s}").id for s in ("l", "r")])
            body.append(model.body(f"{p}base").id)
        return cls(*(np.asarray(a, np.int32) for a in (qpos, dof, ctrl, body)), lim)

    def pose(self, qpos):
        q = take(qpos, self.qpos)
        w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
        yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return q[:, :2], yaw

    def velocity(self, qvel):
        v = take(qvel, self.dof)
        return v[:, :2], v[:, 5]  # free joint: world linear, body-frame angular velocity

    def write_pose(self, qpos, xy, yaw):
        n = xy.shape[0]
        q = jnp.concatenate(
            [
                xy,
                jnp.full((n, 1), WHEEL_AXLE_Z),
                jnp.cos(yaw / 2)[:, None],
                jnp.zeros((n, 2)),
                jnp.sin(yaw / 2)[:, None],
            ],
            -1,
        )
        return qpos.at[self.qpos].set(jnp.asarray(q, qpos.dtype))

    def command(self, cfg, ctrl, motion):
        return self.write_ctrl(ctrl, *self.twist(cfg, motion))

    def write_ctrl(self, ctrl, v, w):
        # wheel speeds (v -+ w * track / 2) / r; XLA:CPU fuses each multiply-add into
        # one FMA while NumPy rounds the products first, so the CPU engine's host act
        # and a jitted one differ here by up to an ulp
        inv_r = np.float32(1.0 / self.lim.wheel_radius)
        k = np.float32(self.lim.track_width / 2 / self.lim.wheel_radius)
        ctrl = set_last(ctrl, self.ctrl[:, 0], inv_r * v - k * w)
        return set_last(ctrl, self.ctrl[:, 1], inv_r * v + k * w)


#: height of the wheeled robot's base (its wheel axles) above the floor
WHEEL_AXLE_Z = 0.05


def wheeled_spec(lim: DriveLimits, rgba=None) -> mujoco.MjSpec:
    """The wheeled robot's MjSpec; wheel geometry and speed limits from ``lim``."""
    spec = mujoco.MjSpec.from_file(str(assets_dir() / "diff_drive_wheeled.xml"))
    wmax = (
        lim.max_speed / lim.wheel_radius + lim.max_yaw_rate * lim.track_width / 2 / lim.wheel_radius
    )
    for side, y in (("l", 1), ("r", -1)):
        spec.actuator(f"wheel_{side}").ctrlrange = [-wmax, wmax]
        spec.geom(f"wheel_{side}").size = [lim.wheel_radius, 0, 0]
        spec.body(f"wheel_{side}").pos = [0, y * lim.track_width / 2, 0]
    if rgba is not None:
        spec.geom("body_vis").rgba = rgba
    return spec


def make_robot(cfg, index: int, rgba=None):
    """(MjSpec, ids class) of the ground robot that ``cfg.robot`` selects."""
    if rgba is None:
        rgba = ROBOT_COLOURS[index % len(ROBOT_COLOURS)]
    if cfg.robot == "wheeled":
        if abs(cfg.wheel_radius - WHEEL_AXLE_Z) > 1e-9:
            raise ValueError("robot='wheeled' has wheels of radius 0.05 m; keep wheel_radius=0.05")
        return wheeled_spec(cfg.limits, rgba), WheeledRobotIds
    return diff_drive_spec(cfg.limits, rgba), PlanarRobotIds


ROBOT_COLOURS = [
    (0.20, 0.40, 0.90, 1),
    (0.95, 0.55, 0.10, 1),
    (0.20, 0.70, 0.30, 1),
    (0.60, 0.30, 0.80, 1),
    (0.10, 0.70, 0.75, 1),
    (0.85, 0.75, 0.15, 1),
    (0.55, 0.35, 0.20, 1),
    (0.90, 0.40, 0.60, 1),
]


def drone_spec(max_speed: float, altitude: float, rgba=None) -> mujoco.MjSpec:
    """The holonomic drone's MjSpec (``assets/drone.xml``) with limits from the config."""
    spec = mujoco.MjSpec.from_file(str(assets_dir() / "drone.xml"))
    for name in ("vx", "vy"):
        spec.actuator(name).ctrlrange = [-max_speed, max_speed]
    spec.actuator("alt").ctrlrange = [DRONE_PARK_Z - 1.0, altitude + 1.0]
    if rgba is not None:
        spec.geom("rotor_vis").rgba = rgba
    return spec


#: altitude a dead drone is sent to: below the floor, out of reach of every geom
DRONE_PARK_Z = -2.0


@dataclass(frozen=True)
class DroneIds:
    """Indices of N drones in a compiled model (resolved once)."""

    qpos: np.ndarray  # (N, 3) x, y, z
    dof: np.ndarray  # (N, 3)
    ctrl: np.ndarray  # (N, 3) vx, vy, altitude
    body: np.ndarray  # (N,)

    @staticmethod
    def resolve(model: mujoco.MjModel, prefixes) -> DroneIds:
        qpos, dof, ctrl, body = [], [], [], []
        for p in prefixes:
            joints = [model.joint(f"{p}{j}") for j in ("x", "y", "z")]
            qpos.append([int(j.qposadr[0]) for j in joints])
            dof.append([int(j.dofadr[0]) for j in joints])
            ctrl.append([model.actuator(f"{p}{a}").id for a in ("vx", "vy", "alt")])
            body.append(model.body(f"{p}base").id)
        return DroneIds(*(np.asarray(a, np.int32) for a in (qpos, dof, ctrl, body)))

    def position(self, qpos):
        """(N, 3) drone positions."""
        return take(qpos, self.qpos)

    def velocity(self, qvel):
        return take(qvel, self.dof)

    def write_position(self, qpos, xyz):
        for k in range(3):
            qpos = qpos.at[self.qpos[:, k]].set(xyz[:, k].astype(qpos.dtype))
        return qpos


# ---------------------------------------------------------------- cameras
def camera_name(i: int) -> str:
    """Name of agent ``i``'s egocentric camera in a scene (:mod:`mjmarl.sensors.camera`)."""
    return f"agent{i}_cam"


@dataclass(frozen=True)
class CameraMount:
    """Where an agent's camera sits on its base body: ``pos`` in the body frame (m)
    and ``tilt`` (degrees below the body's +x axis, along which it looks)."""

    pos: tuple[float, float, float]
    tilt: float

    def xyaxes(self) -> list[float]:
        """MuJoCo's ``xyaxes`` of the camera (a camera looks along its own -z, with
        +x to the right of the picture and +y up)."""
        a = math.radians(self.tilt)
        return [0.0, -1.0, 0.0, math.sin(a), 0.0, math.cos(a)]


#: ground robots: just ahead of the nose, at 0.17 m, looking forward 10 degrees down
GROUND_CAMERA = CameraMount((0.16, 0.0, 0.17), 10.0)
#: drones: under the front of the hull, looking forward 45 degrees down
DRONE_CAMERA = CameraMount((0.13, 0.0, -0.03), 45.0)


def mount_cameras(spec: mujoco.MjSpec, bodies: Sequence[str], mount: CameraMount, fovy: float):
    """Add a fixed camera ``agent{i}_cam`` (:func:`camera_name`) with vertical field of
    view ``fovy`` degrees to each body of ``bodies`` (names in ``spec``), in order."""
    for i, name in enumerate(bodies):
        spec.body(name).add_camera(
            name=camera_name(i),
            mode=mujoco.mjtCamLight.mjCAMLIGHT_FIXED,
            pos=list(mount.pos),
            xyaxes=mount.xyaxes(),
            fovy=float(fovy),
        )
