"""MJX backend: MuJoCo XLA physics, batched with ``vmap``, for GPUs.

The physics state of the batch is a batched ``mjx.Data`` (leading axis B).
:class:`MjxBackend` fuses the task logic and ``substeps`` calls of ``mjx.step`` into one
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

from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjmarl.backends.base import Backend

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


class MjxBackend(Backend):
    """The MJX engine: actions, substeps, task logic and auto-reset of every env in
    one ``jit(vmap(...))`` step, also offered as pure functions (``sim``,
    ``pure_step``, ``pure_reset``) and as a rollout that is one ``lax.scan``.

    MJX never checks for NaN: an env whose state turns non-finite or too fast is
    rolled back to its state before the step and truncated (``diverged``).
    """

    name = "mjx"
    capabilities = frozenset({"pure"})
    device_actions = True
    xp = jnp

    def __init__(self, core, num_envs: int, *, threads=None, autoreset=True, reuse_outputs=False):
        task = core.task
        if getattr(task.cfg, "robot", "planar") == "wheeled":
            raise ValueError(
                'backend="mjx" does not support robot="wheeled": its wheel and caster '
                "contacts with the floor (32 DOFs and 24 contact slots for 4 robots vs 12 "
                "and 16) made each MJX physics step 3x slower than the planar robot's, "
                'and their agreement with MuJoCo C is untested; use robot="planar" on '
                'MJX (the wheeled robot runs on backend="cpu")'
            )
        self.core, self.task, self.num_envs = core, task, num_envs
        self.physics = MjxPhysics(task.model, num_envs, task.substeps, task.cfg.impl)
        self._reset = jax.jit(jax.vmap(core.reset))
        self._controls = jax.jit(jax.vmap(core.controls))
        in_axes = (None, None, 0, 0, 0, 0, 0, 0, 0)
        self._fused = jax.jit(jax.vmap(self._fused_one, in_axes=in_axes))
        self._rollout = jax.jit(partial(core.scan_rollout, self.pure_step), static_argnums=(3, 4))

    def _fused_one(self, m, data0, d, ts, t, key, ret, div, action):
        """One control step of one env: actions, substeps, task logic, auto-reset."""
        core, physics = self.core, self.physics
        d1 = physics.step_one(m, d, core.controls(ts, action))
        bad = core.unstable(d1.qpos, d1.qvel)
        d = jax.tree.map(lambda a, b: jnp.where(bad, a, b), d, d1)
        out = core.mask_diverged(bad, ts, ret, core.post(ts, t, ret, action, d.qpos, d.qvel))
        r = core.autoreset(out["done"], key, out)
        d_end = d.replace(mocap_pos=out["mocap_pos"])
        d_reset = physics.reset_one(data0, r["qpos_reset"], r["mocap_pos"])
        d_new = jax.tree.map(lambda a, b: jnp.where(out["done"], a, b), d_reset, d_end)
        div = (div + bad).astype(jnp.int32)
        state = core.state_from(d_new, r["key"], r, div)
        info = core.step_info(out, bad)
        return state, r["obs"], out["reward"], out["terminated"], out["truncated"], info

    @staticmethod
    def _carry(state):
        return state.phys, state.task, state.t, state.key, state.ret, state.divergences

    def reset(self, keys):
        key_next, ts, qpos, mocap, obs, gs = self._reset(keys)
        phys = self.physics.initial(qpos, mocap)
        state = self.core.initial_state(jnp, phys, ts, key_next, gs, self.num_envs)
        # commit every array to the device, as the step's outputs are: a state mixing
        # committed and uncommitted arrays would compile the step twice
        return jax.device_put((state, obs), self.physics.device)

    def step(self, state, actions):
        return self._fused(self.physics.mjx_model, self.physics.data0, *self._carry(state), actions)

    @property
    def sim(self):
        return (self.physics.mjx_model, self.physics.data0)

    def pure_step(self, sim, state, actions):
        m, d0 = sim
        return self._fused(m, d0, *self._carry(state), actions)

    def pure_reset(self, sim, keys):
        key_next, ts, qpos, mocap, obs, gs = self._reset(keys)
        phys = self.physics.reset_batch(sim[1], qpos, mocap)
        return self.core.initial_state(jnp, phys, ts, key_next, gs, keys.shape[0]), obs

    def controls(self, state, actions):
        return self._controls(state.task, actions)

    def rollout(self, state, obs, policy, n_steps: int, key):
        return self._rollout(self.sim, state, obs, policy, n_steps, key)

    def warmup(self, state, actions) -> None:
        jax.block_until_ready(self.step(state, jnp.asarray(actions)))

    def compile_counts(self) -> dict[str, int]:
        fns = {"reset": self._reset, "step": self._fused, "rollout": self._rollout}
        return {n: f._cache_size() for n, f in fns.items()}
