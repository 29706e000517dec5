"""Warp backend: MuJoCo Warp's kernels through MJX's ``impl="warp"``, fused with the
task logic exactly as on MJX (:class:`~mjmarl.backends.mjx.MjxBackend`'s step).

Same capabilities as ``backend="mjx"`` except ``sharded``: ``sim`` / ``pure_step`` /
``pure_reset``, a rollout that is one ``lax.scan``, auto-reset and divergence
masking.  Needs the ``warp`` extra (``mujoco-warp``, ``warp-lang``); Warp compiles
its kernels for CUDA or, without a GPU, for the CPU (slowly: tests run there).

**Buffers.**  MuJoCo Warp has a real broadphase and keeps every contact, in a
contact buffer that the whole batch shares (``naconmax``: ``num_envs`` times the
task's :attr:`~mjmarl.tasks.Task.warp_contacts` slots per env), and constraint rows
per env (``njmax``: the rows of that many contacts plus every equality, limit and
friction-loss row of the model, :func:`constraint_rows`).  Data of a batch is made
by ``vmap`` over one env's data (the shared buffers stay unbatched) and merged
with ``mjx.Data.where``, never ``jax.tree.map``.

**Overflow.**  Warp flags a buffer overflow per env in the data's ``overflow``
bitmask (contacts dropped, constraint rows cut); such a step is wrong, so it is
treated as a divergence: undone, the episode truncated, ``info["diverged"]`` set
and ``state.divergences`` counted (a shared-buffer overflow hits every env of the
batch).  Warp also prints which buffer to grow; raise the config field
``warp_contacts``.  :meth:`WarpPhysics.overflow` reads the last step's flags.
Solver iteration limits (Warp flags them too) are not failures: MJX-JAX and
MuJoCo C stop at ``iterations`` in the same way.

**Determinism.**  Warp's GPU kernels order contacts and constraint rows by
whichever thread gets there first and sum with atomics; the config field
``warp_deterministic`` (default on) sets Warp's ``DeterminismType.ALL`` so a seed
gives the same trajectory run after run (its cost is in docs/gpu.md).

**Graph mode.**  On CUDA, ``WARP_STAGED``: Warp captures each kernel sequence as
a CUDA graph once, against staging buffers, and replays it whatever buffer
addresses XLA hands in.  Training loops donate and reallocate buffers every
update, so the default ``WARP`` mode (replay only on matching addresses) would
re-capture, and cache, a graph per new address set.  On the CPU Warp captures no
graphs (``JAX``, MJX's CPU default, is the mode that runs there).

**Cameras.**  With ``task.camera`` set (capability ``camera``), the jitted step
and reset also render every agent's camera of all B envs with MuJoCo Warp's
batched ray tracer (:class:`~mjmarl.backends.warp_camera.WarpCameras`: one render
context of ``nworld = B``, made with the backend) from the final data of the step
(after any auto-reset), and ``obs`` is the camera contract's dict:
``{"state": (B, N, D), "rgb": uint8 (B, N, H, W, 3), "depth": ..., ...}``;
``info["final_obs"]`` too, its images of an env that ended those of the pose it
ended in (a second render of the whole batch in every step: the render context
renders all B worlds or none; ``final_images=False`` leaves it out, and the images
out of ``final_obs``).  The engine passes these through (:attr:`renders_in_step`).
Without a camera nothing of this runs: the step is :class:`MjxBackend`'s.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjmarl.backends.mjx import MjxBackend, MjxPhysics
from mjmarl.backends.warp_camera import WarpCameras

#: constraint rows of one equality constraint, by type (a flex equality: 6 per
#: vertex, not used by mjmarl's scenes)
_EQ_ROWS = {
    mujoco.mjtEq.mjEQ_CONNECT: 3,
    mujoco.mjtEq.mjEQ_WELD: 6,
    mujoco.mjtEq.mjEQ_JOINT: 1,
    mujoco.mjtEq.mjEQ_TENDON: 1,
}


def constraint_rows(model: mujoco.MjModel, contacts: int) -> int:
    """Constraint rows one env of ``model`` needs with ``contacts`` contacts: their
    friction-cone rows (pyramidal: 2 (condim - 1); elliptic: condim) plus every
    equality, joint or tendon limit and friction-loss row that can be active."""
    condim = int(max([*model.geom_condim, *model.pair_dim], default=1))
    if condim == 1:
        per_contact = 1
    elif model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC:
        per_contact = condim
    else:
        per_contact = 2 * (condim - 1)
    eq = sum(_EQ_ROWS.get(int(t), 6) for t in model.eq_type)
    limits = int(np.sum(model.jnt_limited)) + int(np.sum(model.tendon_limited))
    friction = int(np.sum(model.dof_frictionloss > 0)) + int(np.sum(model.tendon_frictionloss > 0))
    return per_contact * contacts + eq + limits + friction


def _lead(flags, like):
    """(B,) ``flags`` shaped to broadcast against ``like`` (B, ...)."""
    return flags.reshape(flags.shape + (1,) * (like.ndim - 1))


def _warp():
    """``(warp, mujoco_warp)``, or ImportError naming the extra that installs them."""
    try:
        import mujoco_warp
        import warp
    except ImportError as e:
        raise ImportError(
            'backend="warp" needs MuJoCo Warp: pip install -e ".[warp]" '
            "(mujoco-warp and warp-lang; runs on CUDA GPUs and, slowly, on the CPU)"
        ) from e
    return warp, mujoco_warp


class WarpPhysics(MjxPhysics):
    """``num_envs`` copies of ``model`` on MuJoCo Warp (MJX ``impl="warp"``) with
    ``contacts`` contact slots per env (the batch shares ``num_envs * contacts``)."""

    impl = "warp"

    def __init__(
        self,
        model: mujoco.MjModel,
        num_envs: int,
        substeps: int,
        contacts: int,
        deterministic: bool = True,
    ):
        warp, mjw = _warp()
        OverflowType = mjw.OverflowType  # noqa: N806 (an enum class)
        #: overflow flags that make a step wrong (all but the solver's iteration limits)
        self.failures = int(
            OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        )
        self.graph_modes = warp.JaxCallableGraphMode
        #: Warp's determinism bitmask (DeterminismType: all of it, or none)
        self.deterministic = int(mjw.DeterminismType.ALL if deterministic else 0)
        self.contacts = int(contacts)
        self.naconmax = num_envs * self.contacts
        self.njmax = constraint_rows(model, self.contacts)
        super().__init__(model, num_envs, substeps)

    def graph_mode(self):
        """The Warp graph mode of this device (see the module docs)."""
        modes = self.graph_modes
        return modes.JAX if self.device.platform == "cpu" else modes.WARP_STAGED

    def put(self, model: mujoco.MjModel):
        mjx = self.mjx
        m = mjx.put_model(model, device=self.device, impl="warp", graph_mode=self.graph_mode())
        # Warp prints a line per step for every flag it raises; keep the overflows'
        opt = m.opt._impl.replace(warn_overflow=self.failures, deterministic=self.deterministic)
        m = m.replace(opt=m.opt.replace(_impl=opt))
        d0 = mjx.make_data(
            model, device=self.device, impl="warp", naconmax=self.naconmax, njmax=self.njmax
        )
        return m, d0

    # ----------------------------------------------------- inside jit (one env)
    def step_one(self, m, d, ctrl, substeps: int | None = None):
        """:meth:`MjxPhysics.step_one` with the overflow flags cleared first (Warp
        only ever sets them), so that they tell of this step's substeps."""
        flags = d._impl.overflow
        d = d.replace(_impl=d._impl.replace(overflow=jnp.zeros_like(flags)))
        return super().step_one(m, d, ctrl, substeps)

    def failed(self, d):
        """A buffer overflowed (or qacc went bad) in the env's last step."""
        return (d._impl.overflow & self.failures) != 0

    def finish(self, d, stepped):
        """``d`` with the overflow flags of the ``stepped`` data (undone or reset envs too)."""
        return d.replace(_impl=d._impl.replace(overflow=stepped._impl.overflow))

    # ------------------------------------------------------------- host side
    def overflow(self, data) -> np.ndarray:
        """(B,) Warp overflow bitmask of each env's last step
        (``mujoco_warp.OverflowType``; 0: none)."""
        return np.asarray(data._impl.overflow)


class WarpBackend(MjxBackend):
    """MuJoCo Warp physics fused with the task logic: :class:`MjxBackend`'s step,
    rollout and pure functions on :class:`WarpPhysics` (see the module docs for
    buffers, overflow and graph mode).

    The ``impl`` config field is MJX's and is ignored here.  Not ``sharded``: the
    contact buffer is shared by the whole batch, and MJX checks its size against
    the batch's, which a split along the env axis would break.
    """

    name = "warp"
    capabilities = frozenset({"pure", "camera"})
    #: with a camera, reset / step / pure functions / rollout return the images
    #: themselves (rendered inside the jitted step), for the engine to pass through
    renders_in_step = True

    def __init__(self, core, num_envs: int, *, final_images=True, **options):
        super().__init__(core, num_envs, **options)
        #: whether ``info["final_obs"]`` holds the ended envs' final images (a second
        #: render of the batch in each step) or the state entry only
        self.final_images = bool(final_images)
        camera = self.task.camera
        #: the agents' cameras on Warp's renderer, or None (no camera: MJX's step as is)
        self.cameras = None
        if camera is not None:
            physics = self.physics
            self.cameras = WarpCameras(physics.mjx, self.task.model, camera, num_envs)
            self._fused = jax.jit(self._seen_step)
            self._seen_reset = jax.jit(self.pure_reset)
            self._images = jax.jit(lambda m, d: self.cameras.images(m, d)[0])
            self.obs_keys = ("state", *camera.keys)

    def _seen_step(self, m, data0, d, ts, t, key, ret, div, action):
        """:class:`MjxBackend`'s step of the batch, then every agent's camera image of
        its final data: ``obs`` is ``{"state": ..., "rgb": ..., ...}``, and so is
        ``info["final_obs"]``, whose images of the envs that ended are a second
        render of the data they ended in (``final_images=False``: no second render,
        ``final_obs`` is ``{"state": ...}``)."""
        in_axes = (None, None, 0, 0, 0, 0, 0, 0, 0)
        fused = jax.vmap(partial(self._fused_one, keep_end=True), in_axes=in_axes)
        state, obs, rew, term, trunc, info, d_end = fused(m, data0, d, ts, t, key, ret, div, action)
        cams = self.cameras
        images, phys = cams.images(m, state.phys)
        final_images = {}  # final_images=False: final_obs holds the state entry only
        if self.final_images:
            # the frames the ended envs ended in: a second render of the batch, after the
            # first (its token orders Warp's BVH refits); not a lax.cond on any(done),
            # which fails under a vmap (MJX's kinematics batching rule inside the branch)
            end = d_end.replace(_impl=d_end._impl.replace(_jax_token=phys._impl._jax_token))
            last, end = cams.images(m, end)
            phys = phys.replace(_impl=phys._impl.replace(_jax_token=end._impl._jax_token))
            done = info["done"]
            final_images = {k: jnp.where(_lead(done, v), last[k], v) for k, v in images.items()}
        info = {**info, "final_obs": {"state": info["final_obs"], **final_images}}
        return state._replace(phys=phys), {"state": obs, **images}, rew, term, trunc, info

    def pure_step(self, sim, state, actions):
        if self.cameras is None:
            return super().pure_step(sim, state, actions)
        # not the jitted step: traced inside the caller's transforms, MJX's render
        # sees the batch it renders (see mjmarl.backends.warp_camera on vmaps)
        m, d0 = sim
        return self._seen_step(m, d0, *self._carry(state), actions)

    def images(self, phys, envs=None) -> dict:
        """Camera images ``{key: (B', N, H, W, C)}`` (NumPy) of the envs ``envs``
        (default: all) of the batched data ``phys`` (a render of the whole batch:
        the render context fixes ``nworld``)."""
        out = self._images(self.physics.mjx_model, phys)
        sel = slice(None) if envs is None else np.asarray(envs, np.int64)
        return {k: np.asarray(v)[sel] for k, v in out.items()}

    def _ordered(self, obs: dict) -> dict:
        """``obs`` with its keys in the contract's order ("state", then the images';
        a jitted call returns a dict's keys sorted; a ``final_obs`` without images
        keeps its state entry only)."""
        return {k: obs[k] for k in self.obs_keys if k in obs}

    def reset(self, keys):
        if self.cameras is None:
            return super().reset(keys)
        state, obs = jax.device_put(self._seen_reset(self.sim, keys), self.physics.device)
        return state, self._ordered(obs)

    def step(self, state, actions):
        out = super().step(state, actions)
        if self.cameras is None:
            return out
        state, obs, rew, term, trunc, info = out
        info = {**info, "final_obs": self._ordered(info["final_obs"])}
        return state, self._ordered(obs), rew, term, trunc, info

    def pure_reset(self, sim, keys):
        state, obs = super().pure_reset(sim, keys)
        if self.cameras is None:
            return state, obs
        images, phys = self.cameras.images(sim[0], state.phys)
        return state._replace(phys=phys), {"state": obs, **images}

    def make_physics(self, task, num_envs: int) -> WarpPhysics:
        cfg = task.cfg
        return WarpPhysics(
            task.model, num_envs, task.substeps, task.warp_contacts, cfg.warp_deterministic
        )
