"""Record episodes of one env to a Rerun ``.rrd`` file (``pip install rerun-sdk``).

Rerun is optional: it is imported when a recording is created, never when
:mod:`mjmarl` is imported; without it :class:`RerunSink` raises an
``ImportError`` saying ``pip install rerun-sdk``.

**Files.**  A recording streams into a temporary file next to ``path``
(``.<name>.<random>.tmp.rrd``, see :mod:`mjmarl.util.atomic`) and is renamed onto
``path`` (``os.replace``, atomic) by ``close()``.  ``close(ok=False)``, or an
exception inside a ``with`` block, deletes the temporary file and leaves
whatever was at ``path`` untouched.  A path that cannot be written (missing
directory, no permission, a directory) fails in the constructor with an
``OSError`` naming it, before any file exists.  If the process is killed (or
the sink is never closed), only the temporary file is left behind.

**Entity layout** (``root`` = ``"world"``; names are sanitised: every character
outside ``[A-Za-z0-9_.-]`` becomes ``_``, so body ``robot0/base`` is
``world/robot0_base``; see :func:`body_entity_paths`, :func:`geom_entity_paths`):

=====================================  ============================================
entity                                 content
=====================================  ============================================
``/``                                  ``ViewCoordinates`` right-handed, Z up (static)
``meta``                               ``TextDocument`` (markdown, static): mjmarl,
                                       mujoco and rerun versions, task, env index,
                                       control dt, the task's full Config as JSON
``world/<body>``                       ``Transform3D`` of every body in the world
                                       frame (translation, quaternion x,y,z,w):
                                       bodies welded to the world once (static),
                                       moving bodies (joints or mocap) on every
                                       step where their pose changed
``world/<body>/<geom>``                the geom in its body's frame: ``Boxes3D``
                                       (box; plane as a 1 mm slab whose top is the
                                       plane), ``Ellipsoids3D`` (sphere,
                                       ellipsoid), ``Cylinders3D``, ``Capsules3D``,
                                       ``Mesh3D`` (mesh, height field), solid fill,
                                       colour from the task's ``Visual``; logged
                                       with the first frame, then again (colour
                                       only) where the colour changes
``markers/<name>``                     the ``Visual``'s markers (world frame):
                                       ``Ellipsoids3D`` / ``Boxes3D`` /
                                       ``Cylinders3D``
``agents/<agent>/reward``              ``Scalars``: reward of the step
``agents/<agent>/return``              ``Scalars``: return of the episode so far
                                       (for the step that ends an episode, the
                                       finished episode's return)
``agents/<agent>/action/<k>``          ``Scalars``: action channel ``k`` (0, 1, ...;
                                       ``discrete`` for Discrete action modes)
``agents/<agent>/reward_terms/<term>`` ``Scalars``: the named reward terms
``events``                             ``TextLog``: task events as the task's
                                       ``event_text`` reads them ("robot_1 picked
                                       item 3", "target 2 covered", or generically
                                       "<event>: entity indices [...]"), episode
                                       starts and ends
``camera``                             ``EncodedImage`` (JPEG) of ``frame``, only
                                       with ``log_video=True``
``lidar/<agent>``                      ``LineStrips3D`` (world frame), only when the
                                       task has a lidar: one 2-point strip per
                                       ray, from the lidar to its first hit (or
                                       to ``lidar_range``), coloured by the class
                                       it hit (``overlay.CLASS_COLOURS``, grey:
                                       nothing); every step, cast at the logged
                                       frame's pose
``agents/<agent>/camera/rgb``          only when the task has a camera, every
                                       step, the images of the observation (of
                                       the logged frame's state): ``Image`` (RGB
                                       u8, H x W), as the observation holds it
``agents/<agent>/camera/depth``        ``DepthImage`` (float32 H x W, the
                                       observation's distance / ``camera_far``,
                                       ``meter = 1 / camera_far``)
``agents/<agent>/camera/segmentation`` ``SegmentationImage`` (u8 class ids), with
                                       a static ``AnnotationContext`` naming the
                                       classes (``CLASS_COLOURS``)
=====================================  ============================================

**Timelines.**  ``step`` (sequence) counts simulated steps over the whole
recording, across episodes: the first ``reset`` is step 0, the k-th ``step``
call is step k (one row per simulated step; a later manual ``reset`` takes a
step index of its own).  ``sim_time`` (duration) is ``step * control_dt``
seconds.  Poses, colours and markers are logged only when they change
(Rerun's latest-at semantics carry them forward); the scalars on every step.
Scalars and poses are buffered and sent as columns (``send_columns``) every
``buffer_steps`` steps and on ``close``, on ``step`` and ``sim_time`` only;
everything else also carries Rerun's ``log_time``.

At a step where the env's episode ended, the frame (poses, colours, markers)
is that of ``info["final_state"]``, the state the step reached before the
engine's auto-reset, so the last frame of every episode is recorded; the new
episode's first frame is not (the next step moves on from it).  The ``events``
log says where each episode ended and started.

**Visibility.**  A geom or marker whose alpha is 0 is not drawn: it is not
logged (or is cleared with ``rr.Clear`` when it was visible before) and is
logged again, complete, when its alpha becomes positive.  Other alphas are
passed to Rerun, which draws solid shapes translucent.  Geoms of every group
are logged, including collision geoms that MuJoCo's renderer hides by default.
Geoms without a Rerun counterpart (SDF) are skipped.  A geom's colour is the
``Visual``'s colour; where that equals the model's own ``geom_rgba``, MuJoCo's
rule applies: a geom with a material and the default rgba (0.5, 0.5, 0.5, 1)
takes the material's rgba.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path

import mujoco
import numpy as np

from mjmarl.tasks.visual import Marker, Visual, env_slice
from mjmarl.util.atomic import commit, discard, temp_path
from mjmarl.viz.overlay import CLASS_COLOURS

_INSTALL = "Rerun recordings need the rerun-sdk package: pip install rerun-sdk"
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)
_G = mujoco.mjtGeom


def import_rerun():
    """The ``rerun`` module, or ImportError saying how to install it."""
    try:
        import rerun
    except ImportError as e:
        raise ImportError(_INSTALL) from e
    return rerun


# ------------------------------------------------------------------ files


class RrdFile:
    """A ``RecordingStream`` saving to ``path`` atomically (see the module docs).

    ``rec`` is the stream (not Rerun's global one).  ``close(ok=True)`` flushes
    it and renames the temporary file onto ``path``; ``close(ok=False)`` deletes
    the temporary file.  Usable as a context manager (an exception discards).
    """

    def __init__(self, path, app_id: str, *, blueprint=None, recording_id: str | None = None):
        rr = import_rerun()
        self.path = Path(os.fspath(path))
        self.tmp = temp_path(self.path)  # OSError naming path if it cannot be written
        self.closed = False
        try:
            self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
            self.rec.save(str(self.tmp), default_blueprint=blueprint)
        except BaseException:
            discard(self.tmp)
            self.closed = True
            raise

    def close(self, ok: bool = True) -> None:
        """Finish the file: rename it onto ``path`` (``ok``) or delete it. Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self.rec.flush()
            self.rec.disconnect()
            if ok:
                commit(self.tmp, self.path)
        finally:
            discard(self.tmp)

    def __enter__(self) -> RrdFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


# ------------------------------------------------------------------ names


def check_final_images(env, what: str) -> None:
    """ValueError unless ``env``'s steps give the images of the frame each step
    reached: a camera env made with ``final_images=False`` has none in
    ``info["final_obs"]``, so a recording of it would show an episode's last step as
    the next episode's first frame."""
    if getattr(env.task, "camera", None) is not None and not getattr(env, "final_images", True):
        raise ValueError(
            f"{what} needs the camera images of the frame each step reached "
            '(info["final_obs"]), and this env was made with final_images=False; '
            "record with an env made with final_images=True (the default)"
        )


def entity_part(name: str, fallback: str) -> str:
    """``name`` as one entity-path part: characters outside [A-Za-z0-9_.-] become ``_``."""
    part = re.sub(r"[^A-Za-z0-9_.\-]", "_", name or "") or fallback
    if part.startswith("__") or part in (".", ".."):  # reserved by Rerun
        part = "x" + part
    return part


def _unique(names: list[str]) -> list[str]:
    """``names`` with repeats suffixed ``_1``, ``_2`` ... (never clashing with another)."""
    taken = set(names)
    used: set[str] = set()
    out = []
    for n in names:
        m, k = n, 0
        while m in used or (m != n and m in taken):
            k += 1
            m = f"{n}_{k}"
        used.add(m)
        out.append(m)
    return out


def body_entity_paths(model: mujoco.MjModel, root: str = "world") -> list[str]:
    """Entity path of every body (index = body id): ``<root>/<sanitised name>``."""
    parts = [entity_part(model.body(b).name, f"body{b}") for b in range(model.nbody)]
    return [f"{root}/{p}" for p in _unique(parts)]


def geom_entity_paths(model: mujoco.MjModel, root: str = "world") -> list[str]:
    """Entity path of every geom (index = geom id): ``<body path>/<geom name>``.

    The geom's name loses its body's attach prefix (``robot0/body_vis`` of body
    ``robot0/base`` is ``world/robot0_base/body_vis``).
    """
    bodies = body_entity_paths(model, root)
    names: list[list[str]] = [[] for _ in range(model.nbody)]
    ids: list[list[int]] = [[] for _ in range(model.nbody)]
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        name = model.geom(g).name
        bname = model.body(b).name
        prefix = bname[: bname.rfind("/") + 1]
        if prefix and name.startswith(prefix) and len(name) > len(prefix):
            name = name[len(prefix) :]
        names[b].append(entity_part(name, f"geom{g}"))
        ids[b].append(g)
    out = [""] * model.ngeom
    for b in range(model.nbody):
        for g, n in zip(ids[b], _unique(names[b]), strict=True):
            out[g] = f"{bodies[b]}/{n}"
    return out


def _xyzw(q_wxyz) -> np.ndarray:
    q = np.asarray(q_wxyz, np.float32)
    return q[[1, 2, 3, 0]]


def _u8(rgba) -> np.ndarray:
    return np.round(np.clip(np.asarray(rgba, np.float64), 0.0, 1.0) * 255).astype(np.uint8)


def effective_rgba(model: mujoco.MjModel, geom_rgba=None) -> np.ndarray:
    """(ngeom, 4) colours as MuJoCo draws them (see the module docs).

    ``geom_rgba`` (a task's ``Visual.geom_rgba``) defaults to the model's.
    """
    rgba = np.array(model.geom_rgba if geom_rgba is None else geom_rgba, np.float32)
    if rgba.shape != (model.ngeom, 4):
        raise ValueError(f"geom_rgba must have shape ({model.ngeom}, 4), got {rgba.shape}")
    mat = np.asarray(model.geom_matid)
    same = np.all(rgba == model.geom_rgba, axis=1)
    default = np.all(np.asarray(model.geom_rgba) == _DEFAULT_RGBA, axis=1)
    use = (mat >= 0) & same & default
    if use.any():
        rgba[use] = model.mat_rgba[mat[use]]
    return rgba


# ------------------------------------------------------------------ shapes


@dataclasses.dataclass(frozen=True)
class _Shape:
    """A Rerun shape without colour: ``kind`` names the archetype, ``fields`` its data."""

    kind: str  # box | ellipsoid | cylinder | capsule | mesh
    fields: dict


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.zeros_like(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(norm > 0, norm, 1.0)).astype(np.float32)


def _mesh(v: np.ndarray, f: np.ndarray, pos, rot) -> _Shape:
    v = (v.astype(np.float64) @ rot.T + pos).astype(np.float32)
    f = f.astype(np.uint32)
    return _Shape(
        "mesh",
        dict(vertex_positions=v, triangle_indices=f, vertex_normals=_vertex_normals(v, f)),
    )


def _hfield(model: mujoco.MjModel, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of the top surface of height field ``h`` (geom frame)."""
    nrow, ncol = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
    rx, ry, top, _ = (float(x) for x in model.hfield_size[h])
    adr = int(model.hfield_adr[h])
    z = np.asarray(model.hfield_data[adr : adr + nrow * ncol], np.float64).reshape(nrow, ncol)
    x = np.linspace(-rx, rx, ncol)
    y = np.linspace(-ry, ry, nrow)
    gx, gy = np.meshgrid(x, y)  # (nrow, ncol): row r is y[r]
    v = np.stack([gx.ravel(), gy.ravel(), (z * top).ravel()], -1)
    r, c = np.meshgrid(np.arange(nrow - 1), np.arange(ncol - 1), indexing="ij")
    a = (r * ncol + c).ravel()
    f = np.concatenate(
        [np.stack([a, a + 1, a + ncol + 1], -1), np.stack([a, a + ncol + 1, a + ncol], -1)]
    )
    return v, f


def geom_shape(model: mujoco.MjModel, g: int) -> _Shape | None:
    """Geom ``g`` as a Rerun shape in its body's frame, or None (SDF, unknown types)."""
    t = int(model.geom_type[g])
    size = np.asarray(model.geom_size[g], np.float64)
    pos = np.asarray(model.geom_pos[g], np.float64)
    quat = np.asarray(model.geom_quat[g], np.float64)
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, quat)
    rot = rot.reshape(3, 3)
    place = dict(centers=[pos.astype(np.float32)], quaternions=[_xyzw(quat)])
    if t == _G.mjGEOM_BOX:
        return _Shape("box", dict(half_sizes=[size.astype(np.float32)], **place))
    if t == _G.mjGEOM_PLANE:
        ext = 2.0 * max(float(model.stat.extent), 1.0)  # size 0: an infinite plane
        sx, sy = (float(s) if s > 0 else ext for s in size[:2])
        thick = 0.0005
        center = pos - rot[:, 2] * thick  # the slab's top face is the plane
        return _Shape(
            "box",
            dict(
                half_sizes=[[sx, sy, thick]],
                centers=[center.astype(np.float32)],
                quaternions=[_xyzw(quat)],
            ),
        )
    if t == _G.mjGEOM_SPHERE:
        return _Shape("ellipsoid", dict(half_sizes=[[size[0]] * 3], **place))
    if t == _G.mjGEOM_ELLIPSOID:
        return _Shape("ellipsoid", dict(half_sizes=[size.astype(np.float32)], **place))
    if t == _G.mjGEOM_CYLINDER:
        return _Shape("cylinder", dict(lengths=[2 * size[1]], radii=[size[0]], **place))
    if t == _G.mjGEOM_CAPSULE:
        # Rerun's capsule runs from its origin to +length along its z axis
        start = pos - rot[:, 2] * size[1]
        return _Shape(
            "capsule",
            dict(
                lengths=[2 * size[1]],
                radii=[size[0]],
                translations=[start.astype(np.float32)],
                quaternions=[_xyzw(quat)],
            ),
        )
    if t == _G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        va, vn = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        fa, fnum = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        v = np.asarray(model.mesh_vert[va : va + vn])
        f = np.asarray(model.mesh_face[fa : fa + fnum])
        return _mesh(v, f, pos, rot)
    if t == _G.mjGEOM_HFIELD:
        v, f = _hfield(model, int(model.geom_dataid[g]))
        return _mesh(v, f, pos, rot)
    return None


def marker_shape(m: Marker) -> _Shape:
    """A :class:`~mjmarl.tasks.visual.Marker` as a Rerun shape in the world frame."""
    pos = [np.asarray(m.pos, np.float32)]
    size = np.asarray(m.size, np.float32)
    if m.shape == "sphere":
        return _Shape("ellipsoid", dict(half_sizes=[[size[0]] * 3], centers=pos))
    if m.shape == "box":
        return _Shape("box", dict(half_sizes=[size], centers=pos))
    if m.shape == "cylinder":
        return _Shape("cylinder", dict(lengths=[2 * size[1]], radii=[size[0]], centers=pos))
    raise ValueError(f"marker {m.name!r}: unknown shape {m.shape!r} (sphere, box or cylinder)")


def _primitive_archetype(kind: str):
    """The Rerun archetype class of a primitive shape kind (not a mesh)."""
    rr = import_rerun()
    return {
        "box": rr.Boxes3D,
        "ellipsoid": rr.Ellipsoids3D,
        "cylinder": rr.Cylinders3D,
        "capsule": rr.Capsules3D,
    }[kind]


def _archetype(shape: _Shape, rgba_u8: np.ndarray):
    """The complete archetype of ``shape`` in colour ``rgba_u8``."""
    rr = import_rerun()
    solid = rr.components.FillMode.Solid
    if shape.kind == "mesh":
        return rr.Mesh3D(**shape.fields, albedo_factor=rgba_u8)
    cls = _primitive_archetype(shape.kind)
    return cls(**shape.fields, colors=[rgba_u8], fill_mode=solid)


def _recolour(shape: _Shape, rgba_u8: np.ndarray):
    """A partial update of ``shape``'s entity: its colour only."""
    rr = import_rerun()
    if shape.kind == "mesh":
        return rr.Mesh3D.from_fields(albedo_factor=rgba_u8)
    cls = _primitive_archetype(shape.kind)
    return cls.from_fields(colors=[rgba_u8])


def _static_body_poses(model: mujoco.MjModel):
    """(ids, xpos, xquat) of the bodies welded to the world (not the world body)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    ids = [b for b in range(1, model.nbody) if model.body_weldid[b] == 0]
    return ids, data.xpos, data.xquat


def moving_bodies(model: mujoco.MjModel) -> np.ndarray:
    """Ids of bodies that can move: not welded to the world (joints or mocap)."""
    return np.array([b for b in range(1, model.nbody) if model.body_weldid[b] != 0], np.int32)


def log_model_geometry(
    rec, model: mujoco.MjModel, root: str = "world", *, rgba=None, data=None
) -> list[str | None]:
    """Log the scene of ``model`` once, as static data, to the RecordingStream ``rec``.

    Every geom with alpha > 0 goes to ``<root>/<body>/<geom>`` in its body's
    frame, with its colour (``rgba``: (ngeom, 4) overrides, e.g. a task's
    ``Visual.geom_rgba``); bodies welded to the world get their static
    ``Transform3D`` at ``<root>/<body>``, and with ``data`` (an ``MjData`` after
    ``mj_forward``) the moving bodies too, at their pose in ``data``.  Static
    data cannot be changed later: recordings of episodes use
    :class:`RerunSink`, which logs the same layout on its timelines.
    Returns the entity path of every geom (None for skipped ones).
    """
    rr = import_rerun()
    colours = effective_rgba(model, rgba)
    bodies = body_entity_paths(model, root)
    paths = geom_entity_paths(model, root)
    rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    ids, xpos, xquat = _static_body_poses(model)
    if data is not None:
        ids = list(range(1, model.nbody))
        xpos, xquat = data.xpos, data.xquat
    for b in ids:
        rec.log(
            bodies[b],
            rr.Transform3D(translation=xpos[b], quaternion=_xyzw(xquat[b])),
            static=True,
        )
    out: list[str | None] = []
    for g in range(model.ngeom):
        shape = geom_shape(model, g)
        if shape is None or colours[g, 3] <= 0:
            out.append(None)
            continue
        rec.log(paths[g], _archetype(shape, _u8(colours[g])), static=True)
        out.append(paths[g])
    return out


# ------------------------------------------------------------------ events


def event_lines(event_text: dict, events: dict, agent_names: list[str]) -> list[str]:
    """Text lines of one env's events (``name -> array``; entries != 0 happened).

    ``event_text`` is the task's :attr:`~mjmarl.tasks.Task.event_text`; events it
    does not describe read generically."""
    lines = []
    for name in sorted(events):
        a = np.asarray(events[name])
        hits = np.argwhere(a != 0)
        if not len(hits):
            continue
        spec = event_text.get(name)
        if spec is not None and a.ndim == len(spec[0]):
            axes, template = spec
            for idx in hits:
                i = [int(x) for x in idx]
                agent = agent_names[i[0]] if axes and axes[0] == "agent" else ""
                text = template.format(*i, agent=agent)
                if a.dtype != bool and a[tuple(i)] != 1:
                    text += f" (x{a[tuple(i)]})"
                lines.append(text)
            continue
        if a.ndim == 0:
            text = name
        elif a.ndim == 1:
            text = f"{name}: entity indices {[int(i[0]) for i in hits]}"
        else:
            text = f"{name}: entity indices {[tuple(map(int, i)) for i in hits]}"
        if a.dtype != bool:
            counts = [a[tuple(i)].item() for i in hits] if a.ndim else [a.item()]
            text += f" (counts {counts})"
        lines.append(text)
    return lines


# ------------------------------------------------------------------ the sink


def _jsonable(x):
    if isinstance(x, (tuple, list)):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return str(x)


def _config_dict(cfg) -> dict:
    if dataclasses.is_dataclass(cfg):
        return _jsonable(dataclasses.asdict(cfg))
    return _jsonable(dict(vars(cfg))) if hasattr(cfg, "__dict__") else {"config": str(cfg)}


class RerunSink:
    """Records env ``env_index`` of a :class:`~mjmarl.engine.BatchEnv` to ``path``.

    Usage::

        with RerunSink(env, "episode.rrd") as sink:
            state, obs = env.reset(key)
            sink.reset(state)
            for _ in range(T):
                state, obs, reward, term, trunc, info = env.step(state, actions)
                sink.step(state, actions, reward, info)

    ``blueprint``: True sends the default layout (3D view left, reward and
    return plots right, the event log below); a ``rerun.blueprint.Blueprint``
    is sent instead; False sends none.  ``log_video``: log the ``frame``
    passed to :meth:`step` / :meth:`reset` as JPEG (``jpeg_quality``) at
    ``camera``; without it frames are ignored.  ``meta``: extra key/values for
    the ``meta`` document (preset name, seed, policy ...).  ``buffer_steps``:
    how many steps of scalars and poses are buffered before they are sent
    (:meth:`flush`).  ``path`` that cannot be written raises ``OSError`` here.
    The entities and timelines are described in the module docs.
    """

    def __init__(
        self,
        env,
        path,
        env_index: int = 0,
        *,
        app_id: str = "mjmarl",
        blueprint=True,
        log_video: bool = False,
        meta: dict | None = None,
        jpeg_quality: int = 85,
        buffer_steps: int = 256,
    ):
        rr = import_rerun()
        check_final_images(env, "RerunSink")
        if not isinstance(env_index, (int, np.integer)) or not 0 <= env_index < env.num_envs:
            raise ValueError(f"env_index must be in 0..{env.num_envs - 1}, got {env_index!r}")
        self.env = env
        self.task = env.task
        self.model: mujoco.MjModel = env.task.model
        self.env_index = int(env_index)
        self.log_video = bool(log_video)
        self.jpeg_quality = int(jpeg_quality)
        if not isinstance(buffer_steps, (int, np.integer)) or buffer_steps < 1:
            raise ValueError(f"buffer_steps must be a positive int, got {buffer_steps!r}")
        self.buffer_steps = int(buffer_steps)
        self.root = "world"
        self.agent_names = list(env.task.agent_names)
        self.dt = float(env.task.control_dt)
        if blueprint is True:
            bp = self.default_blueprint()
        elif blueprint is False or blueprint is None:
            bp = None
        else:
            bp = blueprint
        self.file = RrdFile(path, app_id, blueprint=bp)
        self.path = self.file.path
        self.rec = self.file.rec
        try:
            self._setup(rr, meta)
        except BaseException:
            self.file.close(ok=False)
            raise

    # ------------------------------------------------------------ setup
    def default_blueprint(self):
        """3D view on the left, reward/return plots on the right, the event log below."""
        rrb = import_rerun().blueprint
        right = [
            rrb.TimeSeriesView(
                name="reward", contents=[f"/agents/{a}/reward" for a in self.agent_names]
            ),
            rrb.TimeSeriesView(
                name="return", contents=[f"/agents/{a}/return" for a in self.agent_names]
            ),
        ]
        if self.log_video:
            right.append(rrb.Spatial2DView(name="camera", origin="/camera"))
        cam = getattr(self.task, "camera", None)
        if cam is not None:  # a tab per image entry: a grid of the agents' views
            tabs = [
                rrb.Grid(
                    *(
                        rrb.Spatial2DView(name=a, origin=f"/{self.camera_path(a, kind)}")
                        for a in self.agent_names
                    ),
                    name=kind,
                )
                for kind in cam.spaces
            ]
            right.append(rrb.Tabs(*tabs, name="cameras"))
        contents = ["/world/**", "/markers/**"]
        if getattr(self.task, "lidar", None) is not None:
            contents.append("/lidar/**")
        scene = rrb.Spatial3DView(name="scene", origin="/", contents=contents)
        top = rrb.Horizontal(scene, rrb.Vertical(*right), column_shares=[3, 2])
        return rrb.Blueprint(
            rrb.Vertical(top, rrb.TextLogView(name="events", origin="/events"), row_shares=[4, 1])
        )

    def _setup(self, rr, meta) -> None:
        from mjmarl import __version__

        model = self.model
        self.rec.send_recording_name(f"{self.task.name} env {self.env_index}")
        info = {
            "mjmarl": __version__,
            "mujoco": mujoco.__version__,
            "rerun-sdk": rr.__version__,
            "task": self.task.name,
            "env_index": self.env_index,
            "num_envs": self.env.num_envs,
            "n_agents": self.env.n_agents,
            "agents": self.agent_names,
            "control_dt": self.dt,
            **({k: _jsonable(v) for k, v in meta.items()} if meta else {}),
        }
        cfg = json.dumps(_config_dict(self.task.cfg), indent=2, sort_keys=True)
        lines = ["# mjmarl recording", ""]
        lines += [f"- **{k}**: {json.dumps(_jsonable(v))}" for k, v in info.items()]
        lines += ["", f"## Config ({type(self.task.cfg).__name__})", "", "```json", cfg, "```"]
        self.rec.log(
            "meta", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True
        )
        self.rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.body_paths = body_entity_paths(model, self.root)
        self.geom_paths = geom_entity_paths(model, self.root)
        self.shapes = [geom_shape(model, g) for g in range(model.ngeom)]
        ids, xpos, xquat = _static_body_poses(model)
        for b in ids:
            self.rec.log(
                self.body_paths[b],
                rr.Transform3D(translation=xpos[b], quaternion=_xyzw(xquat[b])),
                static=True,
            )
        self.moving = moving_bodies(model)
        self.data = mujoco.MjData(model)
        self._visual = getattr(self.task, "visual", None)
        # last logged pose (x, y, z, qw, qx, qy, qz) of each moving body; NaN: none yet
        self._pose = np.full((len(self.moving), 7), np.nan, np.float32)
        # columns waiting for send_columns: (step, {name: (N,) values}) and
        # (step, changed (M,), poses (M, 7)) rows
        self._scalar_rows: list[tuple[int, dict]] = []
        self._pose_rows: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._geom_rgba: list[np.ndarray | None] = [None] * model.ngeom
        self._rgba = np.full((model.ngeom, 4), -1, np.int16)  # last colours seen (u8)
        self._markers: dict[str, tuple] = {}
        self._step = -1
        self._episode = 0
        self._t: int | None = None
        self.camera = getattr(self.task, "camera", None)
        if self.camera is not None:
            self._log_camera_setup(rr)
        self.lidar = getattr(self.task, "lidar", None)
        if self.lidar is not None:
            import jax

            self._cast = jax.jit(self.lidar.cast)

    # ------------------------------------------------------------ API
    @property
    def current_step(self) -> int:
        """The ``step`` index of the last logged frame (-1 before the first)."""
        return self._step

    def reset(self, state, frame=None, obs=None) -> None:
        """Log the first frame of an episode (the first call is step 0); ``obs``
        (the observation ``env.reset`` returned) gives a camera task's images."""
        self._check_open()
        if self._t is not None and self._t > 0:
            self._text(f"episode {self._episode} abandoned after {self._t} steps (reset)")
            self._episode += 1
        self._set_time(self._step + 1)
        i = self.env_index
        self._t = int(np.asarray(state.t)[i])
        self._text(f"episode {self._episode} started")
        self._log_frame(state)
        if frame is not None:
            self._log_image(frame)
        if obs is not None:
            self._log_cameras(obs)

    def step(self, state, actions, reward, info, frame=None, obs=None) -> None:
        """Log one step: ``state``, ``reward``, ``info`` as returned by ``env.step``.

        ``actions`` is the array passed to ``env.step`` (batched, or env
        ``env_index``'s alone); ``reward`` likewise; ``frame`` an (H, W, 3)
        uint8 image, logged with ``log_video=True``.  The frame logged is
        ``state``'s, or ``info["final_state"]``'s where the episode ended.  A
        camera task's images are those of ``info["final_obs"]`` (the state the
        step reached, as the frame), else of ``obs`` where given.
        """
        self._check_open()
        if self._t is None:
            raise RuntimeError("RerunSink.step before reset: call sink.reset(state) first")
        i, n = self.env_index, self.env.n_agents
        act = self._one(actions, self.env.action_shape, "actions")
        rew = self._one(reward, (self.env.num_envs, n), "reward").astype(np.float64)
        ret = np.asarray(info.get("episode_return", state.ret))[i]
        done = bool(np.asarray(info["done"])[i]) if "done" in info else False
        self._set_time(self._step + 1)
        self._t += 1
        values = {"reward": rew, "return": np.asarray(ret, np.float64)}
        if self.env.discrete:
            values["action/discrete"] = np.asarray(act, np.float64)
        else:
            for k in range(act.shape[-1]):
                values[f"action/{k}"] = np.asarray(act[:, k], np.float64)
        for term, v in info.get("reward_terms", {}).items():
            values[f"reward_terms/{entity_part(term, 'term')}"] = np.asarray(v, np.float64)[i]
        self._scalar_rows.append((self._step, values))
        events = {k: np.asarray(v)[i] for k, v in info.get("events", {}).items()}
        for line in event_lines(self.task.event_text, events, self.agent_names):
            self._text(line)
        if done:
            why = "max_steps reached" if self._t >= self.task.max_steps else "terminated"
            pairs = zip(self.agent_names, ret, strict=True)
            rets = ", ".join(f"{a}={float(r):.4g}" for a, r in pairs)
            self._text(
                f"episode {self._episode} ended after {self._t} steps ({why}); "
                f"return {rets}; team {float(np.sum(ret)):.4g}"
            )
            self._episode += 1
            self._t = int(np.asarray(state.t)[i])
            self._text(f"episode {self._episode} started")
        self._log_frame(info.get("final_state", state) if done else state)
        if frame is not None:
            self._log_image(frame)
        seen = info.get("final_obs", obs)
        if not isinstance(seen, dict):
            seen = obs
        if seen is not None:
            self._log_cameras(seen)
        if len(self._scalar_rows) >= self.buffer_steps:
            self.flush()

    def flush(self) -> None:
        """Send the buffered scalars and poses (every ``buffer_steps`` steps and on close).

        Scalars and poses are collected over up to ``buffer_steps`` steps and
        sent as columns (``send_columns``), one call per entity instead of one
        per value: the same rows on the same timelines, at a fraction of the cost.
        """
        self._check_open()
        rr = import_rerun()
        if self._scalar_rows:
            steps = np.array([r[0] for r in self._scalar_rows], np.int64)
            names = dict.fromkeys(k for _, d in self._scalar_rows for k in d)
            for name in names:
                have = np.array([name in d for _, d in self._scalar_rows])
                vals = np.stack([d[name] for _, d in self._scalar_rows if name in d])
                for a, agent in enumerate(self.agent_names):
                    self.rec.send_columns(
                        f"agents/{agent}/{name}",
                        indexes=self._indexes(rr, steps[have]),
                        columns=rr.Scalars.columns(scalars=vals[:, a]),
                    )
            self._scalar_rows = []
        if self._pose_rows:
            steps = np.array([r[0] for r in self._pose_rows], np.int64)
            changed = np.stack([r[1] for r in self._pose_rows])
            poses = np.stack([r[2] for r in self._pose_rows])
            for j in np.flatnonzero(changed.any(axis=0)):
                rows = changed[:, j]
                p = poses[rows, j]
                self.rec.send_columns(
                    self.body_paths[self.moving[j]],
                    indexes=self._indexes(rr, steps[rows]),
                    columns=rr.Transform3D.columns(
                        translation=p[:, :3], quaternion=p[:, [4, 5, 6, 3]]
                    ),
                )
            self._pose_rows = []

    def _indexes(self, rr, steps: np.ndarray) -> list:
        return [
            rr.TimeColumn("step", sequence=steps),
            rr.TimeColumn("sim_time", duration=steps * self.dt),
        ]

    def close(self, ok: bool = True) -> None:
        """Finish the recording: rename it onto ``path`` (``ok``) or discard it."""
        if ok and not self.file.closed:
            try:
                self.flush()
            except BaseException:
                self.file.close(ok=False)
                raise
        self.file.close(ok)

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)

    # ------------------------------------------------------------ helpers
    def _check_open(self) -> None:
        if self.file.closed:
            raise RuntimeError(f"RerunSink for {self.path} is closed")

    def _one(self, x, batched_shape, what) -> np.ndarray:
        a = np.asarray(x)
        if a.shape == tuple(batched_shape):
            return a[self.env_index]
        if a.shape == tuple(batched_shape[1:]):
            return a
        raise ValueError(
            f"{what} must have shape {tuple(batched_shape)} (batched) or "
            f"{tuple(batched_shape[1:])} (env {self.env_index} alone), got {a.shape}"
        )

    def _set_time(self, step: int) -> None:
        self._step = step
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("sim_time", duration=step * self.dt)

    def _text(self, line: str) -> None:
        self.rec.log("events", import_rerun().TextLog(line, level="INFO"))

    def _log_image(self, frame) -> None:
        if not self.log_video:
            return
        f = np.asarray(frame)
        if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] not in (3, 4):
            raise ValueError(
                f"frame must be an (H, W, 3) or (H, W, 4) uint8 image, got {f.shape} {f.dtype}"
            )
        rr = import_rerun()
        self.rec.log("camera", rr.Image(f[..., :3]).compress(jpeg_quality=self.jpeg_quality))

    def _log_frame(self, state) -> None:
        i = self.env_index
        data = self.env.physics.to_mjdata(state.phys, i, self.data)
        pose = np.concatenate([data.xpos[self.moving], data.xquat[self.moving]], 1)
        pose = pose.astype(np.float32)
        changed = np.any(pose != self._pose, axis=1)  # NaN (never logged) != anything
        if changed.any():
            self._pose = pose
            self._pose_rows.append((self._step, changed, pose))
        if self._visual is not None:
            vis = self._visual(env_slice(state.task, i), np.asarray(self.env.qpos(state)[i]))
        else:
            vis = Visual(self.model.geom_rgba.copy())
        self._log_colours(effective_rgba(self.model, vis.geom_rgba))
        self._log_markers(vis.markers)
        if self.lidar is not None:
            self._log_lidar(data)

    def camera_path(self, agent: int | str, kind: str) -> str:
        """Entity path of an agent's (index or name) camera image ``kind``."""
        name = self.agent_names[agent] if isinstance(agent, (int, np.integer)) else agent
        return f"agents/{name}/camera/{kind}"

    def _log_camera_setup(self, rr) -> None:
        """Static, with segmentation: the class names and colours of its ids."""
        cam = self.camera
        if "segmentation" in cam.spaces:
            infos = [
                rr.AnnotationInfo(id=k, label=name, color=CLASS_COLOURS[k % len(CLASS_COLOURS)])
                for k, name in enumerate(cam.class_names)
            ]
            for agent in self.agent_names:
                self.rec.log(
                    self.camera_path(agent, "segmentation"),
                    rr.AnnotationContext(infos),
                    static=True,
                )

    def _log_cameras(self, obs) -> None:
        """Each agent's camera images of the observation dict ``obs`` (batched or
        env ``env_index``'s alone) as Rerun images (see the module docs)."""
        cam = self.camera
        if cam is None:
            return
        if not isinstance(obs, dict):
            raise ValueError(
                f"a camera task's observation is a dict of {list(cam.spaces)} and 'state', "
                f"got {type(obs).__name__}"
            )
        rr = import_rerun()
        n = self.env.n_agents
        for kind, (shape, dtype, _, _) in cam.spaces.items():
            if kind not in obs:
                raise ValueError(f"the observation lacks the camera's {kind!r} entry")
            imgs = self._one(obs[kind], (self.env.num_envs, n, *shape), f"obs[{kind!r}]")
            for a, agent in enumerate(self.agent_names):
                img = np.asarray(imgs[a], dtype)
                if kind == "rgb":
                    arch = rr.Image(img, color_model="RGB")
                elif kind == "depth":
                    # values are distance / far: 1 / far of them per metre
                    arch = rr.DepthImage(img[..., 0], meter=1.0 / float(cam.far))
                else:
                    arch = rr.SegmentationImage(img[..., 0])
                self.rec.log(self.camera_path(agent, kind), arch)

    def _log_lidar(self, data: mujoco.MjData) -> None:
        """Each agent's rays at ``data``'s pose as line strips (see the module docs)."""
        rr = import_rerun()
        lidar = self.lidar
        frames = lidar.frames(data.geom_xpos, data.geom_xmat, data.xpos, data.xmat)
        dist, hit = (np.asarray(x) for x in self._cast(frames))
        (ox, oy, oz), (vx, vy) = (tuple(np.asarray(a) for a in p) for p in lidar.rays(frames))
        within = dist <= lidar.max_range
        d = np.where(within, dist, lidar.max_range)
        cls = np.where(within & (hit >= 0), lidar.geom_class[np.maximum(hit, 0)], 0)
        for a, agent in enumerate(self.agent_names):
            start = np.array([ox[a], oy[a], oz[a]], np.float32)
            end = np.stack([ox[a] + d[a] * vx[a], oy[a] + d[a] * vy[a], np.full_like(d[a], oz[a])])
            strips = np.stack([np.broadcast_to(start, (lidar.n_rays, 3)), end.T], 1)
            colours = CLASS_COLOURS[cls[a] % len(CLASS_COLOURS)]
            self.rec.log(f"lidar/{agent}", rr.LineStrips3D(strips, colors=colours))

    def _log_colours(self, rgba: np.ndarray) -> None:
        rr = import_rerun()
        u8 = _u8(rgba)
        for g in np.flatnonzero(np.any(u8 != self._rgba, axis=1)):
            shape = self.shapes[g]
            if shape is None:
                continue
            last = self._geom_rgba[g]
            c = u8[g]
            path = self.geom_paths[g]
            if c[3] == 0:
                if last is not None and last[3] > 0:
                    self.rec.log(path, rr.Clear(recursive=False))
            elif last is None or last[3] == 0:
                self.rec.log(path, _archetype(shape, c))
            else:
                self.rec.log(path, _recolour(shape, c))
            self._geom_rgba[g] = c
        self._rgba = u8

    def _log_markers(self, markers) -> None:
        rr = import_rerun()
        seen = set()
        for m in markers:
            path = "markers/" + "/".join(entity_part(p, "marker") for p in m.name.split("/"))
            if path in seen:
                raise ValueError(f"two markers share the entity {path} (name {m.name!r})")
            seen.add(path)
            c = _u8(m.rgba)
            key = (
                m.shape,
                np.asarray(m.pos, np.float32).tobytes(),
                np.asarray(m.size, np.float32).tobytes(),
                c.tobytes(),
            )
            last = self._markers.get(path)
            if last == key:
                continue
            self._markers[path] = key
            shown = last is not None and _u8_alpha(last) > 0
            if shown and (c[3] == 0 or last[0] != m.shape):
                # hidden now, or another archetype: drop the old components first
                self.rec.log(path, rr.Clear(recursive=False))
            if c[3] <= 0:
                continue
            if shown and last[0] == m.shape and last[2:] == key[2:]:  # it only moved
                cls = _ARCHETYPES[m.shape]
                self.rec.log(path, getattr(rr, cls).from_fields(centers=[m.pos]))
            else:
                self.rec.log(path, _archetype(marker_shape(m), c))
        for path in list(self._markers):
            if path not in seen:  # a marker that disappeared from the Visual
                if _u8_alpha(self._markers[path]) > 0:
                    self.rec.log(path, rr.Clear(recursive=False))
                del self._markers[path]


#: the Rerun archetype of each marker shape
_ARCHETYPES = {"sphere": "Ellipsoids3D", "box": "Boxes3D", "cylinder": "Cylinders3D"}


def _u8_alpha(key: tuple) -> int:
    """Alpha of a marker's change key (its last field is the rgba bytes)."""
    return key[3][3]


__all__ = [
    "RerunSink",
    "RrdFile",
    "body_entity_paths",
    "effective_rgba",
    "entity_part",
    "event_lines",
    "geom_entity_paths",
    "geom_shape",
    "log_model_geometry",
    "marker_shape",
    "moving_bodies",
]
