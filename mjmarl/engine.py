"""The batched functional environment (DESIGN §1).

``make_batch(name, num_envs=B)`` returns a :class:`BatchEnv` with

- ``reset(key) -> (state, obs)``
- ``step(state, actions) -> (state, obs, reward, terminated, truncated, info)``

over ``B`` envs of ``N`` agents: ``actions`` is ``(B, N, A)``, ``obs`` is
``(B, N, D)``, ``reward``/``terminated`` are ``(B, N)``, ``truncated`` is
``(B,)``.  The state is an immutable :class:`EnvState` pytree; ``step`` never
modifies its inputs.

**Auto-reset.**  An env whose episode ends in a step (every agent terminated,
or ``max_steps`` reached) is reset inside that step: ``obs`` and the returned
state belong to the new episode, and ``info["final_obs"]`` /
``info["final_global_state"]`` hold the observation reached by the step
*before* the reset (for envs that did not reset they equal ``obs`` /
``state.global_state``), so trainers can bootstrap truncated episodes.
``info["done"]`` (B,) flags the envs that reset and ``info["episode_return"]``
(B, N) their finished episodes' returns; ``info["final_state"]`` is the state
reached before any reset (the returned state itself when no env reset), for
rendering and recording the last step of an episode.  ``info["reward_terms"]`` holds the
named reward terms (they sum to ``reward``) and ``info["events"]`` the task's
events of the step.

**Physics divergence.**  An env whose physics blows up in a step (a NaN or
inf, a joint speed above ``divergence_qvel``, or on the CPU a MuJoCo warning
that it reset the simulation) has that step undone and its episode truncated
and reset: no reward, no events, ``info["diverged"]`` (B,) flags it and
``state.divergences`` (B,) counts each env's divergences over all episodes.
Observations therefore never hold NaN.

**Randomness** comes only from the JAX PRNG keys in the state: ``reset(key)``
with one key splits it into B env keys (``jax.random.split(key, B)``); a
``(B, 2)`` array of keys is used as is, so env i of a batch equals a single env
reset with key ``keys[i:i+1]``.

**Validation.**  ``step`` checks ``actions`` (shape, numeric dtype, finite
values) and raises ``ValueError`` naming the problem; values outside the action
box are clipped.  ``step_unchecked`` is the fast path: it assumes a finite
float32 array of shape (B, N, A) and performs no checks.
"""

from __future__ import annotations

import os
from functools import partial
from typing import Any, NamedTuple

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from .arrays import all_along, array_namespace, traced_for
from .backends import BACKENDS, CpuPhysics
from .config import suggest
from .packing import Packer
from .registry import make_task
from .tasks import Phys, Task

#: XLA options of the CPU engine's jitted task logic.  XLA:CPU runs a jitted
#: function as a graph of small kernels; its default, concurrency-optimised
#: schedule hands independent kernels to other threads, and at the
#: microsecond sizes of a few envs' task logic each hand-off (a thread
#: wake-up) costs more than the kernels it moves.  The memory-optimised
#: schedule chains them instead.  Measured on 2 cores, one ``mjmarl bench
#: --peers`` run each (``benchmarks/results/cpu-scheduler-2026-12-15.json``):
#: PettingZoo agent-steps/s +13 % (picking-4ag-coop) to +37 % (delivery-small-
#: 4ag-twostage), picking-4ag +18 %, coverage-4ag +24 %; B = 1024 within
#: -5 % ... +13 % of the default.
CPU_COMPILER_OPTIONS = {"xla_cpu_scheduler_type": "CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED"}


#: A post-physics output with at least this many elements over the batch (e.g.
#: the observations at large B) is returned as an array of its own instead of
#: being concatenated into its dtype's shared blob (see :class:`Packer`): XLA:CPU
#: copies about 2 ns an element into a concatenation and an extra output costs a
#: few microseconds, so from ~4096 elements on the copy costs more.  Measured at
#: B = 1024: the task logic of coverage-64ag 156 -> 83 ms.
OWN_BLOB_ELEMENTS = 4096


def _cpu_jit(fn):
    """``jax.jit(fn)`` with :data:`CPU_COMPILER_OPTIONS` when JAX computes on the
    CPU, unless the user's ``XLA_FLAGS`` choose a scheduler themselves."""
    if jax.default_backend() != "cpu" or "xla_cpu_scheduler_type" in os.environ.get(
        "XLA_FLAGS", ""
    ):
        return jax.jit(fn)
    return jax.jit(fn, compiler_options=CPU_COMPILER_OPTIONS)


def check_seed(seed) -> int:
    """``seed`` as a Python int, or ValueError unless it is an int in 0..2**64-1
    (a bool, a float, a negative or a larger int is refused)."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an int, got {seed!r}")
    if not 0 <= int(seed) < 2**64:
        raise ValueError(f"seed must lie in 0..2**64-1, got {seed}")
    return int(seed)


def seed_key(seed: int) -> np.ndarray:
    """The (2,) uint32 PRNG key of an episode seed in 0..2**64-1 (:func:`check_seed`):
    ``[seed >> 32, seed & 0xFFFFFFFF]``.

    That is ``jax.random.PRNGKey(seed)`` for seeds below 2**32, and for every seed
    under ``jax_enable_x64``; without x64, ``PRNGKey`` keeps the low 32 bits, so
    ``PRNGKey(2**32 + s)`` equals ``PRNGKey(s)`` and ``PRNGKey(-1)`` equals
    ``PRNGKey(2**32 - 1)``.  Every seed-taking entry point (PettingZoo ``reset``,
    the SB3 VecEnv, evaluation, recording, training) goes through this function, so
    different seeds give different episodes.  Built in NumPy: the JAX call and its
    conversion cost ~450 us of each PettingZoo reset."""
    seed = check_seed(seed)
    return np.array([seed >> 32, seed & 0xFFFFFFFF], np.uint32)


class EnvState(NamedTuple):
    """State of B envs (leading axis B everywhere)."""

    phys: Any  # backend physics state (cpu: (B, nstate) float64 rows)
    task: Any  # the task's state pytree
    t: jax.Array  # (B,) int32 control steps taken in the current episode
    key: jax.Array  # (B, 2) uint32 PRNG keys
    ret: jax.Array  # (B, N) float32 return of the current episode so far
    global_state: jax.Array  # (B, S) float32 state for centralized critics
    divergences: jax.Array  # (B,) int32 physics divergences of each env so far (all episodes)


def _reset_one(task: Task, key):
    """A new episode of one env: (key, task state, qpos, mocap, obs, global state)."""
    key, sub = jax.random.split(key)
    ts, qpos, mocap = task.init(sub)
    obs, gs = task.observe(ts, Phys(qpos, jnp.zeros((task.model.nv,), jnp.float32)))
    return key, ts, qpos, mocap, obs, gs


def _continuous(task: Task, action):
    """Discrete actions (..., N) -> their continuous commands (..., N, A); others
    unchanged (NumPy or JAX, like ``action``)."""
    if task.discrete_table is None:
        return action
    return array_namespace(action).asarray(task.discrete_table)[action]


def _act_one(task: Task, ts, action):
    """Controls of one env's actions (traced), or of a NumPy batch's (the CPU host act)."""
    return task.act(ts, _continuous(task, action))


def _post_packed(task: Task, packer: Packer, blobs, inputs):
    """:func:`_post_one`, packed, of the state in the previous step's packed
    outputs and one env's row of :meth:`BatchEnv._inputs` (uint32 words: qpos and
    qvel as float32, then the actions, float32 or int32 if discrete)."""
    prev = packer.unpack_one(blobs)
    nq, nv = task.model.nq, task.model.nv
    qv = jax.lax.bitcast_convert_type(inputs[: nq + nv], jnp.float32)
    dtype = jnp.float32 if task.discrete_table is None else jnp.int32
    action = jax.lax.bitcast_convert_type(inputs[nq + nv :], dtype)
    if task.discrete_table is None:
        action = action.reshape(task.n_agents, task.act_dim)
    out = _post_one(task, prev["task"], prev["t"], prev["ret"], action, qv[:nq], qv[nq:])
    return packer.pack(out)


def _post_one(task: Task, ts, t, ret, action, qpos, qvel):
    """Everything after the physics substeps of one env, before any auto-reset."""
    action = _continuous(task, action)
    phys = Phys(qpos, qvel)
    upd = task.update(ts, action, phys)
    obs, gs = task.observe(upd.state, phys)
    reward = sum(upd.reward_terms.values())
    t1 = (t + 1).astype(jnp.int32)
    truncated = t1 >= task.max_steps
    return dict(
        unstable=_unstable(qpos, qvel, task.cfg.divergence_qvel),
        task=upd.state,
        t=t1,
        ret=ret + reward,
        obs=obs,
        global_state=gs,
        mocap_pos=upd.mocap_pos,
        reward=reward,
        terminated=upd.terminated,
        truncated=truncated,
        done=all_along(upd.terminated, 0) | truncated,
        reward_terms=upd.reward_terms,
        events=upd.events,
    )


def _unstable(qpos, qvel, bound):
    """One env's physics blew up: a non-finite value or a speed beyond ``bound``."""
    finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
    return ~finite | (jnp.max(jnp.abs(qvel), initial=0.0) > bound)


def _mask_diverged_one(bad, ts, ret, out):
    """``out`` of an env whose physics diverged: the step is undone and the episode
    truncated (no reward, no events, the task state before the step)."""

    def keep(x, y):
        return jnp.where(bad, x, y)

    zero = jax.tree.map(lambda x: keep(jnp.zeros_like(x), x), out)
    return {
        **out,
        "task": jax.tree.map(keep, ts, out["task"]),
        "ret": keep(ret, out["ret"]),
        "reward": zero["reward"],
        "reward_terms": zero["reward_terms"],
        "events": zero["events"],
        "terminated": zero["terminated"],
        "truncated": out["truncated"] | bad,
        "done": out["done"] | bad,
    }


def _autoreset_one(task: Task, done, key, ts, t, ret, obs, gs, mocap):
    """Replace an env that is ``done`` by a new episode drawn with its own key.

    An env's key advances only when it resets, so each env's trajectory depends
    on its own key and actions alone.
    """
    key_r, ts_r, qpos_r, mocap_r, obs_r, gs_r = _reset_one(task, key)

    def sel(a, b):
        return jax.tree.map(lambda x, y: jnp.where(done, x, y), a, b)

    return dict(
        key=sel(key_r, key),
        task=sel(ts_r, ts),
        t=jnp.where(done, 0, t).astype(jnp.int32),
        ret=jnp.where(done, 0.0, ret),
        obs=sel(obs_r, obs),
        global_state=sel(gs_r, gs),
        mocap_pos=sel(mocap_r, mocap),
        qpos_reset=qpos_r,
    )


def _autoreset_out(task: Task, done, key, out):
    """:func:`_autoreset_one` of the post-physics dict ``out`` of one env."""
    return _autoreset_one(
        task,
        done,
        key,
        out["task"],
        out["t"],
        out["ret"],
        out["obs"],
        out["global_state"],
        out["mocap_pos"],
    )


def _autoreset_packed(task: Task, packer: Packer, done, key, blobs):
    """:func:`_autoreset_out` of one env's packed post-physics outputs: those
    outputs (packed) with the new episode's task state, step count, return,
    observation, global state and mocap poses if ``done``, the env's next key and
    the new episode's qpos.  The step's reward, events, ... stay as they were."""
    out = packer.unpack_one(blobs)
    r = _autoreset_out(task, done, key, out)
    fresh = ("task", "t", "ret", "obs", "global_state", "mocap_pos")
    return packer.pack({**out, **{k: r[k] for k in fresh}}), r["key"], r["qpos_reset"]


def _fused_one(task: Task, physics, m, data0, d, ts, t, key, ret, div, action):
    """One control step of one env on MJX: actions, substeps, task logic, auto-reset.

    MJX never checks for NaN: an env whose state turns non-finite or too fast
    is rolled back to its state before the step and truncated (``diverged``).
    """
    d1 = physics.step_one(m, d, _act_one(task, ts, action))
    bad = _unstable(d1.qpos, d1.qvel, task.cfg.divergence_qvel)
    d = jax.tree.map(lambda a, b: jnp.where(bad, a, b), d, d1)
    out = _mask_diverged_one(bad, ts, ret, _post_one(task, ts, t, ret, action, d.qpos, d.qvel))
    r = _autoreset_out(task, out["done"], key, out)
    d_end = d.replace(mocap_pos=out["mocap_pos"])
    d_reset = physics.reset_one(data0, r["qpos_reset"], r["mocap_pos"])
    d_new = jax.tree.map(lambda a, b: jnp.where(out["done"], a, b), d_reset, d_end)
    div = (div + bad).astype(jnp.int32)
    state = EnvState(d_new, r["task"], r["t"], r["key"], r["ret"], r["global_state"], div)
    info = {
        "final_obs": out["obs"],
        "final_global_state": out["global_state"],
        "episode_return": out["ret"],
        "reward_terms": out["reward_terms"],
        "events": out["events"],
        "done": out["done"],
        "diverged": bad,
    }
    return state, r["obs"], out["reward"], out["terminated"], out["truncated"], info


def check_n_steps(n_steps) -> int:
    """``n_steps`` of a rollout as an int, or ValueError unless it is a positive int."""
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive int, got {n_steps!r}")
    return int(n_steps)


def _traj_step(obs, actions, global_state, rew, term, trunc, info, extras) -> dict:
    """One step of a :meth:`BatchEnv.rollout` trajectory (what was seen and what came)."""
    return dict(
        obs=obs,
        actions=actions,
        reward=rew,
        terminated=term,
        truncated=trunc,
        done=info["done"],
        final_obs=info["final_obs"],
        global_state=global_state,
        final_global_state=info["final_global_state"],
        **extras,
    )


class BatchEnv:
    """B envs of one task on one physics backend (see the module docs)."""

    def __init__(self, task: Task, num_envs: int, backend: str = "cpu", threads: int | None = None):
        if (
            not isinstance(num_envs, (int, np.integer))
            or isinstance(num_envs, bool)
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if backend not in BACKENDS:
            raise ValueError(
                f"unknown backend {backend!r}; choose one of {BACKENDS}."
                f"{suggest(backend, BACKENDS)}"
            )
        self.task = task
        self.num_envs = int(num_envs)
        self.backend_name = backend
        # the array module of the engine's host-side arrays (keys, zeros of a reset):
        # NumPy on the CPU backend, whose reset and step are host calls
        self._xp = jnp if backend == "mjx" else np
        self.n_agents = task.n_agents
        if backend == "mjx":
            if getattr(task.cfg, "robot", "planar") == "wheeled":
                raise ValueError(
                    'backend="mjx" does not support robot="wheeled": its wheel and caster '
                    "contacts with the floor (32 DOFs and 24 contact slots for 4 robots vs 12 "
                    "and 16) made each MJX physics step 3x slower than the planar robot's, "
                    'and their agreement with MuJoCo C is untested; use robot="planar" on '
                    'MJX (the wheeled robot runs on backend="cpu")'
                )
            from .backends.mjx import MjxPhysics

            self.physics = MjxPhysics(task.model, self.num_envs, task.substeps, task.cfg.impl)
        else:
            self.physics = CpuPhysics(task.model, self.num_envs, task.substeps, threads)
        self.observation_space = gymnasium.spaces.Box(task.obs_low, task.obs_high, dtype=np.float32)
        self.discrete = task.discrete_table is not None
        if self.discrete:
            self.action_space = gymnasium.spaces.Discrete(len(task.discrete_table))
            self.action_shape = (self.num_envs, self.n_agents)
            self.action_dtype = np.int32
        else:
            self.action_space = gymnasium.spaces.Box(
                task.action_low, task.action_high, dtype=np.float32
            )
            self.action_shape = (self.num_envs, self.n_agents, task.act_dim)
            self.action_dtype = np.float32
        self.global_state_space = gymnasium.spaces.Box(
            task.state_low, task.state_high, dtype=np.float32
        )
        jit = jax.jit if backend == "mjx" else _cpu_jit

        def batched(fn):
            """``fn`` jitted over the batch; on the CPU traced for its size (see
            :func:`mjmarl.arrays.take`)."""
            return jit(jax.vmap(fn if backend == "mjx" else traced_for(self.num_envs, fn)))

        self._reset = batched(partial(_reset_one, task))
        # a leaf of >= OWN_BLOB_ELEMENTS elements over the batch is a blob of its own
        self._packer = Packer(self._post_shapes(), own_blob=-(-OWN_BLOB_ELEMENTS // self.num_envs))
        if backend != "mjx":
            # the CPU step's task logic takes the previous step's packed outputs
            # (see _state_blobs) and qpos, qvel and the actions as one array (see
            # _inputs); act runs on the host, under NumPy (see _host_act)
            self._post = batched(partial(_post_packed, task, self._packer))
            nqv = task.model.nq + task.model.nv
            self._in_buf = np.zeros(
                (self.num_envs, nqv + int(np.prod(self.action_shape[1:]))), np.uint32
            )
            self._in_qv = self._in_buf[:, :nqv].view(np.float32)
            self._in_act = self._in_buf[:, nqv:].view(self.action_dtype)
            self._autoreset = batched(partial(_autoreset_packed, task, self._packer))
            self._last = None  # (task, t, ret, blobs) of the state the last step returned
            self._zero_out = None  # zero outputs, the fill of a state packed on the host
            self._out_buffers = None  # see _reuse_outputs
            self._auto_reset = True  # see _without_autoreset
        self._mask = jit(jax.vmap(_mask_diverged_one))
        if backend == "mjx":
            one = partial(_fused_one, task, self.physics)
            self._fused = jax.jit(jax.vmap(one, in_axes=(None, None, 0, 0, 0, 0, 0, 0, 0)))
            self._rollout = jax.jit(self._rollout_impl, static_argnums=(2, 3))

    # ------------------------------------------------------------------ API
    def reset(self, key) -> tuple[EnvState, jax.Array]:
        keys = self._keys(key)
        key_next, ts, qpos, mocap, obs, gs = self._reset(keys)
        if self.backend_name == "mjx":
            phys = self.physics.initial(qpos, mocap)
        else:
            phys = self.physics.initial(np.asarray(qpos), np.asarray(mocap))
        state = self._initial_state(phys, ts, key_next, gs, self.num_envs)
        if self.backend_name == "mjx":
            # commit every array to the device, as the step's outputs are: a state
            # mixing committed and uncommitted arrays would compile the step twice
            state, obs = jax.device_put((state, obs), self.physics.device)
        else:
            # host arrays, as the CPU step returns: jit caches a device array and a
            # NumPy array of the same shape separately, so a state fresh from reset
            # would compile the task logic a second time at the second step
            state, obs = jax.tree.map(np.asarray, (state, obs))
        return state, obs

    def step(self, state: EnvState, actions):
        """Validated step: raises ValueError on a bad action array."""
        if self.backend_name == "mjx" and isinstance(actions, jax.Array):
            return self.step_unchecked(state, self._check_device_actions(actions))
        return self.step_unchecked(state, self.check_actions(actions))

    def step_unchecked(self, state: EnvState, actions):
        """Fast path: a finite float32 (B, N, A) array, or int32 (B, N) in range if discrete.

        Nothing is checked; NaN actions would reach the physics.
        """
        if self.backend_name == "mjx":
            return self._fused(
                self.physics.mjx_model, self.physics.data0, *self._carry(state), actions
            )
        blobs = self._state_blobs(state)
        rows, warned = self.physics.step(state.phys, self._host_act(state, actions))
        out_blobs = self._post(blobs, self._inputs(rows, actions))
        out = self._packer.unpack(out_blobs) if self._out_buffers is None else self._into(out_blobs)
        # the post-physics jit flags non-finite and too-fast states itself (cheaper
        # than NumPy passes here); a rare diverged env has its step undone and the
        # task logic rerun on the restored physics (see _mask_diverged_one).
        # np.count_nonzero: a fraction of the cost of ndarray.any() on small arrays
        bad = out["unstable"] if warned is None else warned | out["unstable"]
        any_bad = np.count_nonzero(bad) > 0
        if any_bad:
            rows[bad] = state.phys[bad]
            out = self._packer.unpack(self._post(blobs, self._inputs(rows, actions)))
            out = jax.tree.map(np.asarray, self._mask(bad, state.task, state.ret, out))
            out_blobs = jax.device_put(self._packer.pack_host(out))
        done = out["done"]
        obs = out["obs"]
        info = {
            "final_obs": obs,
            "final_global_state": out["global_state"],
            "episode_return": out["ret"],
            "reward_terms": out["reward_terms"],
            "events": out["events"],
            "done": done,
            "diverged": bad,
        }
        div = state.divergences + bad if any_bad else state.divergences
        key, qpos_reset, final = state.key, None, None
        any_done = np.count_nonzero(done) > 0
        new_episodes = any_done and self._auto_reset
        if new_episodes:
            # only steps in which an episode ends pay for drawing new episodes
            final_phys = self.physics.with_mocap(rows, out["mocap_pos"])
            final = self._state_from(final_phys, key, out, div)
            out_blobs, key, qpos_reset = self._autoreset(done, state.key, out_blobs)
            key, qpos_reset = np.asarray(key), np.asarray(qpos_reset)
            out = self._packer.unpack(out_blobs)  # reward, terminated, ... unchanged
            obs = out["obs"]
        phys = self.physics.merge(rows, done, new_episodes, qpos_reset, out["mocap_pos"])
        new = self._state_from(phys, key, out, div)
        self._last = (new.task, new.t, new.ret, out_blobs)  # views of out_blobs
        info["final_state"] = new if final is None else final
        return new, obs, out["reward"], out["terminated"], out["truncated"], info

    def _reuse_outputs(self) -> BatchEnv:
        """Have each step write its task outputs into one of two alternating host
        buffers whose views (the output pytree) are built once, instead of building
        views of every step's own outputs (a slice, a dtype view or reshape per leaf
        and the pytree): in an in-process A/B at B = 1 the PettingZoo step of
        delivery-tiny-2ag took ~25 us less of its ~275 us.

        For an owner of the states only (the PettingZoo wrapper): it passes
        ``step`` nothing but the state the last step (or ``reset``) returned, and
        is done with a step's results (observations, rewards, infos, the state)
        before the step after next overwrites them.  Steps give the same values
        either way.  CPU backend."""
        self._need("cpu", "_reuse_outputs")
        if self._out_buffers is None:
            pairs = []
            for _ in range(2):
                bufs = self._packer.zeros(self.num_envs)
                pairs.append((bufs, self._packer.unpack(bufs)))
            self._out_buffers = pairs
            self._next_buffer = 0
        return self

    def _without_autoreset(self) -> BatchEnv:
        """Leave envs whose episode ended at their final state instead of starting
        new episodes in them: the returned state is then ``info["final_state"]``.

        For an owner that resets by itself and never steps an ended env (the
        PettingZoo wrapper, whose ``agents`` empty at an episode end): it skips the
        auto-reset's work and its compile (~1-2 s at the first episode end unless
        :meth:`warmup` ran), and its state, ``state()`` and ``render()`` stay at the
        episode's last step.  CPU backend."""
        self._need("cpu", "_without_autoreset")
        self._auto_reset = False
        return self

    def _into(self, blobs):
        """The output pytree of ``blobs``: copied into the buffer the step before
        last filled (see :meth:`_reuse_outputs`)."""
        j = self._next_buffer
        self._next_buffer = 1 - j
        bufs, views = self._out_buffers[j]
        for dst, src in zip(bufs, blobs, strict=True):
            np.copyto(dst, src)
        return views

    def _inputs(self, rows, actions) -> np.ndarray:
        """The CPU task logic's host input, (B, nq + nv + actions) uint32 words:
        each env's qpos and qvel as float32 (rounded from ``rows``' float64), then
        its actions, bit for bit.  One argument instead of two: each NumPy
        argument of a jitted call cost ~3.5 us at B = 1.  The buffer is reused:
        the engine reads each call's outputs, so the call is done with it, before
        the next fill."""
        self._in_qv[...] = rows[:, self.physics.sl_qv]
        self._in_act[...] = actions.reshape(self._in_act.shape)
        return self._in_buf

    def _host_act(self, state: EnvState, actions) -> np.ndarray:
        """Controls (B, nu) of ``actions``: ``task.act`` on the host, under NumPy.

        The task's act is a few array ops; a jitted call of it cost more than
        the ops (33-36 us of a 240-270 us PettingZoo step at B = 1), so the CPU
        engine runs the same function on NumPy batches (see
        :mod:`mjmarl.arrays`; the MJX backend traces it)."""
        ts = state.task
        if self._last is None or ts is not self._last[0]:  # not the last step's NumPy views
            ts = jax.tree.map(np.asarray, ts)
        return _act_one(self.task, ts, np.asarray(actions))

    def _state_blobs(self, state: EnvState):
        """``state``'s task state, step count and return packed as the CPU task
        logic takes them: the last step's own output blobs (no conversion at the
        jit boundary) when ``state`` is the state that step returned, else packed
        here (after resets, or for a state built elsewhere)."""
        last = self._last
        if (
            last is not None
            and last[0] is state.task
            and last[1] is state.t
            and last[2] is state.ret
        ):
            return last[3]
        if self._zero_out is None:
            self._zero_out = self._packer.unpack(self._packer.zeros(self.num_envs))
        # JAX arrays like the step's own outputs: jit caches NumPy and JAX arguments
        # separately, and one kind for both keeps the task logic compiled once
        return jax.device_put(
            self._packer.pack_host(
                {**self._zero_out, "task": state.task, "t": state.t, "ret": state.ret}
            )
        )

    @staticmethod
    def _state_from(phys, key, out, div) -> EnvState:
        return EnvState(phys, out["task"], out["t"], key, out["ret"], out["global_state"], div)

    @property
    def sim(self):
        """MJX only: the ``(mjx_model, data0)`` pytree that :meth:`pure_step` takes.

        Pass it as an argument of your own jitted function (never close over it)."""
        self._need("mjx", "sim")
        return (self.physics.mjx_model, self.physics.data0)

    def pure_step(self, sim, state: EnvState, actions):
        """MJX only: :meth:`step_unchecked` as a pure JAX function of ``(sim, state, actions)``.

        Use it inside your own ``jit``/``lax.scan`` (e.g. a trainer that keeps
        the whole update on the device), with ``sim = env.sim`` passed in as an
        argument."""
        self._need("mjx", "pure_step")
        m, d0 = sim
        return self._fused(m, d0, *self._carry(state), actions)

    def pure_reset(self, sim, keys) -> tuple[EnvState, jax.Array]:
        """MJX only: :meth:`reset` of ``len(keys)`` envs as a pure JAX function.

        ``keys`` is a (B', 2) array of env keys (env ``i`` equals the env that
        :meth:`reset` draws from ``keys[i]``); ``sim = env.sim``.  For use
        inside your own ``jit`` / ``shard_map`` (see :mod:`mjmarl.multidevice`)."""
        self._need("mjx", "pure_reset")
        key_next, ts, qpos, mocap, obs, gs = self._reset(keys)
        phys = self.physics.reset_batch(sim[1], qpos, mocap)
        return self._initial_state(phys, ts, key_next, gs, keys.shape[0]), obs

    def _initial_state(self, phys, ts, key, global_state, b: int) -> EnvState:
        """The state of ``b`` envs at the start of their first episode (its zeros
        made by NumPy on the CPU backend: each ``jnp.zeros`` is a dispatched
        computation, ~200 us of an ~840 us PettingZoo reset there)."""
        xp = self._xp
        zeros = xp.zeros((b, self.n_agents), np.float32)
        t = xp.zeros((b,), np.int32)
        return EnvState(phys, ts, t, key, zeros, global_state, xp.zeros((b,), np.int32))

    def _need(self, backend: str, what: str) -> None:
        if self.backend_name != backend:
            raise ValueError(
                f"{what} needs backend={backend!r} (this env runs on {self.backend_name!r})"
            )

    @staticmethod
    def _carry(state: EnvState):
        return state.phys, state.task, state.t, state.key, state.ret, state.divergences

    def _rollout_impl(self, state, obs, policy, n_steps, m, data0, key, step_fn=None):
        """The MJX rollout's ``lax.scan``; ``step_fn(sim, state, actions)`` defaults to
        :meth:`pure_step` (:mod:`mjmarl.multidevice` passes a sharded one)."""
        step_fn = self.pure_step if step_fn is None else step_fn

        def body(carry, k):
            st, ob = carry
            out = policy(ob, k)
            actions, extras = out if isinstance(out, tuple) else (out, {})
            st2, ob2, *out = step_fn((m, data0), st, actions)
            return (st2, ob2), _traj_step(ob, actions, st.global_state, *out, extras)

        (state, obs), traj = jax.lax.scan(body, (state, obs), jax.random.split(key, n_steps))
        return state, obs, traj

    def rollout(self, state: EnvState, obs, policy, n_steps: int, key):
        """``n_steps`` steps under ``policy(obs, key) -> actions`` (or ``(actions, extras)``).

        Returns ``(state, obs, traj)``: the state and observation after the last
        step and a dict of (n_steps, B, ...) arrays: ``obs`` (seen before each
        step), ``actions``, ``reward``, ``terminated``, ``truncated``, ``done``,
        ``final_obs``, ``global_state``, ``final_global_state`` and the policy's
        ``extras``.  On MJX the whole rollout is one ``lax.scan`` on the device
        (``policy`` must be a JAX function and is static: pass the same function
        object to reuse the compiled rollout); on CPU it is a Python loop over
        :meth:`step_unchecked` with the same outputs.
        """
        n_steps = check_n_steps(n_steps)
        if self.backend_name == "mjx":
            m, d0 = self.physics.mjx_model, self.physics.data0
            return self._rollout(state, obs, policy, n_steps, m, d0, key)
        steps = []
        for k in jax.random.split(key, n_steps):
            out = policy(obs, k)
            actions, extras = out if isinstance(out, tuple) else (out, {})
            gs = state.global_state
            state, obs2, *out = self.step_unchecked(state, np.asarray(actions))
            steps.append(_traj_step(obs, actions, gs, *out, extras))
            obs = obs2
        traj = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *steps)
        return state, obs, traj

    def _check_device_actions(self, actions: jax.Array) -> jax.Array:
        """Checks of a device array without copying it to the host (one sync)."""
        what = "(num_envs, n_agents)" if self.discrete else "(num_envs, n_agents, act_dim)"
        if actions.shape != self.action_shape:
            raise ValueError(
                f"actions must have shape {what} = {self.action_shape}, got {actions.shape}"
            )
        if self.discrete:
            if not jnp.issubdtype(actions.dtype, jnp.integer):
                raise ValueError(f"discrete actions must be integers, got dtype {actions.dtype}")
            k = self.action_space.n
            if not bool(jnp.all((actions >= 0) & (actions < k))):
                raise ValueError(f"discrete actions must lie in 0..{k - 1}")
            return actions.astype(jnp.int32)
        if not (
            jnp.issubdtype(actions.dtype, jnp.floating)
            or jnp.issubdtype(actions.dtype, jnp.integer)
        ):
            raise ValueError(f"actions must be a real numeric array, got dtype {actions.dtype}")
        actions = actions.astype(jnp.float32)
        if not bool(jnp.all(jnp.isfinite(actions))):
            self.check_actions(np.asarray(actions))  # copies to the host only to name the entry
        return actions

    def warmup(self) -> BatchEnv:
        """Compile every jitted piece now (reset, post-physics, auto-reset; on MJX
        the fused step).

        Otherwise the auto-reset compiles at the first episode end, inside
        whatever loop is running then (benchmarks call this first).
        """
        state, _ = self.reset(jax.random.PRNGKey(0))
        zeros = np.zeros(self.action_shape, self.action_dtype)
        if self.backend_name == "mjx":
            jax.block_until_ready(self.step_unchecked(state, jnp.asarray(zeros)))
            return self
        blobs = self._post(self._state_blobs(state), self._inputs(state.phys, zeros))
        if self._auto_reset:
            self._autoreset(np.ones((self.num_envs,), bool), state.key, blobs)
        self.step_unchecked(state, zeros)
        return self

    def global_state(self, state: EnvState) -> jax.Array:
        """(B, S) global state of the current step, for centralized critics."""
        return state.global_state

    # ------------------------------------------------------------ helpers
    def _post_shapes(self):
        """Shapes of :func:`_post_one`'s outputs for one env (for the packer)."""
        n, nq, nv = self.n_agents, self.task.model.nq, self.task.model.nv
        ts = jax.eval_shape(lambda k: self.task.init(k)[0], jax.random.PRNGKey(0))
        f32 = jnp.float32

        def spec(shape, dtype=f32):
            return jax.ShapeDtypeStruct(shape, dtype)

        return jax.eval_shape(
            partial(_post_one, self.task),
            ts,
            spec((), jnp.int32),
            spec((n,)),
            spec(self.action_shape[1:], self.action_dtype),
            spec((nq,)),
            spec((nv,)),
        )

    def _keys(self, key):
        """(B, 2) env keys of ``reset(key)``: NumPy on the CPU backend, whose reset
        is a host call (a JAX conversion of a (1, 2) key cost ~60 us of it), and
        one kind of array either way, so the reset compiles once."""
        xp = self._xp
        key = xp.asarray(key)
        if key.dtype != np.uint32 or key.shape[-1:] != (2,) or key.ndim not in (1, 2):
            raise ValueError(
                "reset(key) needs a jax.random.PRNGKey (shape (2,), uint32) or a (B, 2) "
                f"array of them; got shape {key.shape} dtype {key.dtype}"
            )
        if key.ndim == 1:
            return xp.asarray(jax.random.split(key, self.num_envs))
        if key.shape[0] != self.num_envs:
            raise ValueError(f"reset got {key.shape[0]} keys for num_envs={self.num_envs}")
        return key

    def check_actions(self, actions) -> np.ndarray:
        """``actions`` as the fast path's array, or ValueError naming the problem.

        Continuous tasks take a finite (B, N, A) array (cast to float32);
        ``action_mode="discrete"`` takes integers in [0, k) of shape (B, N).
        """
        a = np.asarray(actions)
        what = "(num_envs, n_agents)" if self.discrete else "(num_envs, n_agents, act_dim)"
        if a.shape != self.action_shape:
            raise ValueError(f"actions must have shape {what} = {self.action_shape}, got {a.shape}")
        if self.discrete:
            if a.dtype.kind not in "iu":
                raise ValueError(f"discrete actions must be integers, got dtype {a.dtype}")
            k = self.action_space.n
            bad = (a < 0) | (a >= k)
            if bad.any():
                b, n = np.argwhere(bad)[0]
                raise ValueError(
                    f"discrete action {a[b, n]} of env {b}, agent {n} is outside 0..{k - 1}"
                )
            return a.astype(np.int32)
        if a.dtype.kind not in "fiu":
            raise ValueError(f"actions must be a real numeric array, got dtype {a.dtype}")
        a = a.astype(np.float32)
        bad = ~np.isfinite(a)
        if bad.any():
            b, n, c = np.argwhere(bad)[0]
            raise ValueError(
                f"actions contain non-finite values (NaN or inf), first at env {b}, agent {n}, "
                f"channel {c}: {a[b, n, c]}"
            )
        return a

    def replace_phys(self, state: EnvState, env, *, qpos=None, qvel=None) -> EnvState:
        """``state`` with env ``env``'s qpos and/or qvel replaced (tests and tools)."""
        return state._replace(phys=self.physics.replace(state.phys, env, qpos=qpos, qvel=qvel))

    def qpos(self, state: EnvState) -> np.ndarray:
        """(B, nq) joint positions (float64 on CPU, float32 on MJX)."""
        if self.backend_name == "mjx":
            return np.asarray(state.phys.qpos)
        return state.phys[:, self.physics.sl_qpos]


def make_batch(
    name: str, num_envs: int = 1, backend: str = "cpu", *, threads: int | None = None, **overrides
) -> BatchEnv:
    """Batched env of preset ``name`` (see :func:`mjmarl.list_tasks`).

    ``overrides`` replace fields of the preset's Config (validated); ``threads``
    is the CPU backend's thread count (default: all CPUs).
    """
    return BatchEnv(make_task(name, **overrides), num_envs, backend, threads)
