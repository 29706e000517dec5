"""Offscreen rendering of one env of a batched state with ``mujoco.Renderer``.

With no display, :mod:`mjmarl` selects ``MUJOCO_GL=egl`` when it is imported,
before MuJoCo's GL is initialised (unless you set ``MUJOCO_GL`` yourself, e.g.
``osmesa`` or ``glfw``), so rendering works headless; on Debian it needs
``libegl1 libegl-mesa0 libgl1-mesa-dri``.

Cameras: ``"overview"`` looks straight down and fits the whole arena;
``"track"`` follows agent ``track_agent`` from behind and above.  Task state the
physics does not show by itself (levels, requested shelves, dead drones) is
drawn from the task's :meth:`~mjmarl.tasks.Task.visual` (see :mod:`mjmarl.tasks.visual`).
Works for both backends: the env's physics copies one env into an ``MjData``.

``overlay=True`` draws, onto each frame, a caption (default: the episode's
step, ``step 12``) and every agent's id above the agent's position on screen
(:mod:`mjmarl.viz.overlay`, numpy only).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from mjmarl.tasks.visual import Visual, env_slice

CAMERAS = ("overview", "track")
_SHAPES = {
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
}


class FrameRenderer:
    """Renders env ``i`` of a :class:`~mjmarl.engine.BatchEnv` state to RGB arrays.

    ``width``/``height`` set the frame size in pixels; ``camera`` is one of
    :data:`CAMERAS`; ``track_agent`` the agent the tracking camera follows;
    ``overlay`` draws the step and the agent ids on every frame.
    """

    def __init__(
        self,
        env,
        width: int = 480,
        height: int = 480,
        camera: str = "overview",
        track_agent: int = 0,
        overlay: bool = False,
    ):
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        for name, v in (("width", width), ("height", height)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 16 <= v <= 4096:
                raise ValueError(f"{name} must be an int in 16..4096 pixels, got {v!r}")
        n = env.task.n_agents
        if not isinstance(track_agent, (int, np.integer)) or not 0 <= track_agent < n:
            raise ValueError(f"track_agent must be an agent index in 0..{n - 1}, got {track_agent}")
        model = env.task.model
        model.vis.global_.offwidth = max(int(width), model.vis.global_.offwidth)
        model.vis.global_.offheight = max(int(height), model.vis.global_.offheight)
        self.env = env
        self.model = model
        self.overlay = bool(overlay)
        self.agent_names = list(env.task.agent_names)
        self.shape = (int(height), int(width), 3)
        self.data = mujoco.MjData(model)
        if camera == "overview":
            self.camera: str | mujoco.MjvCamera = "overview"
        else:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = int(env.task.agent_bodies[track_agent])
            cam.distance = 3.0
            cam.elevation = -50.0
            cam.azimuth = 90.0
            self.camera = cam
        try:
            self.renderer = mujoco.Renderer(model, height=int(height), width=int(width))
        except Exception as e:  # GL context creation failed
            raise RuntimeError(
                f"offscreen rendering failed ({e}); on a headless Linux machine install "
                "libegl1 libegl-mesa0 libgl1-mesa-dri and use MUJOCO_GL=egl"
            ) from e

    def visual(self, state, env_index: int = 0) -> Visual:
        """The task's :class:`~mjmarl.tasks.visual.Visual` of env ``env_index`` (after a render)."""
        return self.env.task.visual(env_slice(state.task, env_index), self.data.qpos)

    def render(self, state, env_index: int = 0, caption: str | None = None) -> np.ndarray:
        """(height, width, 3) uint8 frame of env ``env_index``.

        With ``overlay``, ``caption`` (default ``step T``, T the episode's step
        in ``state``) and the agent ids are drawn on it (:meth:`draw_overlay`)."""
        if not 0 <= env_index < self.env.num_envs:
            raise ValueError(f"env_index {env_index} outside 0..{self.env.num_envs - 1}")
        self.env.physics.to_mjdata(state.phys, env_index, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        self._decorate(self.visual(state, env_index))
        frame = self.renderer.render().copy()
        if self.overlay:
            if caption is None:
                caption = f"step {int(np.asarray(state.t)[env_index])}"
            self.draw_overlay(frame, caption)
        return frame

    def agent_pixels(self) -> np.ndarray:
        """(N, 2) float (row, col) of each agent's body origin in the last rendered
        frame (NaN for agents behind the camera); may lie outside the frame."""
        scene = self.renderer.scene
        cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
        pos, fwd, up = (np.asarray(v, np.float64) for v in (cam.pos, cam.forward, cam.up))
        right = np.cross(fwd, up)
        d = self.data.xpos[np.asarray(self.env.task.agent_bodies)] - pos
        x, y, z = d @ right, d @ up, d @ fwd
        if not cam.orthographic:  # onto the near plane
            with np.errstate(divide="ignore", invalid="ignore"):
                x, y = x * cam.frustum_near / z, y * cam.frustum_near / z
            x, y = np.where(z > 0, x, np.nan), np.where(z > 0, y, np.nan)
        H, W = self.shape[:2]
        # MuJoCo's renderer widens the frustum to the viewport's aspect ratio
        half = 0.5 * W / H * (cam.frustum_top - cam.frustum_bottom)
        u = (x - (cam.frustum_center - half)) / (2 * half)
        v = (y - cam.frustum_bottom) / (cam.frustum_top - cam.frustum_bottom)
        return np.stack([(1 - v) * H, u * W], axis=-1)

    def draw_overlay(self, frame: np.ndarray, caption: str | None) -> list:
        """Draw ``caption`` and the agent ids (above the agents of the last rendered
        frame, in :data:`mjmarl.viz.overlay.PALETTE` colours) onto ``frame`` in
        place; returns the boxes drawn (``(row0, row1, col0, col1)``)."""
        from mjmarl.viz.overlay import PALETTE, draw_overlay

        labels = [
            (name, (int(round(r)), int(round(c))), PALETTE[i % len(PALETTE)])
            for i, (name, (r, c)) in enumerate(
                zip(self.agent_names, self.agent_pixels(), strict=True)
            )
            if np.isfinite(r) and np.isfinite(c)
        ]
        return draw_overlay(frame, caption, labels)

    def _decorate(self, vis: Visual) -> None:
        """Recolour geoms the task recoloured and append its markers to the scene."""
        scene = self.renderer.scene
        changed = np.any(vis.geom_rgba != self.model.geom_rgba, axis=1)
        if changed.any():
            for k in range(scene.ngeom):
                g = scene.geoms[k]
                if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and changed[g.objid]:
                    g.rgba[:] = vis.geom_rgba[g.objid]
        eye = np.eye(3).ravel()
        for m in vis.markers:
            if m.rgba[3] <= 0 or scene.ngeom >= scene.maxgeom:
                continue
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom], _SHAPES[m.shape], m.size, m.pos, eye, m.rgba
            )
            scene.ngeom += 1

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------ agents' cameras


def camera_image_rgb(kind: str, image) -> np.ndarray:
    """One agent's camera image of entry ``kind`` ("rgb", "depth" or
    "segmentation", as in :attr:`mjmarl.sensors.camera.Camera.spaces`) as an
    (H, W, 3) uint8 picture: rgb as it is, depth as grey (white at the camera,
    black at ``camera_far`` or beyond), segmentation in
    :data:`mjmarl.viz.overlay.CLASS_COLOURS` by class id."""
    from mjmarl.viz.overlay import CLASS_COLOURS

    a = np.asarray(image)
    if a.ndim != 3:
        raise ValueError(f"a camera image must be (H, W, C), got {kind} of shape {a.shape}")
    if kind == "rgb":
        return a.astype(np.uint8, copy=False)
    if kind == "depth":
        grey = np.round((1.0 - np.clip(a[..., 0], 0.0, 1.0)) * 255).astype(np.uint8)
        return np.repeat(grey[..., None], 3, axis=-1)
    if kind == "segmentation":
        return CLASS_COLOURS[a[..., 0].astype(np.intp) % len(CLASS_COLOURS)]
    raise ValueError(f"unknown camera image {kind!r} (rgb, depth or segmentation)")


class CameraTiles:
    """Tiles every agent's camera images into one video frame (``mjmarl record
    --camera-video``).

    Agent k's tile is its images side by side, in the order of ``kinds`` (the
    camera's observation entries: rgb, depth, segmentation; see
    :func:`camera_image_rgb`), each ``scale`` times enlarged (nearest pixel), under
    a band with the agent's name in its :data:`~mjmarl.viz.overlay.PALETTE`
    colour (``labels``); tiles fill a grid of ``ceil(sqrt(N))`` columns, row by
    row, 2 px apart, on black.  The frame's height and width are padded to even
    sizes (H.264).  :attr:`boxes` says where each image lies, so nothing is drawn
    over an image."""

    GAP = 2  # pixels between tiles

    def __init__(
        self,
        agent_names,
        kinds,
        height: int,
        width: int,
        scale: int | None = None,
        labels: bool = True,
    ):
        from mjmarl.viz.overlay import GLYPH_H

        self.agent_names = list(agent_names)
        self.kinds = tuple(kinds)
        if not self.agent_names or not self.kinds:
            raise ValueError("camera tiles need at least one agent and one image entry")
        if scale is None:
            scale = max(1, -(-128 // int(height)))  # images at least 128 px high
        if not isinstance(scale, (int, np.integer)) or isinstance(scale, bool) or scale < 1:
            raise ValueError(f"camera video scale must be a positive int, got {scale!r}")
        self.scale = int(scale)
        self.labels = bool(labels)
        n = len(self.agent_names)
        h, w = int(height) * self.scale, int(width) * self.scale
        self.text_scale = 1 if w * len(self.kinds) < 200 else 2
        band = (GLYPH_H + 2) * self.text_scale if self.labels else 0
        tile_h, tile_w = band + h, w * len(self.kinds)
        self.cols = math.ceil(math.sqrt(n))
        self.rows = math.ceil(n / self.cols)
        g = self.GAP
        H = self.rows * tile_h + (self.rows - 1) * g
        W = self.cols * tile_w + (self.cols - 1) * g
        self.shape = (H + H % 2, W + W % 2, 3)
        #: per agent, per kind: the (row0, row1, col0, col1) box of the image
        self.boxes: list[dict[str, tuple[int, int, int, int]]] = []
        self._origins = []  # top-left corner of each agent's tile
        for k in range(n):
            r0 = (k // self.cols) * (tile_h + g)
            c0 = (k % self.cols) * (tile_w + g)
            self._origins.append((r0, c0))
            self.boxes.append(
                {
                    kind: (r0 + band, r0 + band + h, c0 + j * w, c0 + (j + 1) * w)
                    for j, kind in enumerate(self.kinds)
                }
            )
        self._background = np.zeros(self.shape, np.uint8)
        if self.labels:
            from mjmarl.viz.overlay import PALETTE, draw_text

            for k, (r0, c0) in enumerate(self._origins):
                rgb = PALETTE[k % len(PALETTE)]
                band_view = self._background[r0 : r0 + band, c0 : c0 + tile_w]  # clips to it
                draw_text(band_view, self.agent_names[k], 0, 0, rgb, self.text_scale)

    @classmethod
    def of(cls, camera, agent_names, scale: int | None = None, labels: bool = True):
        """The tiles of a :class:`~mjmarl.sensors.camera.Camera`'s images."""
        return cls(agent_names, list(camera.spaces), camera.height, camera.width, scale, labels)

    def frame(self, images) -> np.ndarray:
        """The tiled frame of ``images``: ``{kind: (N, H, W, C)}`` of one env (e.g.
        a camera env's observation dict at env 0; other entries, like "state",
        are ignored)."""
        out = self._background.copy()
        s = self.scale
        for kind in self.kinds:
            if kind not in images:
                raise ValueError(f"camera images lack the {kind!r} entry (have {list(images)})")
            batch = np.asarray(images[kind])
            if len(batch) != len(self.agent_names):
                raise ValueError(
                    f"{kind} images of {len(batch)} agents, expected {len(self.agent_names)}"
                )
            for k, img in enumerate(batch):
                pic = camera_image_rgb(kind, img)
                if s > 1:
                    pic = np.repeat(np.repeat(pic, s, axis=0), s, axis=1)
                r0, r1, c0, c1 = self.boxes[k][kind]
                if pic.shape[:2] != (r1 - r0, c1 - c0):
                    raise ValueError(
                        f"{kind} image of shape {img.shape[:2]}, expected "
                        f"{((r1 - r0) // s, (c1 - c0) // s)}"
                    )
                out[r0:r1, c0:c1] = pic
        return out
