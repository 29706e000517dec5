"""MJX backend: MuJoCo XLA physics, batched with ``vmap``, for GPUs.

The physics state of the batch is a batched ``mjx.Data`` (leading axis B).
The engine fuses the task logic and ``substeps`` calls of ``mjx.step`` into one
``jax.jit(jax.vmap(...))`` step, with the MJX model as a jit *argument* (closing
over it as a constant made compiles hang).  Nothing leaves the device per step.

``impl="jax"`` (default) runs anywhere; ``impl="warp"`` needs
``mujoco-mjx[warp]`` and a CUDA GPU (untested in mjmarl's CI, see the README).

MJX-JAX has no broadphase: every candidate geom pair is tested every step and
the contact buffer has a fixed size, so the scene builder caps both with the
``max_geom_pairs`` / ``max_contact_points`` numerics (see
:func:`mjmarl.tasks.base.mjx_contact_caps`); MuJoCo C ignores them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

IMPLS = ("jax", "warp")


def _mjx():
    """``mujoco.mjx``, imported without its printed notice about a missing warp-lang."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


class MjxPhysics:
    """``num_envs`` copies of ``model`` on one JAX device, ``substeps`` mjx.steps per step."""

    def __init__(self, model: mujoco.MjModel, num_envs: int, substeps: int, impl: str = "jax"):
        if impl not in IMPLS:
            raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
        mjx = _mjx()
        if impl == "warp":
            try:
                import warp  # noqa: F401
            except ImportError as e:
                raise ImportError(
                    'impl="warp" needs MuJoCo Warp: pip install "mujoco-mjx[warp]" (CUDA GPU)'
                ) from e
        self.mjx = mjx
        self.model = model
        self.num_envs = num_envs
        self.substeps = substeps
        self.impl = impl
        self.device = jax.local_devices()[0]  # this process's first (multi-host: its own)
        self.mjx_model = mjx.put_model(model, device=self.device, impl=impl)
        self.data0 = mjx.make_data(self.mjx_model, device=self.device, impl=impl)

    # ----------------------------------------------------- inside jit (one env)
    def reset_one(self, data0, qpos, mocap_pos):
        """An env at rest at ``qpos`` (like MuJoCo C's mj_resetData + qpos)."""
        return data0.replace(qpos=qpos.astype(data0.qpos.dtype), mocap_pos=mocap_pos)

    def step_one(self, m, d, ctrl, substeps: int | None = None):
        """``substeps`` (default: the backend's) physics steps of one env with ``ctrl``."""
        d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype))
        n = self.substeps if substeps is None else substeps
        return jax.lax.fori_loop(0, n, lambda _, x: self.mjx.step(m, x), d)

    def reset_batch(self, data0, qpos, mocap_pos):
        """:meth:`reset_one` of B envs: ``qpos`` (B, nq), ``mocap_pos`` (B, nmocap, 3)."""
        return jax.vmap(self.reset_one, in_axes=(None, 0, 0))(data0, qpos, mocap_pos)

    # ------------------------------------------------------------- host side
    def initial(self, qpos, mocap_pos):
        """Batched data of envs at rest at ``qpos`` (B, nq) with ``mocap_pos`` (B, nmocap, 3)."""
        return jax.jit(self.reset_batch)(self.data0, jnp.asarray(qpos), jnp.asarray(mocap_pos))

    def qpos(self, data) -> np.ndarray:
        return np.asarray(data.qpos)

    def to_mjdata(self, data, env: int, mjdata: mujoco.MjData) -> mujoco.MjData:
        """Copy env ``env`` of batched ``data`` into ``mjdata`` and run mj_forward."""
        one = jax.tree.map(lambda x: x[env], data)
        mujoco.mj_resetData(self.model, mjdata)
        mjdata.time = float(one.time)
        mjdata.qpos[:] = np.asarray(one.qpos)
        mjdata.qvel[:] = np.asarray(one.qvel)
        mjdata.ctrl[:] = np.asarray(one.ctrl)
        if self.model.nmocap:
            mjdata.mocap_pos[:] = np.asarray(one.mocap_pos)
            mjdata.mocap_quat[:] = np.asarray(one.mocap_quat)
        if self.model.na:
            mjdata.act[:] = np.asarray(one.act)
        mujoco.mj_forward(self.model, mjdata)
        return mjdata

    def replace(self, data, env, *, qpos=None, qvel=None):
        """``data`` with qpos/qvel of ``env`` replaced (for tests, tools)."""
        if qpos is not None:
            data = data.replace(qpos=data.qpos.at[env].set(jnp.asarray(qpos, data.qpos.dtype)))
        if qvel is not None:
            data = data.replace(qvel=data.qvel.at[env].set(jnp.asarray(qvel, data.qvel.dtype)))
        return data
