"""The backend-neutral core of a step: state, one-env reset, post-physics task step,
divergence masking, auto-reset, rollouts.

Each piece is written once, for one env, and every backend (see
:mod:`mjmarl.backends`) vmaps and jits it its own way: the CPU backend around
MuJoCo C's batch step, the MJX backend fused with the physics.  Backends never
import this module; the engine hands them a :class:`TaskCore`.

A task with a lidar (``task.lidar``) gets its readings from the poses a backend
hands over (:class:`mjmarl.sensors.Frames`): :meth:`TaskCore.post` takes the
frames of the stepped physics, and a reset takes ``sense(qpos, mocap_pos) ->
Frames``, the backend's kinematics of a new episode's first pose (or its frames
ready-made, :meth:`TaskCore.first_obs`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjmarl.tasks import Phys, Task
from mjmarl.util.arrays import all_along, array_namespace


class EnvState(NamedTuple):
    """State of B envs (leading axis B everywhere)."""

    phys: Any  # backend physics state (cpu: (B, nstate) float64 rows; mjx: mjx.Data)
    task: Any  # the task's state pytree
    t: jax.Array  # (B,) int32 control steps taken in the current episode
    key: jax.Array  # (B, 2) uint32 PRNG keys
    ret: jax.Array  # (B, N) float32 return of the current episode so far
    global_state: jax.Array  # (B, S) float32 state for centralized critics
    divergences: jax.Array  # (B,) int32 physics divergences of each env so far (all episodes)


def task_controls(task: Task, ts, action):
    """Controls of one env's actions (traced), or of a NumPy batch's (``task.act``
    runs under NumPy and JAX alike, see :mod:`mjmarl.util.arrays`)."""
    return task.act(ts, continuous(task, action))


def continuous(task: Task, action):
    """Discrete actions (..., N) -> their continuous commands (..., N, A); others
    unchanged (NumPy or JAX, like ``action``)."""
    if task.discrete_table is None:
        return action
    return array_namespace(action).asarray(task.discrete_table)[action]


def unstable(qpos, qvel, bound):
    """One env's physics blew up: a non-finite value or a speed beyond ``bound``."""
    finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
    return ~finite | (jnp.max(jnp.abs(qvel), initial=0.0) > bound)


def mask_diverged(bad, ts, ret, out):
    """``out`` (:meth:`TaskCore.post`) of an env whose physics diverged: the step is
    undone and the episode truncated (no reward, no events, the task state before
    the step)."""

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


def step_info(out, diverged) -> dict:
    """The ``info`` dict of a step from its post-physics outputs (before any reset)."""
    return {
        "final_obs": out["obs"],
        "final_global_state": out["global_state"],
        "episode_return": out["ret"],
        "reward_terms": out["reward_terms"],
        "events": out["events"],
        "done": out["done"],
        "diverged": diverged,
    }


def state_from(phys, key, out, divergences) -> EnvState:
    """The :class:`EnvState` of physics ``phys``, keys ``key`` and the task outputs ``out``."""
    return EnvState(phys, out["task"], out["t"], key, out["ret"], out["global_state"], divergences)


def traj_step(obs, actions, global_state, rew, term, trunc, info, extras) -> dict:
    """One step of a rollout trajectory (what was seen and what came)."""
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


def _policy_actions(policy, obs, key):
    out = policy(obs, key)
    return out if isinstance(out, tuple) else (out, {})


def scan_rollout(step_fn: Callable, sim, state, obs, policy, n_steps: int, key):
    """``n_steps`` steps of ``step_fn(sim, state, actions)`` under ``policy(obs, key)``
    as one ``lax.scan``: a pure JAX function (see :meth:`BatchEnv.rollout` for the
    outputs), for use inside ``jit`` with a pure step (``BatchEnv.pure_step`` or the
    sharded one of :mod:`mjmarl.engine.multidevice`)."""

    def body(carry, k):
        st, ob = carry
        actions, extras = _policy_actions(policy, ob, k)
        st2, ob2, *out = step_fn(sim, st, actions)
        return (st2, ob2), traj_step(ob, actions, st.global_state, *out, extras)

    (state, obs), traj = jax.lax.scan(body, (state, obs), jax.random.split(key, n_steps))
    return state, obs, traj


def loop_rollout(step_fn: Callable, state, obs, policy, n_steps: int, key):
    """:func:`scan_rollout`'s outputs from a Python loop over ``step_fn(state, actions)``
    (a host step, fed NumPy actions), stacked as JAX arrays."""
    steps = []
    for k in jax.random.split(key, n_steps):
        actions, extras = _policy_actions(policy, obs, k)
        gs = state.global_state
        state, obs2, *out = step_fn(state, np.asarray(actions))
        steps.append(traj_step(obs, actions, gs, *out, extras))
        obs = obs2
    traj = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *steps)
    return state, obs, traj


#: the post-physics outputs that :meth:`TaskCore.autoreset` replaces by the new episode's
FRESH = ("task", "t", "ret", "obs", "global_state", "mocap_pos")


class TaskCore:
    """The backend-neutral step pieces of one task, each for one env, and the
    helpers a backend builds its step from (the module's functions, so that a
    backend needs nothing but this object)."""

    def __init__(self, task: Task):
        self.task = task

    def controls(self, ts, action):
        """:func:`task_controls` of this task."""
        return task_controls(self.task, ts, action)

    def init(self, key):
        """A new episode's state of one env: (next key, task state, qpos, mocap)."""
        key, sub = jax.random.split(key)
        ts, qpos, mocap = self.task.init(sub)
        return key, ts, qpos, mocap

    def first_obs(self, ts, qpos, frames=None):
        """(obs, global state) of one env at rest at ``qpos`` (``frames``: the
        sensor poses there, when the task has a lidar)."""
        task = self.task
        zeros = jnp.zeros((task.model.nv,), jnp.float32)
        return task.observe(ts, Phys(qpos, zeros, self.lidar(frames)))

    def lidar(self, frames):
        """The task's lidar block of ``frames`` (one env), or None without a lidar."""
        return None if frames is None else self.task.lidar.read(frames)

    def reset(self, key, sense=None):
        """A new episode of one env: (key, task state, qpos, mocap, obs, global state).
        ``sense(qpos, mocap) -> Frames`` is needed when the task has a lidar."""
        key, ts, qpos, mocap = self.init(key)
        frames = None if sense is None else sense(qpos, mocap)
        return (key, ts, qpos, mocap, *self.first_obs(ts, qpos, frames))

    def post(self, ts, t, ret, action, qpos, qvel, frames=None):
        """Everything after the physics substeps of one env, before any auto-reset
        (``frames``: the sensor poses of the stepped physics, with a lidar)."""
        task = self.task
        action = continuous(task, action)
        phys = Phys(qpos, qvel, self.lidar(frames))
        upd = task.update(ts, action, phys)
        obs, gs = task.observe(upd.state, phys)
        reward = sum(upd.reward_terms.values())
        t1 = (t + 1).astype(jnp.int32)
        truncated = t1 >= task.max_steps
        return dict(
            unstable=unstable(qpos, qvel, task.cfg.divergence_qvel),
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

    def unstable(self, qpos, qvel):
        """:func:`unstable` with this task's ``divergence_qvel``."""
        return unstable(qpos, qvel, self.task.cfg.divergence_qvel)

    mask_diverged = staticmethod(mask_diverged)
    step_info = staticmethod(step_info)
    state_from = staticmethod(state_from)
    fresh = FRESH
    traj_step = staticmethod(traj_step)
    scan_rollout = staticmethod(scan_rollout)
    loop_rollout = staticmethod(loop_rollout)

    def autoreset(self, done, key, out, sense=None):
        """The outputs :data:`FRESH` of post-physics ``out``, with a new episode drawn
        from the env's own key in their place if ``done``; also ``key`` (the next
        key) and ``qpos_reset`` (the new episode's qpos, for the backend's physics).
        ``sense`` as in :meth:`reset`.

        An env's key advances only when it resets, so each env's trajectory depends
        on its own key and actions alone."""
        return self.select_reset(done, key, self.reset(key, sense), out)

    def select_reset(self, done, key, new, out):
        """:meth:`autoreset` with the new episode drawn from ``key`` given: ``new`` is
        :meth:`reset`'s tuple (for a backend that senses new episodes outside the
        jitted call)."""
        key_r, ts_r, qpos_r, mocap_r, obs_r, gs_r = new

        def sel(a, b):
            return jax.tree.map(lambda x, y: jnp.where(done, x, y), a, b)

        return dict(
            key=sel(key_r, key),
            task=sel(ts_r, out["task"]),
            t=jnp.where(done, 0, out["t"]).astype(jnp.int32),
            ret=jnp.where(done, 0.0, out["ret"]),
            obs=sel(obs_r, out["obs"]),
            global_state=sel(gs_r, out["global_state"]),
            mocap_pos=sel(mocap_r, out["mocap_pos"]),
            qpos_reset=qpos_r,
        )

    def initial_state(self, xp, phys, ts, key, global_state, b: int) -> EnvState:
        """The state of ``b`` envs at the start of their first episode, its zeros
        made by the array module ``xp`` (NumPy where the step is a host call: each
        ``jnp.zeros`` is a dispatched computation)."""
        zeros = xp.zeros((b, self.task.n_agents), np.float32)
        t = xp.zeros((b,), np.int32)
        return EnvState(phys, ts, t, key, zeros, global_state, xp.zeros((b,), np.int32))

    def post_shapes(self, action_shape: tuple, action_dtype):
        """Shapes of :meth:`post`'s outputs for one env of actions ``action_shape``."""
        task = self.task
        n, nq, nv = task.n_agents, task.model.nq, task.model.nv
        ts = jax.eval_shape(lambda k: task.init(k)[0], jax.random.PRNGKey(0))

        def spec(shape, dtype=jnp.float32):
            return jax.ShapeDtypeStruct(shape, dtype)

        lidar = task.lidar
        frames = (
            None
            if lidar is None
            else type(lidar.frame_shapes())(*(spec(s) for s in lidar.frame_shapes()))
        )
        return jax.eval_shape(
            self.post,
            ts,
            spec((), jnp.int32),
            spec((n,)),
            spec(action_shape, action_dtype),
            spec((nq,)),
            spec((nv,)),
            frames,
        )
