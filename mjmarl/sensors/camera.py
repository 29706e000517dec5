"""Egocentric cameras: one per agent, mounted in its MJCF body, and their CPU renderer.

**Mount.**  Agent i's body carries ``<camera name="agent{i}_cam" mode="fixed">``
at the front of its chassis, looking along the body's +x axis (ground robots:
forward and slightly down; drones: forward and tilted down, see
:data:`mjmarl.scene.robots.GROUND_CAMERA` / ``DRONE_CAMERA``), with the
configured vertical field of view.  The scene has it only when a task's config
turns the camera on (``SensorConfig.camera``), so other presets are unchanged.

**Images** (:attr:`Camera.spaces`, per agent, HWC, row 0 at the top of the picture):

- ``"rgb"``: uint8 (H, W, 3), what the camera sees in the model's own colours
  (not the colours :meth:`mjmarl.tasks.Task.visual` paints for recordings);
- ``"depth"``: float32 (H, W, 1) in [0, 1]: ``min(z, far) / far``, ``z`` the distance
  along the optical axis to what the pixel sees (1.0 = nothing nearer than ``far``);
- ``"segmentation"``: uint8 (H, W, 1), the class id of what the pixel sees: 0 for
  nothing, the floor and anything the task does not name, then the task's classes
  from 1 in order (:attr:`Camera.class_names`, the lidar's classes).  A class covers
  every geom of the bodies that carry a named geom (e.g. a robot's visual shell as
  well as its collision sphere).

**CPU rendering** (:class:`CpuCameraRenderer`): MuJoCo's OpenGL renderer in one
offscreen context per env batch (EGL: on a machine without a GPU, Mesa's llvmpipe
software rasteriser).  Every image of every env and agent is a tile of one
offscreen buffer: one ``mjr_render`` per tile into its viewport, then one
``mjr_readPixels`` of the whole buffer.  Shadows, reflections and multisampling
are off (on llvmpipe they cost 4-20x the rest of a frame), sites are not drawn
(markers for people; on llvmpipe they tripled a picking frame's cost) and curved
geoms are coarsely tessellated (:data:`QUALITY`).  A frame's cost is per draw call and per
vertex, hardly per pixel: a 256x64 tile costs what a 64x64 one does.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import mujoco
import numpy as np

from mjmarl.scene.robots import camera_name

#: the camera modes and the images each gives
MODES = {"rgb": ("rgb",), "depth": ("depth",), "rgb+depth": ("rgb", "depth")}

#: tessellation of the renderer's spheres, cylinders, capsules (slices, stacks) and
#: planes (quads): llvmpipe transforms every vertex on the CPU, and MuJoCo's default
#: (28, 16, 4) costs about 3x this per frame with no visible difference at 64x64
QUALITY = (8, 4, 1)

#: the cameras' near clipping plane, metres: nothing nearer is drawn
ZNEAR = 0.01

#: the largest offscreen buffer side (pixels) the renderer allocates; more tiles
#: than fit are rendered in several pages
MAX_BUFFER = 2048


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """The agents' cameras (see the module docs); made by :meth:`make`."""

    width: int
    height: int
    fovy: float  # vertical field of view, degrees
    mode: str  # "rgb" | "depth" | "rgb+depth"
    segmentation: bool
    far: float  # m: depth = min(z, far) / far
    cam_ids: np.ndarray  # (N,) int32 MuJoCo camera ids, agent order
    class_names: tuple[str, ...]  # index = class id; 0 is "nothing"
    geom_class: np.ndarray  # (ngeom,) uint8 class id of every geom of the model

    @classmethod
    def make(
        cls,
        model: mujoco.MjModel,
        n_agents: int,
        *,
        mode: str,
        width: int,
        height: int,
        fovy: float,
        segmentation: bool,
        far: float,
        seen: Sequence[tuple[str, Sequence[int]]] = (),
    ) -> Camera:
        """The cameras ``agent0_cam`` ... of a model (mounted by :func:`mount_cameras`);
        ``seen``: ``(class name, geom ids)`` pairs as :meth:`mjmarl.sensors.Lidar.make`
        takes them, the segmentation classes 1, 2, ..."""
        if mode not in MODES:
            raise ValueError(f"camera mode must be one of {tuple(MODES)}, got {mode!r}")
        if not (1 <= width <= 512 and 1 <= height <= 512) or not 0 < fovy < 180 or far <= 0:
            raise ValueError(
                f"camera needs 1 <= width, height <= 512, 0 < fovy < 180 and far > 0, got "
                f"width={width}, height={height}, fovy={fovy}, far={far}"
            )
        ids = []
        for i in range(n_agents):
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name(i))
            if cid < 0:
                raise ValueError(f"the model has no camera {camera_name(i)!r} (mount_cameras)")
            ids.append(cid)
        geom_class = np.zeros(model.ngeom, np.uint8)
        body_class = {}
        for k, (_, gs) in enumerate(seen, start=1):
            for g in gs:
                geom_class[int(g)] = k
                body = int(model.geom_bodyid[int(g)])
                if body != 0:
                    body_class[body] = k
        for g in range(model.ngeom):  # unnamed geoms of a named body share its class
            if geom_class[g] == 0:
                geom_class[g] = body_class.get(int(model.geom_bodyid[g]), 0)
        return cls(
            width=int(width),
            height=int(height),
            fovy=float(fovy),
            mode=mode,
            segmentation=bool(segmentation),
            far=float(far),
            cam_ids=np.asarray(ids, np.int32),
            class_names=("nothing", *(name for name, _ in seen)),
            geom_class=geom_class,
        )

    @property
    def n_agents(self) -> int:
        return len(self.cam_ids)

    @property
    def keys(self) -> tuple[str, ...]:
        """The image entries, in order: "rgb", "depth", "segmentation" as configured."""
        return MODES[self.mode] + (("segmentation",) if self.segmentation else ())

    @property
    def spaces(self) -> dict[str, tuple[tuple[int, ...], type, float, float]]:
        """``{key: (shape, dtype, low, high)}`` of one agent's images (:attr:`keys` order)."""
        h, w = self.height, self.width
        out = {
            "rgb": ((h, w, 3), np.uint8, 0, 255),
            "depth": ((h, w, 1), np.float32, 0.0, 1.0),
            "segmentation": ((h, w, 1), np.uint8, 0, len(self.class_names) - 1),
        }
        return {k: out[k] for k in self.keys}

    def zeros(self, *lead: int) -> dict[str, np.ndarray]:
        """Zero images ``{key: (*lead, H, W, C)}`` (e.g. ``lead = (B, N)``)."""
        return {k: np.zeros(lead + s, d) for k, (s, d, _, _) in self.spaces.items()}


def depth_coefficients(model: mujoco.MjModel) -> tuple[np.float32, np.float32]:
    """``(c, d)`` with ``z = d / (buffer + c)`` the distance along the optical axis of
    a value of MuJoCo's (reversed-Z) depth buffer; the near and far planes are
    ``model.vis.map.znear`` / ``zfar`` times ``model.stat.extent`` (as
    ``mujoco.Renderer`` converts them, in float32 like ``glFrustum``)."""
    extent = model.stat.extent
    znear = np.float32(model.vis.map.znear * extent)
    zfar = np.float32(model.vis.map.zfar * extent)
    c = -(zfar + znear) / (zfar - znear)
    d = -(np.float32(2) * zfar * znear) / (zfar - znear)
    return np.float32(-0.5) * c - np.float32(0.5), np.float32(-0.5) * d


class CpuCameraRenderer:
    """Renders every agent's camera of B MuJoCo states (see the module docs).

    One OpenGL context (``mujoco.GLContext``, EGL headless) and one offscreen buffer
    of ``cols x rows`` tiles per page; :meth:`render` takes the envs' states as
    ``mj_setState`` rows of ``spec`` and returns ``{key: (B, N, H, W, C)}``.
    Not picklable (it holds a GL context): owners rebuild it instead.
    """

    def __init__(self, model: mujoco.MjModel, camera: Camera, num_envs: int):
        self.camera = camera
        self.num_envs = int(num_envs)
        n = camera.n_agents
        w, h = camera.width, camera.height
        tiles = self.num_envs * n
        self.cols = max(1, min(tiles, MAX_BUFFER // w))
        self.rows = max(1, min(-(-tiles // self.cols), MAX_BUFFER // h))
        self.per_page = self.cols * self.rows
        # a segmentation pass renders into a second band above the colour tiles
        self.bands = 2 if camera.segmentation else 1
        buf_w, buf_h = self.cols * w, self.rows * h * self.bands
        self.model = model = copy.copy(model)  # own visual settings; physics untouched
        model.vis.global_.offwidth = max(buf_w, 1)
        model.vis.global_.offheight = max(buf_h, 1)
        model.vis.quality.offsamples = 0  # no multisampling
        q = model.vis.quality
        q.numslices, q.numstacks, q.numquads = QUALITY
        # near plane at ZNEAR metres (MuJoCo's default is 1 % of the model's extent,
        # 12 cm in picking-4ag: a robot close ahead would be cut open)
        model.vis.map.znear = ZNEAR / model.stat.extent
        self.data = mujoco.MjData(model)
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0  # sites mark frames for people, not for agents
        self.scene = mujoco.MjvScene(model, maxgeom=max(model.ngeom + 64, 1000))
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self.cams = []
        for cid in camera.cam_ids:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = int(cid)
            self.cams.append(cam)
        try:
            self.gl = mujoco.GLContext(max(buf_w, 1), max(buf_h, 1))
            self.gl.make_current()
            self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as e:  # GL context creation failed
            raise RuntimeError(
                f"camera rendering needs OpenGL offscreen rendering ({e}); on a headless "
                "Linux machine install libegl1 libegl-mesa0 libgl1-mesa-dri and use "
                "MUJOCO_GL=egl"
            ) from e
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._want_rgb = "rgb" in camera.keys
        self._want_depth = "depth" in camera.keys
        self._rgb = np.empty((buf_h, buf_w, 3), np.uint8)
        self._depth = np.empty((buf_h, buf_w), np.float32) if self._want_depth else None
        self._depth_cd = depth_coefficients(model)
        self._seg_lut = None  # segid + 1 -> class id, from the first scene

    def close(self) -> None:
        """Free the GL resources (also done when the renderer is collected)."""
        if getattr(self, "context", None) is not None:
            self.gl.make_current()
            self.context.free()
            self.context = None
            self.gl.free()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    def __reduce__(self):
        raise TypeError("a CpuCameraRenderer holds a GL context and is not picklable")

    # ------------------------------------------------------------------ render
    def load(self, state: np.ndarray, spec) -> None:
        """Pose of one env: ``state`` (an ``mj_setState`` row of ``spec``) into the
        renderer's MjData, then the kinematics and camera poses that rendering reads."""
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, np.ascontiguousarray(state), spec)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    def render(self, states: np.ndarray, spec, envs=None) -> dict[str, np.ndarray]:
        """Images ``{key: (B', N, H, W, C)}`` of the envs ``envs`` (default: all
        ``states``' rows) of ``states`` (B, nstate), each an ``mj_setState`` row of
        ``spec``."""
        envs = range(len(states)) if envs is None else envs
        envs = list(envs)
        cam = self.camera
        n = cam.n_agents
        out = cam.zeros(len(envs), n)
        flat = {k: v.reshape(len(envs) * n, *v.shape[2:]) for k, v in out.items()}
        self.gl.make_current()
        tile = 0
        for at in range(0, len(envs) * n, self.per_page):
            count = min(self.per_page, len(envs) * n - at)
            self._render_page(states, spec, envs, at, count)
            self._read_page(flat, tile, count)
            tile += count
        return out

    def _render_page(self, states, spec, envs, at: int, count: int) -> None:
        cam, scene, ctx = self.camera, self.scene, self.context
        w, h, n = cam.width, cam.height, cam.n_agents
        band = self.rows * h
        flags = scene.flags
        seg_on = (mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR)
        loaded = -1
        rect = mujoco.MjrRect(0, 0, w, h)
        for t in range(count):
            e, i = divmod(at + t, n)
            if e != loaded:
                self.load(states[envs[e]], spec)
                loaded = e
            mujoco.mjv_updateScene(
                self.model,
                self.data,
                self.option,
                None,
                self.cams[i],
                mujoco.mjtCatBit.mjCAT_ALL,
                scene,
            )
            rect.left, rect.bottom = (t % self.cols) * w, (t // self.cols) * h
            mujoco.mjr_render(rect, scene, ctx)
            if cam.segmentation:
                if self._seg_lut is None:
                    self._seg_lut = self._segment_lut()
                for f in seg_on:
                    flags[f] = 1
                rect.bottom += band
                mujoco.mjr_render(rect, scene, ctx)
                for f in seg_on:
                    flags[f] = 0

    def _segment_lut(self) -> np.ndarray:
        """Class id of each segmentation colour (segid + 1) of the current scene."""
        scene = self.scene
        lut = np.zeros(scene.ngeom + 1, np.uint8)
        geom = int(mujoco.mjtObj.mjOBJ_GEOM)
        for g in scene.geoms[: scene.ngeom]:
            if g.segid >= 0 and g.objtype == geom and 0 <= g.objid < self.model.ngeom:
                lut[g.segid + 1] = self.camera.geom_class[g.objid]
        return lut

    def _tiles(self, img: np.ndarray, count: int) -> np.ndarray:
        """(count, H, W, C) tiles of a page image (GL rows bottom-up), each flipped
        so that row 0 is the top of the picture."""
        cam = self.camera
        h, w = cam.height, cam.width
        c = img.shape[-1]
        t = img.reshape(self.rows, h, self.cols, w, c).transpose(0, 2, 1, 3, 4)
        return t.reshape(self.rows * self.cols, h, w, c)[:count, ::-1]

    def _read_page(self, flat: dict, at: int, count: int) -> None:
        cam = self.camera
        h = cam.height
        full = mujoco.MjrRect(0, 0, self.cols * cam.width, self.rows * h * self.bands)
        mujoco.mjr_readPixels(self._rgb, self._depth, full, self.context)
        band = self.rows * h
        if self._want_rgb:
            flat["rgb"][at : at + count] = self._tiles(self._rgb[:band], count)
        if self._want_depth:
            c, d = self._depth_cd
            z = d / (self._depth[:band].astype(np.float64) + c)
            z = (np.minimum(z, cam.far) / cam.far).astype(np.float32)
            flat["depth"][at : at + count] = self._tiles(z[..., None], count)
        if cam.segmentation:
            px = self._rgb[band:].astype(np.int32)
            segid = px[..., 0] | (px[..., 1] << 8) | (px[..., 2] << 16)
            lut = self._seg_lut
            cls = lut[np.minimum(segid, len(lut) - 1)]
            cls[segid >= len(lut)] = 0
            flat["segmentation"][at : at + count] = self._tiles(cls[..., None], count)
