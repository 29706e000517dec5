"""Agent cameras on MuJoCo Warp: MJX's batched Warp ray tracer, inside the jitted step.

:class:`WarpCameras` renders every agent's camera (:class:`mjmarl.sensors.Camera`,
one per agent, ``cam_ids`` in agent order) of all ``nworld = B`` envs in one
``mjx.render`` call, from batched ``mjx.Data`` (``impl="warp"``), and turns MJX's
packed buffers into the camera contract's images, ``(B, N, H, W, C)``:

- ``"rgb"``: uint8, row 0 at the top of the picture (MJX's pixel order already is:
  pixel ``y * W + x`` of a camera's block is row ``y`` from the top);
- ``"depth"``: float32 ``min(z, far) / far``; Warp's depth already is ``z``, the
  distance along the optical axis (planar, like OpenGL's, not the ray length),
  and 0 where a ray hits nothing, which becomes 1.0 (nothing nearer than ``far``);
- ``"segmentation"``: uint8 class ids: Warp gives the geom id of each pixel (-1:
  nothing), mapped through :attr:`Camera.geom_class` (0: nothing, floor, unnamed).

**Which pose.**  Images show the state the "state" entry observes: the step's
last qpos (and mocap poses), or a new episode's first pose after an auto-reset.
``mjx.step`` leaves positions of the start of its last substep in the data, so
:meth:`WarpCameras.pose` reruns MuJoCo Warp's kinematics on the final data
(every env: those just reset have none yet) and computes the poses of the agent
cameras and the lights (``mj_camlight``'s, for ``mode="fixed"``, the only mode
accepted: Warp's kinematics does not compute them and MJX's JAX ``camlight``
refuses Warp data), then refits Warp's BVH (``mjx.refit_bvh``) and renders.

**Look.**  Textures and the headlight as the model has them, no shadows, black
background (no skybox), geom groups 0-2 (``mjvOption``'s default): the settings
of the CPU renderer (:class:`mjmarl.sensors.camera.CpuCameraRenderer`).  Warp's
ray tracer shades differently from OpenGL's rasteriser, so images agree across
backends in where things are and what they are, not pixel for pixel (see
``tests/backends/test_warp_camera.py`` for the tolerances).

The render context fixes ``nworld = B``: every render call sees the whole batch.
A batch of another size is refused, and so is a ``vmap`` that splits the batch
(a trainer's over K > 1 seeds of B / K envs): MJX's render returns (nworld, ...)
buffers whatever the mapped shape, which a jaxpr traced inside the vmap (a
``jit``, ``scan`` or ``cond`` body) cannot reconcile.  A vmap over one group
(K = 1) works; every output buffer then has to be non-empty (MJX reshapes them
all), so depth and segmentation not asked for still render for the first camera.

**MJX's API as used here** (mujoco-mjx 4.2.0; checked on the CPU):
``mjx.create_render_context(model, nworld, cam_active=[ids], cam_res=(W, H),
render_rgb=, render_depth=, render_seg=, ...)`` (host side; ``.pytree()`` is the
handle ``jit`` takes), then ``mjx.refit_bvh(m, d, handle)`` and ``mjx.render(m, d,
handle) -> (rgb, depth, d)`` (``render_with_segmentation``: also ``seg``) on data
with a leading world axis: ``rgb`` uint32 (B, P) packed ``0xAARRGGBB``, ``depth``
float32 (B, P), ``seg`` int32 (B, P, 2) of (geom id, object type), P the pixels of
all cameras, camera i's block at the context's ``rgb_adr[i]`` (here ``i * H * W``:
every camera renders the same images).  MJX's ``get_rgb`` gives float32 in [0, 1]
and ``get_depth`` keeps a miss at 0, so this module unpacks the buffers itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

_FIXED = int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)


def _quat_mat(quat: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of (n, 4) unit quaternions (MuJoCo's w, x, y, z)."""
    out = np.zeros((len(quat), 9))
    for k, q in enumerate(quat):
        mujoco.mju_quat2Mat(out[k], np.asarray(q, np.float64))
    return out.reshape(-1, 3, 3)


class WarpCameras:
    """The agents' cameras of ``model`` for ``num_envs`` envs on MuJoCo Warp.

    ``mjx`` is the ``mujoco.mjx`` module the physics uses.  :meth:`images` runs
    inside ``jit``: batched data in, ``({key: (B, N, H, W, C)}, data)`` out (the
    data carries MJX's execution token past the render: keep it)."""

    def __init__(self, mjx, model: mujoco.MjModel, camera, num_envs: int):
        self.mjx = mjx
        self.camera = camera
        self.num_envs = int(num_envs)
        ids = np.asarray(camera.cam_ids, np.int32)
        bad = [int(c) for c in ids if int(model.cam_mode[c]) != _FIXED]
        bad_lights = [i for i in range(model.nlight) if int(model.light_mode[i]) != _FIXED]
        if bad or bad_lights:
            raise ValueError(
                'backend="warp" renders cameras and lights of mode="fixed" only; '
                f"cameras {bad} and lights {bad_lights} of the model have another mode"
            )
        keys = camera.keys

        def outputs(key):
            # an output not asked for still renders for the first camera: under a
            # vmap MJX reshapes every output buffer, and an empty one fails there
            return [key in keys or i == 0 for i in range(len(ids))]

        self.ctx = mjx.create_render_context(
            model,
            nworld=self.num_envs,
            cam_active=[int(c) for c in ids],
            cam_res=(camera.width, camera.height),
            render_rgb=outputs("rgb"),
            render_depth=outputs("depth"),
            render_seg=outputs("segmentation"),
            use_shadows=False,
            render_skybox=False,
            background_color=(0.0, 0.0, 0.0, 1.0),
            enabled_geom_groups=[0, 1, 2],
        )
        self.handle = self.ctx.pytree()  # no leaves: jit sees the key as static
        # mj_camlight for fixed cameras and lights: pose = body pose * model offset
        self.cam_ids = ids
        self.cam_body = np.asarray(model.cam_bodyid[ids], np.int32)
        self.cam_pos = np.asarray(model.cam_pos[ids], np.float32)
        self.cam_mat = _quat_mat(model.cam_quat[ids]).astype(np.float32)
        self.light_body = np.asarray(model.light_bodyid, np.int32)
        self.light_pos = np.asarray(model.light_pos, np.float32).reshape(-1, 3)
        self.light_dir = np.asarray(model.light_dir, np.float32).reshape(-1, 3)
        # segmentation: geom id + 1 (0: nothing) -> class id
        self.seg_lut = np.concatenate([[0], np.asarray(camera.geom_class, np.uint8)]).astype(
            np.uint8
        )

    # ------------------------------------------------------------ inside jit
    def camlight(self, d):
        """Batched data ``d`` with the agent cameras' and the lights' world poses
        computed from its body poses (``mj_camlight`` of fixed cameras and lights)."""
        xpos, xmat = d.xpos, d.xmat  # (B, nbody, 3), (B, nbody, 3, 3)
        bx, bm = xpos[:, self.cam_body], xmat[:, self.cam_body]
        cam_xpos = bx + jnp.einsum("bcij,cj->bci", bm, self.cam_pos)
        cam_xmat = jnp.einsum("bcij,cjk->bcik", bm, self.cam_mat)
        ids = self.cam_ids
        d = d.replace(
            cam_xpos=d.cam_xpos.at[:, ids].set(cam_xpos.astype(d.cam_xpos.dtype)),
            cam_xmat=d.cam_xmat.at[:, ids].set(cam_xmat.astype(d.cam_xmat.dtype)),
        )
        if len(self.light_body) == 0:
            return d
        lx, lm = xpos[:, self.light_body], xmat[:, self.light_body]
        impl = d._impl
        light_xpos = lx + jnp.einsum("blij,lj->bli", lm, self.light_pos)
        light_xdir = jnp.einsum("blij,lj->bli", lm, self.light_dir)
        impl = impl.replace(
            light_xpos=light_xpos.astype(impl.light_xpos.dtype),
            light_xdir=light_xdir.astype(impl.light_xdir.dtype),
        )
        return d.replace(_impl=impl)

    def pose(self, m, d):
        """Batched data with kinematics (geoms, bodies) and camera / light poses of
        its own qpos and mocap poses: what the images show."""
        d = jax.vmap(self.mjx.kinematics, in_axes=(None, 0))(m, d)
        return self.camlight(d)

    def images(self, m, d):
        """``({key: (B, N, H, W, C)}, data)``: every agent camera's image of the
        batched data ``d`` (see the module docs), and ``d`` posed and past the render."""
        b = d.qpos.shape[0]
        if b != self.num_envs:
            raise ValueError(
                f"camera rendering on warp is set up for {self.num_envs} envs (MuJoCo "
                f"Warp's render context fixes nworld), got a batch of {b}: render every "
                "env of the batch in one call (a vmap that splits the batch, e.g. a "
                "trainer's over several seeds, is not supported with cameras on warp)"
            )
        mjx, cam, rc = self.mjx, self.camera, self.handle
        d = mjx.refit_bvh(m, self.pose(m, d), rc)
        n, h, w = len(self.cam_ids), cam.height, cam.width
        keys = cam.keys
        if "segmentation" in keys:
            rgb, depth, seg, d = mjx.render_with_segmentation(m, d, rc)
        else:
            rgb, depth, d = mjx.render(m, d, rc)
        out = {}
        if "rgb" in keys:
            # packed 0xAARRGGBB: little-endian bytes B, G, R, A
            px = jax.lax.bitcast_convert_type(rgb.reshape(b, n, h, w), jnp.uint8)
            out["rgb"] = px[..., 2::-1]
        if "depth" in keys:
            z = depth.reshape(b, n, h, w, 1)
            z = jnp.where(z > 0, jnp.minimum(z, cam.far), cam.far)
            out["depth"] = (z / cam.far).astype(jnp.float32)
        if "segmentation" in keys:
            gid = seg[..., 0].reshape(b, n, h, w, 1)
            out["segmentation"] = jnp.asarray(self.seg_lut)[jnp.clip(gid + 1, 0, None)]
        return out, d
