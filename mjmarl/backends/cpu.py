"""CPU backend: MuJoCo's C engine steps every env of the batch; the task logic is
jitted for XLA:CPU and tuned for microsecond steps at B = 1.

The physics state of env b is its ``mjSTATE_INTEGRATION`` row (float64):
time, qpos, qvel, act, warm-start, ctrl, mocap poses, ...  An
:class:`mujoco.batch.Batch` steps all rows on a thread pool per call (no
Python loop over envs or substeps), bit-identical to stepping one ``MjData``
per env.  The rows travel in the engine's state as a NumPy array, so
``step(state, ...)`` is a function of its inputs: the same rows and controls
give the same result whatever was stepped before.

Around the physics (:class:`CpuBackend`): the task's act runs on the host under
NumPy; the post-physics task logic is one jitted call that takes the previous
step's packed outputs and returns packed ones (:mod:`mjmarl.backends.packing`), which the
host reads as NumPy views; a state the last step returned is recognised by
identity, so its packed form is reused as is.

With a lidar (``task.lidar``) the batch also copies out the geom and body poses
after each step (the ones ``mj_step`` computed at the start of its last substep)
and the task logic receives those the lidar reads with its inputs; a new
episode's poses come from ``mj_kinematics`` on the host, for the envs that reset
only, between a jitted draw of the episodes and the jitted rest of the reset.
"""

from __future__ import annotations

import os
from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import batch as mjbatch

from mjmarl.backends.base import Backend
from mjmarl.backends.packing import Packer
from mjmarl.util.arrays import traced_for

#: XLA options of the jitted task logic: XLA:CPU's memory-optimised schedule
#: chains the small kernels of a few envs' task logic on one thread instead of
#: waking other threads for them (faster at B = 1; figures in docs/performance.md).
CPU_COMPILER_OPTIONS = {"xla_cpu_scheduler_type": "CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED"}

#: a post-physics output with at least this many elements over the batch (e.g. the
#: observations at large B) is a blob of its own rather than concatenated into its
#: dtype's shared blob (:class:`~mjmarl.backends.packing.Packer`): past it the copy costs more
#: than the extra output.
OWN_BLOB_ELEMENTS = 4096


def cpu_jit(fn):
    """``jax.jit(fn)`` with :data:`CPU_COMPILER_OPTIONS` when JAX computes on the
    CPU, unless the user's ``XLA_FLAGS`` choose a scheduler themselves."""
    if jax.default_backend() != "cpu" or "xla_cpu_scheduler_type" in os.environ.get(
        "XLA_FLAGS", ""
    ):
        return jax.jit(fn)
    return jax.jit(fn, compiler_options=CPU_COMPILER_OPTIONS)


_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
_W = mujoco.mjtWarning
#: warnings MuJoCo raises when it resets a simulation that blew up
_BAD_WARNINGS = [
    int(w) for w in (_W.mjWARN_BADQPOS, _W.mjWARN_BADQVEL, _W.mjWARN_BADQACC, _W.mjWARN_BADCTRL)
]
# consecutive in mjtWarning, so the batch's counters of them are one strided view
_BAD_SLICE = slice(_BAD_WARNINGS[0], _BAD_WARNINGS[-1] + 1)
assert _BAD_WARNINGS == list(range(_BAD_SLICE.start, _BAD_SLICE.stop))


class CpuPhysics:
    """Steps ``num_envs`` copies of ``model`` with ``substeps`` mj_steps per call."""

    def __init__(
        self,
        model: mujoco.MjModel,
        num_envs: int,
        substeps: int,
        threads: int | None,
        lidar=None,
    ):
        self.model = model
        self.num_envs = num_envs
        self.substeps = substeps
        self.threads = int(threads or os.cpu_count() or 1)
        self.batch = mjbatch.Batch(model, num_envs, nthread=min(self.threads, num_envs))
        self.rows = self.batch.state  # live (B, nstate) float64
        comp = self.batch._b.state_component

        def sl(bit):
            off, size = comp(int(bit))
            return slice(off, off + size)

        S = mujoco.mjtState
        self.sl_time = sl(S.mjSTATE_TIME)
        self.sl_qpos = sl(S.mjSTATE_QPOS)
        self.sl_qvel = sl(S.mjSTATE_QVEL)
        self.sl_ctrl = sl(S.mjSTATE_CTRL)
        self.sl_mocap = sl(S.mjSTATE_MOCAP_POS)
        data = mujoco.MjData(model)
        mujoco.mj_resetData(model, data)
        self.default_row = np.empty(self.rows.shape[1], np.float64)
        mujoco.mj_getState(model, data, self.default_row, _SPEC)
        # live view of the bad-state warning counters (B, 4), and their bytes and
        # per-env sums after the last step (only this object steps the batch, so
        # they are also the counters before the next one)
        self._bad_count = self.batch.warning[:, _BAD_SLICE, 1]
        self._bad_bytes = self._bad_count.tobytes()
        self._bad_before = self._bad_count.sum(1)
        assert self.sl_qvel.start == self.sl_qpos.stop  # qpos then qvel: one slice
        self.sl_qv = slice(self.sl_qpos.start, self.sl_qvel.stop)
        self.lidar = lidar
        if lidar is not None:
            # the derived fields that some Frames row needs (geom orientations: moving
            # boxes only), which the batch then copies out after every call (bound
            # only here: a task without a lidar pays nothing for them)
            rows = (lidar.dynamic_geoms, lidar.dynamic_boxes, lidar.bodies, lidar.bodies)
            fields = ("geom_xpos", "geom_xmat", "xpos", "xmat")
            self._poses = [
                (self.batch.bind(f), idx) for f, idx in zip(fields, rows, strict=True) if len(idx)
            ]
            self._data = data

    def write_frames(self, out) -> None:
        """Write the lidar's :class:`~mjmarl.sensors.Frames` as the last step left them
        (computed at the start of its last substep) into ``out``: (B, ...) float32
        arrays of the frames' shapes (views of the task logic's input buffer)."""
        fields = [f for f in out if f.size]
        for (src, idx), dst in zip(self._poses, fields, strict=True):
            dst[...] = src[:, idx]

    def frames_at(self, rows: np.ndarray, ids) -> list:
        """The lidar's Frames (float32) of ``rows[i]`` for each i of ``ids``, from
        ``mj_kinematics`` at the row's qpos and mocap poses (new episodes,
        restored states)."""
        model, data = self.model, self._data
        out = []
        for i in ids:
            mujoco.mj_setState(model, data, np.ascontiguousarray(rows[i]), _SPEC)
            mujoco.mj_kinematics(model, data)
            out.append(self.lidar.frames(data.geom_xpos, data.geom_xmat, data.xpos, data.xmat))
        return out

    def initial(self, qpos: np.ndarray, mocap_pos: np.ndarray) -> np.ndarray:
        """Rows (n, nstate) of n envs at rest with the given qpos (n, nq) and mocap
        positions (n, nmocap, 3)."""
        rows = np.empty((len(qpos), self.rows.shape[1]), self.rows.dtype)
        rows[...] = self.default_row  # (broadcast_to().copy() is several times slower)
        rows[:, self.sl_qpos] = qpos
        rows[:, self.sl_mocap] = mocap_pos.reshape(len(rows), -1)
        return rows

    def step(self, rows: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Rows after ``substeps`` physics steps with controls ``ctrl`` (B, nu), and
        a (B,) bool of the envs whose physics diverged in them, or None when none did.

        MuJoCo C resets an ``MjData`` by itself when a value turns NaN or exceeds
        1e10 (and zeroes all controls on one bad control), raising a warning
        counter: a rise of the bad-qpos/qvel/qacc/ctrl counters flags the env, so
        such a silent reset is never passed off as a normal step.  The counters are
        compared as bytes first (one memcmp, cheaper than their per-env sums) and
        summed only when some changed.
        """
        self.rows[...] = rows
        self.rows[:, self.sl_ctrl] = ctrl
        self.batch.step(nstep=self.substeps)
        now = self._bad_count.tobytes()
        warned = None
        if now != self._bad_bytes:
            after = self._bad_count.sum(1)
            warned = after > self._bad_before
            self._bad_before, self._bad_bytes = after, now
        return self.rows.copy(), warned

    def qpos(self, rows) -> np.ndarray:
        """(B, nq) float64 joint positions of ``rows``."""
        return rows[:, self.sl_qpos]

    def merge(self, rows, done, any_done: bool, qpos_reset, mocap_pos) -> np.ndarray:
        """Next rows: envs that are ``done`` (``any_done``: ``done.any()``, which the
        caller has already computed) restart at ``qpos_reset``; mocap updated."""
        if any_done:
            rows = rows.copy() if not rows.flags.writeable else rows
            rows[done] = self.default_row
            rows[done, self.sl_qpos] = qpos_reset[done]
        rows[:, self.sl_mocap] = mocap_pos.reshape(len(rows), -1)
        return rows

    def with_mocap(self, rows, mocap_pos) -> np.ndarray:
        """A copy of ``rows`` with the mocap poses set (the pre-reset final state)."""
        rows = rows.copy()
        rows[:, self.sl_mocap] = mocap_pos.reshape(len(rows), -1)
        return rows

    def replace(self, rows, env: int | slice, *, qpos=None, qvel=None) -> np.ndarray:
        """A copy of ``rows`` with qpos/qvel of ``env`` replaced (for tests, tools)."""
        rows = rows.copy()
        if qpos is not None:
            rows[env, self.sl_qpos] = qpos
        if qvel is not None:
            rows[env, self.sl_qvel] = qvel
        return rows

    def to_mjdata(self, rows: np.ndarray, env: int, data: mujoco.MjData) -> mujoco.MjData:
        """Write env ``env``'s state into ``data`` and run mj_forward (for rendering)."""
        mujoco.mj_setState(self.model, data, np.ascontiguousarray(rows[env]), _SPEC)
        mujoco.mj_forward(self.model, data)
        return data


def _post_packed(core, packer: Packer, blobs, inputs):
    """``core.post``, packed, of the state in the previous step's packed outputs and
    one env's row of :meth:`CpuBackend.inputs` (uint32 words: qpos and qvel as
    float32, then the actions, float32 or int32 if discrete)."""
    task = core.task
    prev = packer.unpack_one(blobs)
    nq, nv = task.model.nq, task.model.nv
    qv = jax.lax.bitcast_convert_type(inputs[: nq + nv], jnp.float32)
    dtype = jnp.float32 if task.discrete_table is None else jnp.int32
    end = nq + nv + task.n_agents * (1 if task.discrete_table is not None else task.act_dim)
    action = jax.lax.bitcast_convert_type(inputs[nq + nv : end], dtype)
    if task.discrete_table is None:
        action = action.reshape(task.n_agents, task.act_dim)
    frames = None
    if task.lidar is not None:
        frames = task.lidar.flat_frames(jax.lax.bitcast_convert_type(inputs[end:], jnp.float32))
    out = core.post(prev["task"], prev["t"], prev["ret"], action, qv[:nq], qv[nq:], frames)
    return packer.pack(out)


def _autoreset_packed(core, packer: Packer, done, key, blobs):
    """``core.autoreset`` of one env's packed post-physics outputs: those outputs
    (packed) with the new episode's in place if ``done``, the env's next key and the
    new episode's qpos.  The step's reward, events, ... stay as they were."""
    out = packer.unpack_one(blobs)
    r = core.autoreset(done, key, out)
    return packer.pack({**out, **{k: r[k] for k in core.fresh}}), r["key"], r["qpos_reset"]


def _sensed_reset(core, init, frames):
    """:meth:`TaskCore.reset`'s tuple of one env from its drawn episode ``init``
    (``TaskCore.init``'s tuple) and the lidar frames of its first pose."""
    key, ts, qpos, mocap = init
    return (key, ts, qpos, mocap, *core.first_obs(ts, qpos, frames))


def _autoreset_sensed(core, packer: Packer, done, key, init, frames, blobs):
    """:func:`_autoreset_packed` of a task with a lidar: the new episode drawn by
    ``TaskCore.init`` (``init``) and its ``frames`` sensed on the host."""
    out = packer.unpack_one(blobs)
    r = core.select_reset(done, key, _sensed_reset(core, init, frames), out)
    return packer.pack({**out, **{k: r[k] for k in core.fresh}}), r["key"], r["qpos_reset"]


class CpuBackend(Backend):
    """The CPU engine: :class:`CpuPhysics` and the jitted, packed task logic.

    ``autoreset=False`` leaves an env whose episode ended at its final state (the
    returned state is then ``info["final_state"]``), skipping the reset's work
    and its compile.  ``reuse_outputs=True`` has each step write its outputs into
    one of two alternating host buffers whose views are built once: the caller
    passes ``step`` only the state the last step (or ``reset``) returned and is
    done with a step's results before the step after next overwrites them.
    """

    name = "cpu"
    capabilities = frozenset({"no_autoreset", "reuse_outputs", "camera"})

    def __init__(
        self,
        core,
        num_envs: int,
        *,
        threads=None,
        autoreset=True,
        reuse_outputs=False,
        final_images=True,
    ):
        task = core.task
        self.core, self.task, self.num_envs = core, task, num_envs
        self.lidar = task.lidar
        self.physics = CpuPhysics(task.model, num_envs, task.substeps, threads, self.lidar)
        self.autoreset = autoreset
        discrete = task.discrete_table is not None
        act_shape = (task.n_agents,) if discrete else (task.n_agents, task.act_dim)
        act_dtype = np.int32 if discrete else np.float32

        def batched(fn):
            """``fn`` vmapped, traced for this batch size (see
            :func:`mjmarl.util.arrays.take`) and jitted for the CPU."""
            return cpu_jit(jax.vmap(traced_for(num_envs, fn)))

        # a leaf of >= OWN_BLOB_ELEMENTS elements over the batch is a blob of its own
        self.packer = Packer(
            core.post_shapes(act_shape, act_dtype), own_blob=-(-OWN_BLOB_ELEMENTS // num_envs)
        )
        self._reset = batched(core.reset)
        if self.lidar is not None:  # resets in two jitted halves around host kinematics
            self._init = batched(core.init)
            self._first = batched(partial(_sensed_reset, core))
            self._autoreset_sensed = batched(partial(_autoreset_sensed, core, self.packer))
        # the task logic takes the previous step's packed outputs (see state_blobs)
        # and qpos, qvel and the actions as one array (see inputs); act runs on the
        # host, under NumPy (see controls)
        self._post = batched(partial(_post_packed, core, self.packer))
        self._autoreset = batched(partial(_autoreset_packed, core, self.packer))
        self._mask = cpu_jit(jax.vmap(core.mask_diverged))
        nqv = task.model.nq + task.model.nv
        end = nqv + int(np.prod(act_shape))
        frame_words = 0 if self.lidar is None else self.lidar.frame_size
        self._in_buf = np.zeros((num_envs, end + frame_words), np.uint32)
        self._in_qv = self._in_buf[:, :nqv].view(np.float32)
        self._in_act = self._in_buf[:, nqv:end].view(act_dtype)
        self._in_frames = self._in_buf[:, end:].view(np.float32)
        if self.lidar is not None:  # (B, ...) views of each Frames field in the buffer
            views, at = [], 0
            for shape in self.lidar.frame_shapes():
                size = int(np.prod(shape))
                views.append(self._in_frames[:, at : at + size].reshape(num_envs, *shape))
                at += size
            self._frame_views = views
        self._last = None  # (task, t, ret, blobs) of the state the last step returned
        self._renderer = None  # the camera renderer, made at the first images()
        self._zero_out = None  # zero outputs, the fill of a state packed on the host
        self._out_buffers = None
        if reuse_outputs:
            pairs = []
            for _ in range(2):
                bufs = self.packer.zeros(num_envs)
                pairs.append((bufs, self.packer.unpack(bufs)))
            self._out_buffers = pairs
            self._next_buffer = 0

    @property
    def reuse_outputs(self) -> bool:
        return self._out_buffers is not None

    def reset(self, keys):
        if self.lidar is None:
            key_next, ts, qpos, mocap, obs, gs = self._reset(keys)
            phys = self.physics.initial(np.asarray(qpos), np.asarray(mocap))
        else:
            init = jax.tree.map(np.asarray, self._init(keys))
            phys = self.physics.initial(init[2], init[3])
            frames = self._stack(self.physics.frames_at(phys, range(self.num_envs)))
            key_next, ts, qpos, mocap, obs, gs = self._first(init, frames)
        state = self.core.initial_state(np, phys, ts, key_next, gs, self.num_envs)
        # host arrays, as the step returns: jit caches a device array and a NumPy
        # array of the same shape separately, so a state fresh from reset would
        # compile the task logic a second time at the second step
        return jax.tree.map(np.asarray, (state, obs))

    def step(self, state, actions):
        core, packer = self.core, self.packer
        blobs = self.state_blobs(state)
        rows, warned = self.physics.step(state.phys, self.controls(state, actions))
        if self.lidar is not None:
            self.physics.write_frames(self._frame_views)
        out_blobs = self._post(blobs, self.inputs(rows, actions))
        out = packer.unpack(out_blobs) if self._out_buffers is None else self._into(out_blobs)
        # the post-physics jit flags non-finite and too-fast states itself (cheaper
        # than NumPy passes here); a rare diverged env has its step undone and the
        # task logic rerun on the restored physics (see core.mask_diverged).
        # np.count_nonzero: a fraction of the cost of ndarray.any() on small arrays
        bad = out["unstable"] if warned is None else warned | out["unstable"]
        any_bad = np.count_nonzero(bad) > 0
        if any_bad:
            rows[bad] = state.phys[bad]
            if self.lidar is not None:  # the restored envs read their restored pose
                ids = np.flatnonzero(bad)
                self._put_frames(self._stack(self.physics.frames_at(rows, ids)), ids)
            out = packer.unpack(self._post(blobs, self.inputs(rows, actions)))
            out = jax.tree.map(np.asarray, self._mask(bad, state.task, state.ret, out))
            out_blobs = jax.device_put(packer.pack_host(out))
        done = out["done"]
        obs = out["obs"]
        info = core.step_info(out, bad)
        div = state.divergences + bad if any_bad else state.divergences
        key, qpos_reset, final = state.key, None, None
        any_done = np.count_nonzero(done) > 0
        new_episodes = any_done and self.autoreset
        if new_episodes:
            # only steps in which an episode ends pay for drawing new episodes
            final_phys = self.physics.with_mocap(rows, out["mocap_pos"])
            final = core.state_from(final_phys, key, out, div)
            if self.lidar is None:
                out_blobs, key, qpos_reset = self._autoreset(done, state.key, out_blobs)
            else:
                out_blobs, key, qpos_reset = self._sensed_autoreset(done, state.key, out_blobs)
            key, qpos_reset = np.asarray(key), np.asarray(qpos_reset)
            out = packer.unpack(out_blobs)  # reward, terminated, ... unchanged
            obs = out["obs"]
        phys = self.physics.merge(rows, done, new_episodes, qpos_reset, out["mocap_pos"])
        new = core.state_from(phys, key, out, div)
        self._last = (new.task, new.t, new.ret, out_blobs)  # views of out_blobs
        info["final_state"] = new if final is None else final
        return new, obs, out["reward"], out["terminated"], out["truncated"], info

    def images(self, phys, envs=None) -> dict:
        """Camera images of the rows ``phys`` (:class:`~mjmarl.sensors.camera.CpuCameraRenderer`:
        one GL context for the batch, made at the first call, in the calling thread's
        process; an unpickled env makes its own)."""
        if self._renderer is None:
            from mjmarl.sensors.camera import CpuCameraRenderer

            self._renderer = CpuCameraRenderer(self.task.model, self.task.camera, self.num_envs)
        return self._renderer.render(np.asarray(phys), _SPEC, envs)

    def controls(self, state, actions) -> np.ndarray:
        """Controls (B, nu) of ``actions``: the task's act on the host, under NumPy
        (a jitted call of its few array ops cost more than the ops)."""
        ts, last = state.task, self._last
        if last is None or ts is not last[0]:  # not the last step's NumPy views
            ts = jax.tree.map(np.asarray, ts)
        return self.core.controls(ts, np.asarray(actions))

    def owns(self, state) -> bool:
        """``state``'s task state is the one the last step returned (by identity)."""
        return self._last is not None and state.task is self._last[0]

    def rollout(self, state, obs, policy, n_steps: int, key):
        return self.core.loop_rollout(self.step, state, obs, policy, n_steps, key)

    def warmup(self, state, actions) -> None:
        blobs = self._post(self.state_blobs(state), self.inputs(state.phys, actions))
        if self.autoreset:
            done = np.ones((self.num_envs,), bool)
            if self.lidar is None:
                self._autoreset(done, state.key, blobs)
            else:
                self._sensed_autoreset(done, state.key, blobs)
        self.step(state, actions)

    def compile_counts(self) -> dict[str, int]:
        if self.lidar is None:
            fns = {"reset": self._reset, "post": self._post, "autoreset": self._autoreset}
        else:  # the reset's two halves count as one ("init" also serves the auto-reset)
            fns = {"post": self._post, "autoreset": self._autoreset_sensed}
        fns["mask"] = self._mask
        out = {n: f._cache_size() for n, f in fns.items()}  # (JAX has no public count)
        if self.lidar is not None:
            out["reset"] = max(self._init._cache_size(), self._first._cache_size())
        return out

    # ------------------------------------------------------------ internals
    def _sensed_autoreset(self, done, key, blobs):
        """``_autoreset``'s outputs with a lidar: new episodes drawn (jitted), the
        done envs' first poses sensed on the host, the rest of the reset (jitted)."""
        init = jax.tree.map(np.asarray, self._init(key))
        ids = np.flatnonzero(done)
        new_rows = self.physics.initial(init[2][ids], init[3][ids])
        frames = self._stack(self.physics.frames_at(new_rows, range(len(ids))))
        b = self.num_envs
        full = [np.zeros((b, *shape), np.float32) for shape in self.lidar.frame_shapes()]
        for f, part in zip(full, frames, strict=True):
            f[ids] = part
        return self._autoreset_sensed(done, key, init, type(frames)(*full), blobs)

    @staticmethod
    def _stack(frames: list):
        """A list of one-env Frames as one batched Frames (NumPy)."""
        return jax.tree.map(lambda *xs: np.stack(xs), *frames)

    def _put_frames(self, frames, ids=None) -> None:
        """Write (B, ...) Frames (or those of the envs ``ids``) into the input buffer."""
        rows = self._in_frames if ids is None else self._in_frames[ids]
        at = 0
        for f in frames:
            flat = f.reshape(f.shape[0], -1)
            rows[:, at : at + flat.shape[1]] = flat
            at += flat.shape[1]
        if ids is not None:
            self._in_frames[ids] = rows

    def _into(self, blobs):
        """The output pytree of ``blobs``: copied into the buffer the step before
        last filled (``reuse_outputs``)."""
        j = self._next_buffer
        self._next_buffer = 1 - j
        bufs, views = self._out_buffers[j]
        for dst, src in zip(bufs, blobs, strict=True):
            np.copyto(dst, src)
        return views

    def inputs(self, rows, actions) -> np.ndarray:
        """The task logic's host input, (B, nq + nv + actions) uint32 words: each
        env's qpos and qvel as float32 (rounded from ``rows``' float64), then its
        actions, bit for bit; one argument, as each argument of a jitted call costs.
        The buffer is reused: each call's outputs are read before the next fill."""
        self._in_qv[...] = rows[:, self.physics.sl_qv]
        self._in_act[...] = actions.reshape(self._in_act.shape)
        return self._in_buf

    def state_blobs(self, state):
        """``state``'s task state, step count and return packed as the task logic
        takes them: the last step's own output blobs (no conversion at the jit
        boundary) when ``state`` is the state that step returned, else packed here
        (after resets, or for a state built elsewhere)."""
        last = self._last
        if (
            last is not None
            and last[0] is state.task
            and last[1] is state.t
            and last[2] is state.ret
        ):
            return last[3]
        if self._zero_out is None:
            self._zero_out = self.packer.unpack(self.packer.zeros(self.num_envs))
        # JAX arrays like the step's own outputs: jit caches NumPy and JAX arguments
        # separately, and one kind for both keeps the task logic compiled once
        return jax.device_put(
            self.packer.pack_host(
                {**self._zero_out, "task": state.task, "t": state.t, "ret": state.ret}
            )
        )

    def post(self, blobs, inputs):
        """The jitted, packed post-physics task logic (tests check its outputs)."""
        return self._post(blobs, inputs)
