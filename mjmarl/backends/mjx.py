"""MJX backend: MuJoCo XLA physics, batched with ``vmap``, for GPUs.

The physics state of the batch is a batched ``mjx.Data`` (leading axis B).
:class:`MjxBackend` fuses the task logic and ``substeps`` calls of ``mjx.step`` into one
``jax.jit(jax.vmap(...))`` step, with the MJX model as a jit *argument* (closing
over it as a constant made compiles hang).  Nothing leaves the device per step.

This module runs MJX's JAX implementation (any device); MuJoCo Warp through
MJX's ``impl="warp"`` is ``backend="warp"`` (:mod:`mjmarl.backends.warp`), which
reuses this step with other physics.

With a lidar (``task.lidar``) the step hands the task logic the geom and body
poses that ``mjx.step`` leaves in the data (:class:`mjmarl.sensors.Frames`), and a
new episode's data gets ``mjx.kinematics`` so that its first readings, and a
rollback to it, see its own pose.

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


def _mjx():
    """``mujoco.mjx``, imported without its printed notice about a missing warp-lang."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


class MjxPhysics:
    """``num_envs`` copies of ``model`` on one JAX device, ``substeps`` mjx.steps per step.

    ``mjx_model`` and ``data0`` (one env at rest) are what the jitted step takes;
    subclasses (:class:`mjmarl.backends.warp.WarpPhysics`) put them another way
    (:meth:`put`) and may flag physics failures (:meth:`failed`)."""

    impl = "jax"

    def __init__(self, model: mujoco.MjModel, num_envs: int, substeps: int):
        self.mjx = _mjx()
        self.model = model
        self.num_envs = num_envs
        self.substeps = substeps
        self.device = jax.local_devices()[0]  # this process's first (multi-host: its own)
        self.mjx_model, self.data0 = self.put(model)

    def put(self, model: mujoco.MjModel):
        """``(mjx_model, data0)`` of ``model`` on this physics' device."""
        m = self.mjx.put_model(model, device=self.device, impl=self.impl)
        return m, self.mjx.make_data(m, device=self.device, impl=self.impl)

    # ----------------------------------------------------- inside jit (one env)
    def reset_one(self, data0, qpos, mocap_pos):
        """An env at rest at ``qpos`` (like MuJoCo C's mj_resetData + qpos)."""
        return data0.replace(qpos=qpos.astype(data0.qpos.dtype), mocap_pos=mocap_pos)

    def step_one(self, m, d, ctrl, substeps: int | None = None):
        """``substeps`` (default: the backend's) physics steps of one env with ``ctrl``."""
        d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype))
        n = self.substeps if substeps is None else substeps
        return jax.lax.fori_loop(0, n, lambda _, x: self.mjx.step(m, x), d)

    def kinematics(self, m, d):
        """One env's data with positions derived from its qpos and mocap poses."""
        return self.mjx.kinematics(m, d)

    @staticmethod
    def frames(lidar, d):
        """The poses ``lidar`` reads of one env's data (:class:`mjmarl.sensors.Frames`)."""
        return lidar.frames(d.geom_xpos, d.geom_xmat.reshape(-1, 9), d.xpos, d.xmat.reshape(-1, 9))

    def failed(self, d):
        """One env's physics failed in the last :meth:`step_one` beyond what
        :func:`~mjmarl.engine.core.unstable` sees (MJX-JAX: never)."""
        return jnp.zeros((), bool)

    @staticmethod
    def where(cond, a, b):
        """One env's data ``a`` where ``cond``, else ``b`` (``mjx.Data.where``: MuJoCo
        Warp's contact and constraint buffers are shared by the batch, not per env)."""
        return b.where(cond, a)

    def finish(self, d, stepped):
        """``d``, the env's data after the step's merges, with what the physics reports
        about the ``stepped`` data kept (MJX-JAX: nothing)."""
        return d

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
        one = data[env]  # mjx.Data indexing: only the per-env fields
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

    MJX never checks for NaN: an env whose state turns non-finite or too fast (or
    whose physics :meth:`MjxPhysics.failed`) is rolled back to its state before the
    step and truncated (``diverged``).  Subclasses change the physics
    (:meth:`make_physics`), not the step.
    """

    name = "mjx"
    capabilities = frozenset({"pure", "sharded"})
    device_actions = True
    xp = jnp

    def __init__(self, core, num_envs: int, **options):
        # options: the engine's defaults only (MJX has neither no_autoreset nor
        # reuse_outputs, threads is the CPU's, final_images concerns cameras)
        task = core.task
        if getattr(task.cfg, "robot", "planar") == "wheeled":
            raise ValueError(
                f'backend="{self.name}" does not support robot="wheeled": its wheel and '
                "caster contacts with the floor (32 DOFs and 24 contact slots for 4 robots "
                "vs 12 and 16) made each MJX physics step 3x slower than the planar robot's, "
                'and their agreement with MuJoCo C is untested; use robot="planar" on '
                'MJX (the wheeled robot runs on backend="cpu")'
            )
        self.core, self.task, self.num_envs = core, task, num_envs
        self.physics = self.make_physics(task, num_envs)
        self.lidar = task.lidar
        if self.lidar is None:
            self._reset = jax.jit(jax.vmap(core.reset))
        else:
            self._reset = jax.jit(jax.vmap(self._sensed_reset, in_axes=(None, None, 0)))
        self._controls = jax.jit(jax.vmap(core.controls))
        in_axes = (None, None, 0, 0, 0, 0, 0, 0, 0)
        self._fused = jax.jit(jax.vmap(self._fused_one, in_axes=in_axes))
        self._rollout = jax.jit(partial(core.scan_rollout, self.pure_step), static_argnums=(3, 4))

    def make_physics(self, task, num_envs: int) -> MjxPhysics:
        """The physics of ``num_envs`` envs of ``task``."""
        if task.cfg.impl != "jax":
            raise ValueError(
                f'impl="{task.cfg.impl}" on backend="mjx": MJX\'s Warp implementation is '
                'backend="warp" (make_batch(..., backend="warp"), mjmarl train --backend warp)'
            )
        return MjxPhysics(task.model, num_envs, task.substeps)

    def _sensed_reset(self, m, data0, key):
        """A new episode of one env with a lidar: :meth:`TaskCore.reset`'s tuple and
        the episode's data, at rest with its kinematics computed."""
        core, physics = self.core, self.physics
        key, ts, qpos, mocap = core.init(key)
        d = physics.kinematics(m, physics.reset_one(data0, qpos, mocap))
        obs, gs = core.first_obs(ts, qpos, physics.frames(self.lidar, d))
        return (key, ts, qpos, mocap, obs, gs), d

    def _fused_one(self, m, data0, d, ts, t, key, ret, div, action, keep_end=False):
        """One control step of one env: actions, substeps, task logic, auto-reset
        (``keep_end``: also the data the step ended in, before any reset)."""
        core, physics = self.core, self.physics
        d1 = physics.step_one(m, d, core.controls(ts, action))
        bad = core.unstable(d1.qpos, d1.qvel) | physics.failed(d1)
        d = physics.where(bad, d, d1)
        frames = None if self.lidar is None else physics.frames(self.lidar, d)
        post = core.post(ts, t, ret, action, d.qpos, d.qvel, frames)
        out = core.mask_diverged(bad, ts, ret, post)
        if self.lidar is None:
            r = core.autoreset(out["done"], key, out)
            d_reset = physics.reset_one(data0, r["qpos_reset"], r["mocap_pos"])
        else:
            new, d_reset = self._sensed_reset(m, data0, key)
            r = core.select_reset(out["done"], key, new, out)
        d_end = d.replace(mocap_pos=out["mocap_pos"])
        d_new = physics.finish(physics.where(out["done"], d_reset, d_end), d1)
        div = (div + bad).astype(jnp.int32)
        state = core.state_from(d_new, r["key"], r, div)
        info = core.step_info(out, bad)
        outs = (state, r["obs"], out["reward"], out["terminated"], out["truncated"], info)
        return (*outs, d_end) if keep_end else outs

    @staticmethod
    def _carry(state):
        return state.phys, state.task, state.t, state.key, state.ret, state.divergences

    def reset(self, keys):
        if self.lidar is not None:
            return jax.device_put(self.pure_reset(self.sim, keys), self.physics.device)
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
        if self.lidar is None:
            key_next, ts, qpos, mocap, obs, gs = self._reset(keys)
            phys = self.physics.reset_batch(sim[1], qpos, mocap)
        else:
            (key_next, ts, _, _, obs, gs), phys = self._reset(*sim, keys)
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
