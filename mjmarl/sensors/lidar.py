"""Planar lidar: a horizontal fan of rays per agent, cast in JAX against the geoms
the task names.

**Rays.**  Agent i's lidar sits at its body's position (at ``height`` above the
floor when that is set, else at the body's own height) and casts ``n_rays``
horizontal rays over ``fov`` degrees centred on the body's heading (its x axis
projected on the floor; a body that never turns, like a drone, looks along world
+x).  Ray k points at ``fov * (k / (n_rays - 1) - 1/2)`` degrees from the heading
(counter-clockwise positive; a single ray looks ahead), or for a full circle
(``fov = 360``) at ``-180 + 360 k / n_rays``, so ray 0 looks backwards and, with
an even count, ray ``n_rays / 2`` ahead.

**What it sees.**  The task names the geoms (spheres and boxes) by class, e.g.
wall, robot, item; every other geom is invisible.  A ray never sees the geoms of
its own agent (those whose body has the agent's body as its root).

**Readings** (the observation block of :meth:`Lidar.read`, per agent): the
``n_rays`` ranges divided by ``max_range`` (1.0 = nothing within range), then,
with ``classes``, the ``n_rays`` class ids of what each ray hit as float32
(0 = nothing within range, then the task's classes from 1 in order).

**Where the poses come from.**  Every backend hands over the poses of the geoms
and bodies that :attr:`Lidar.dynamic_geoms` / ``bodies`` name as a
:class:`Frames`, as MuJoCo leaves them after a step: computed at the start of the
control step's last physics substep (``timestep`` before the observed qpos), which
is what ``mj_step`` (MuJoCo C, ``mujoco.batch``), ``mjx.step`` and MuJoCo Warp all
keep in their data.  A new episode's first readings are taken at its initial pose.
Static geoms (walls) are constants of the model.  The ray casting itself is this
module's JAX code on every backend (a test checks it against MuJoCo C's
``mj_ray``): it fuses into the jitted task logic, where ``mujoco.batch.Batch.ray``
or per-substep rangefinder sensors cost more than the physics step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
#: a ray parallel to a box face gets this as its direction component (no 0 / 0)
_TINY = 1e-12
#: a miss, as a finite distance (inf with a label in its low bits would be a NaN)
_MISS = np.float32(1e30)


class Frames(NamedTuple):
    """Poses a :class:`Lidar` reads, of one env (float32; any leading batch axes)."""

    geom_xpos: object  # (..., Gd, 3) positions of Lidar.dynamic_geoms
    geom_xmat: object  # (..., Gb, 9) orientations of Lidar.dynamic_boxes
    body_xpos: object  # (..., N, 3) positions of Lidar.bodies
    body_xmat: object  # (..., N, 9) orientations of Lidar.bodies


class Reading(NamedTuple):
    """Raw result of :meth:`Lidar.cast` for one env."""

    dist: object  # (N, R) float32 distance to the first hit, inf for none
    hit: object  # (N, R) int32 index into Lidar.geoms of what was hit, -1 for none


@dataclasses.dataclass(frozen=True, eq=False)
class Lidar:
    """One planar lidar per agent (see the module docs); made by :meth:`make`."""

    n_rays: int
    fov: float  # degrees
    max_range: float  # m
    classes: bool  # the observation block holds class ids after the ranges
    height: float | None  # m above the floor, or None: the body's own height
    class_names: tuple[str, ...]  # index = class id; 0 is "nothing"
    bodies: np.ndarray  # (N,) body carrying each agent's lidar
    angles: np.ndarray  # (R,) ray angles from the heading, radians
    geoms: np.ndarray  # (G,) visible geoms in cast order: spheres then boxes
    geom_class: np.ndarray  # (G,) class id of each
    dynamic_geoms: np.ndarray  # (Gd,) the visible geoms that move (Frames.geom_xpos)
    dynamic_boxes: np.ndarray  # (Gb,) the moving boxes among them (Frames.geom_xmat)
    # per visible geom, in cast order: static pose (zeros for moving ones), size
    _static_pos: np.ndarray  # (G, 3)
    _static_mat: np.ndarray  # (G, 9)
    _size: np.ndarray  # (G, 3): sphere radius in column 0; box half sizes
    _dyn_slot: np.ndarray  # (G,) row in Frames.geom_xpos, -1 for static
    _box_slot: np.ndarray  # (G,) row in Frames.geom_xmat, -1 for static or sphere
    _own: np.ndarray  # (N, G) bool: geom belongs to agent i
    n_spheres: int

    @classmethod
    def make(
        cls,
        model: mujoco.MjModel,
        bodies,
        *,
        n_rays: int,
        fov: float,
        max_range: float,
        classes: bool,
        height: float | None,
        seen: Sequence[tuple[str, Sequence[int]]],
    ) -> Lidar:
        """The lidar of agents on ``bodies`` that sees, as class 1, 2, ..., the geoms of
        each ``(class name, geom ids)`` of ``seen``.  Only spheres and boxes are allowed."""
        if n_rays < 1 or not 0 < fov <= 360 or max_range <= 0:
            raise ValueError(
                f"lidar needs n_rays >= 1, 0 < fov <= 360 and max_range > 0, got "
                f"n_rays={n_rays}, fov={fov}, max_range={max_range}"
            )
        bodies = np.asarray(bodies, np.int32)
        ids, cls_of = [], []
        for k, (_, gs) in enumerate(seen, start=1):
            for g in gs:
                ids.append(int(g))
                cls_of.append(k)
        ids, cls_of = np.asarray(ids, np.int32), np.asarray(cls_of, np.int32)
        for g in ids:
            if int(model.geom_type[g]) not in (_SPHERE, _BOX):
                name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g))
                raise ValueError(f"lidar sees spheres and boxes only; geom {name!r} is neither")
        order = np.argsort(model.geom_type[ids] != _SPHERE, kind="stable")  # spheres first
        ids, cls_of = ids[order], cls_of[order]
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        static = model.body_weldid[model.geom_bodyid[ids]] == 0
        is_box = model.geom_type[ids] == _BOX
        dyn = ids[~static]
        dyn_slot = np.full(len(ids), -1, np.int32)
        dyn_slot[~static] = np.arange(len(dyn))
        box_slot = np.full(len(ids), -1, np.int32)
        box_slot[~static & is_box] = np.arange(int(np.sum(~static & is_box)))
        pos = np.where(static[:, None], data.geom_xpos[ids], 0.0).astype(np.float32)
        mat = np.where(static[:, None], data.geom_xmat[ids], 0.0).astype(np.float32)
        root = model.body_rootid[model.geom_bodyid[ids]]
        own = root[None, :] == model.body_rootid[bodies][:, None]
        if fov >= 360:
            angles = -math.pi + 2 * math.pi * np.arange(n_rays) / n_rays
        elif n_rays == 1:
            angles = np.zeros(1)
        else:
            angles = math.radians(fov) * (np.arange(n_rays) / (n_rays - 1) - 0.5)
        return cls(
            n_rays=int(n_rays),
            fov=float(fov),
            max_range=float(max_range),
            classes=bool(classes),
            height=None if height is None else float(height),
            class_names=("nothing", *(name for name, _ in seen)),
            bodies=bodies,
            angles=angles.astype(np.float32),
            geoms=ids,
            geom_class=cls_of,
            dynamic_geoms=dyn,
            dynamic_boxes=ids[~static & is_box],
            _static_pos=pos,
            _static_mat=mat,
            _size=model.geom_size[ids].astype(np.float32),
            _dyn_slot=dyn_slot,
            _box_slot=box_slot,
            _own=own,
            n_spheres=int(np.sum(~is_box)),
        )

    # ------------------------------------------------------------ layout
    @property
    def dim(self) -> int:
        """Width of one agent's observation block."""
        return self.n_rays * (2 if self.classes else 1)

    @property
    def low(self) -> np.ndarray:
        return np.zeros(self.dim, np.float32)

    @property
    def high(self) -> np.ndarray:
        hi = [1.0] * self.n_rays + [float(len(self.class_names) - 1)] * self.n_rays * self.classes
        return np.array(hi, np.float32)

    def frames(self, geom_xpos, geom_xmat, xpos, xmat) -> Frames:
        """The :class:`Frames` of full MuJoCo arrays ``(..., ngeom, 3)``, ``(..., ngeom,
        9)``, ``(..., nbody, 3)``, ``(..., nbody, 9)`` (NumPy or JAX), as float32."""
        f32 = np.float32
        return Frames(
            geom_xpos[..., self.dynamic_geoms, :].astype(f32),
            geom_xmat[..., self.dynamic_boxes, :].astype(f32),
            xpos[..., self.bodies, :].astype(f32),
            xmat[..., self.bodies, :].astype(f32),
        )

    def frame_shapes(self) -> Frames:
        """Shapes of one env's :class:`Frames`."""
        n = len(self.bodies)
        return Frames((len(self.dynamic_geoms), 3), (len(self.dynamic_boxes), 9), (n, 3), (n, 9))

    @property
    def frame_size(self) -> int:
        """Float32 values in one env's :class:`Frames` (:meth:`flat_frames`)."""
        return sum(math.prod(s) for s in self.frame_shapes())

    def flat_frames(self, flat) -> Frames:
        """One env's :class:`Frames` from its :attr:`frame_size` values (the fields'
        values in order, each row-major), for a backend that passes them as one array."""
        out, at = [], 0
        for shape in self.frame_shapes():
            size = math.prod(shape)
            out.append(flat[at : at + size].reshape(shape))
            at += size
        return Frames(*out)

    # ------------------------------------------------------------ casting (JAX, one env)
    def rays(self, frames: Frames):
        """Origins ``(ox, oy, oz)`` (N,) each and horizontal directions ``(vx, vy)``
        (N, R) each of every agent's rays."""
        p, m = jnp.asarray(frames.body_xpos), jnp.asarray(frames.body_xmat)
        ox, oy = p[:, 0], p[:, 1]
        oz = p[:, 2] if self.height is None else jnp.full_like(ox, self.height)
        hx, hy = m[:, 0], m[:, 3]  # the body's x axis in the world
        norm = jnp.sqrt(hx * hx + hy * hy)
        flat = norm > 1e-6
        c = jnp.where(flat, hx / jnp.where(flat, norm, 1.0), 1.0)[:, None]
        s = jnp.where(flat, hy / jnp.where(flat, norm, 1.0), 0.0)[:, None]
        ca, sa = np.cos(self.angles)[None, :], np.sin(self.angles)[None, :]
        return (ox, oy, oz), (c * ca - s * sa, s * ca + c * sa)

    def _distances(self, frames: Frames):
        """(G, N, R) distance along each ray of one env to each visible geom, inf
        where it misses or the geom is the agent's own.  Geoms lead, so that the
        reduction over them runs along contiguous rows, and everything is computed
        per coordinate (XLA:CPU reduces short minor axes poorly)."""
        (ox, oy, oz), (vx, vy) = self.rays(frames)
        gpos = jnp.asarray(frames.geom_xpos)
        gmat = jnp.asarray(frames.geom_xmat)
        dyn, box = self._dyn_slot, self._box_slot
        pos = jnp.asarray(self._static_pos)
        if len(self.dynamic_geoms):
            pos = jnp.where((dyn >= 0)[:, None], gpos[np.maximum(dyn, 0)], pos)
        # offsets from each geom's centre to each agent's lidar, (G, N, 1) per axis
        dx = (ox[None, :] - pos[:, 0:1])[..., None]
        dy = (oy[None, :] - pos[:, 1:2])[..., None]
        dz = (oz[None, :] - pos[:, 2:3])[..., None]
        vx3, vy3 = vx[None], vy[None]  # (1, N, R)
        ts = []
        k = self.n_spheres
        if k:
            r = self._size[:k, 0, None, None]
            ex, ey, ez = dx[:k], dy[:k], dz[:k]
            b = ex * vx3 + ey * vy3  # (S, N, R)
            cc = ex * ex + ey * ey + ez * ez - r * r
            disc = b * b - cc
            sq = jnp.sqrt(jnp.maximum(disc, 0.0))
            near, far = -b - sq, -b + sq
            t = jnp.where(near >= 0, near, far)
            ts.append(jnp.where((disc >= 0) & (t >= 0), t, jnp.inf))
        if len(self.geoms) > k:
            mat = jnp.asarray(self._static_mat[k:])
            if len(self.dynamic_boxes):
                slot = box[k:]
                mat = jnp.where((slot >= 0)[:, None], gmat[np.maximum(slot, 0)], mat)
            mat = mat[:, :, None, None]  # (B, 9, 1, 1)
            half = self._size[k:, :, None, None]
            ex, ey, ez = dx[k:], dy[k:], dz[k:]
            lo = hi = None
            inside = True
            static = self._static_mat[k:]
            for a in range(3):  # slabs along the box's own axes
                # local coordinate a = column a of the world-from-box matrix . offset
                ra0, ra1, ra2 = mat[:, a], mat[:, 3 + a], mat[:, 6 + a]
                p = ex * ra0 + ey * ra1 + ez * ra2  # (B, N, 1)
                if not len(self.dynamic_boxes) and not np.any(static[:, [a, 3 + a]]):
                    # a vertical axis of every box (walls): horizontal rays never
                    # cross its faces, they start between them or miss
                    inside = inside & (jnp.abs(p) <= half[:, a])
                    continue
                v = vx3 * ra0 + vy3 * ra1  # (B, N, R): rays are horizontal
                v = jnp.where(jnp.abs(v) < _TINY, _TINY, v)
                t1, t2 = (-half[:, a] - p) / v, (half[:, a] - p) / v
                a_lo, a_hi = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
                lo = a_lo if lo is None else jnp.maximum(lo, a_lo)
                hi = a_hi if hi is None else jnp.minimum(hi, a_hi)
            t = jnp.where(lo >= 0, lo, hi)
            ts.append(jnp.where(inside & (lo <= hi) & (hi >= 0), t, jnp.inf))
        if not ts:
            return jnp.full((1, len(self.bodies), self.n_rays), jnp.inf)
        t = jnp.concatenate(ts, 0) if len(ts) > 1 else ts[0]
        return jnp.where(self._own.T[:, :, None], jnp.inf, t)

    def cast(self, frames: Frames) -> Reading:
        """Distance to, and index (into :attr:`geoms`) of, the first visible geom
        along each ray of one env."""
        t = self._distances(frames)
        labels = np.arange(t.shape[0], dtype=np.int32)
        return Reading(jnp.min(t, 0).astype(jnp.float32), _first(t, labels, -1)[1])

    def read(self, frames: Frames):
        """One env's observation block (N, :attr:`dim`): normalised ranges, then class
        ids (see the module docs).  With classes, the ranges lose their lowest 3
        mantissa bits or so to the class (:func:`_first`: a relative 2**-20)."""
        t = self._distances(frames)
        if self.classes:
            labels = self.geom_class if len(self.geoms) else np.zeros(1, np.int32)
            dist, cls = _first(t, labels, 0)
        else:
            dist = jnp.min(t, 0)
        within = dist <= self.max_range
        ranges = jnp.where(within, dist / self.max_range, 1.0).astype(jnp.float32)
        if not self.classes:
            return ranges
        return jnp.concatenate([ranges, jnp.where(within, cls, 0).astype(jnp.float32)], -1)


def _first(t, labels: np.ndarray, none: int):
    """``(dist, label)`` (N, R) each of the nearest geom along each ray of
    distances ``t`` (G, N, R; non-negative or inf): its distance (inf for none)
    and its label of ``labels`` (G,), ``none`` where every distance is inf.

    One float min, as for the distances alone: a distance's float32 bits with the
    label in their lowest ``b`` bits (``b`` = the bit length of the largest label)
    order like the distance, so the minimum holds the nearest geom's label and its
    distance rounded down by a relative 2**(b - 23) at most (distances that close
    rank as ties).  An argmin, or a min and a second reduction for the label,
    cost XLA:CPU two to three times as much: it recomputes the distances for each
    reduction."""
    labels = np.asarray(labels, np.int32)
    low = (1 << max(int(labels.max(initial=0)), 1).bit_length()) - 1
    bits = jax.lax.bitcast_convert_type(jnp.minimum(t, _MISS).astype(jnp.float32), jnp.int32)
    key = jax.lax.bitcast_convert_type((bits & ~low) | labels[:, None, None], jnp.float32)
    kmin = jax.lax.bitcast_convert_type(jnp.min(key, 0), jnp.int32)
    dist = jax.lax.bitcast_convert_type(kmin & ~low, jnp.float32)
    hit = dist < _MISS / 2  # (a miss keeps about 1e30: its low bits hold a label)
    return jnp.where(hit, dist, jnp.inf), jnp.where(hit, kmin & low, none).astype(jnp.int32)
