"""The batched env's front: :class:`BatchEnv` and :func:`make_batch`.

It validates what users pass (actions, keys, seeds, options), holds the spaces,
and hands the work to a backend object from :data:`mjmarl.backends.BACKENDS`;
it never branches on the backend's name.  See :mod:`mjmarl.engine` for the API.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from mjmarl.backends import BACKENDS, supporting
from mjmarl.config import suggest
from mjmarl.engine.core import EnvState, TaskCore, loop_rollout
from mjmarl.engine.registry import make_task
from mjmarl.tasks import Task
from mjmarl.tasks.groups import check_groups
from mjmarl.util.arrays import pad_last
from mjmarl.util.forking import check_not_forked

#: the entry of the state vector in a camera env's dict observations
STATE = "state"


class UnsupportedError(ValueError, NotImplementedError):
    """A feature this env's backend does not have; the message names the backends
    that have it (a ValueError, as every bad argument, and a NotImplementedError)."""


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
    different seeds give different episodes.  Built in NumPy, which is cheaper per
    PettingZoo reset than the JAX call and its conversion."""
    seed = check_seed(seed)
    return np.array([seed >> 32, seed & 0xFFFFFFFF], np.uint32)


def check_n_steps(n_steps) -> int:
    """``n_steps`` of a rollout as an int, or ValueError unless it is a positive int."""
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive int, got {n_steps!r}")
    return int(n_steps)


class BatchEnv:
    """B envs of one task on one physics backend (see :mod:`mjmarl.engine`).

    ``autoreset`` (default True): an env whose episode ends starts a new one inside
    the step; False leaves it at its final state (for an owner that resets by
    itself and never steps an ended env, as the PettingZoo wrapper).
    ``reuse_outputs`` (default False): True lets each step write its outputs into
    reused host buffers, so a step's results stay valid only until the step after
    next, and ``step`` must be given the state the last step or ``reset`` returned.
    Both non-defaults are CPU-backend options (see
    :class:`~mjmarl.backends.cpu.CpuBackend`); other backends raise
    :class:`UnsupportedError`.  ``threads``: the CPU backend's thread count
    (default: all CPUs).
    ``final_images`` (default True; camera envs, every backend): whether
    ``info["final_obs"]`` holds the camera images of the frame each ended env ended
    in.  False leaves them out (``final_obs`` is ``{"state": ...}``) and saves their
    render: on backend="warp" a second render of the whole batch in every step, on
    the CPU one of the envs that ended.  For a consumer that bootstraps from the
    final state only (MAPPO's critic sees the global state); one that needs the
    final images (IPPO's critic on truncation, SB3's ``terminal_observation``)
    keeps the default.
    """

    def __init__(
        self,
        task: Task,
        num_envs: int,
        backend: str = "cpu",
        threads: int | None = None,
        *,
        autoreset: bool = True,
        reuse_outputs: bool = False,
        final_images: bool = True,
    ):
        check_not_forked()
        if (
            not isinstance(num_envs, (int, np.integer))
            or isinstance(num_envs, bool)
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        cls = BACKENDS.get(backend) if isinstance(backend, str) else None
        if cls is None:
            names = tuple(BACKENDS)
            raise ValueError(
                f"unknown backend {backend!r}; choose one of {names}.{suggest(backend, names)}"
            )
        self.task = task
        self.num_envs = int(num_envs)
        self.backend_name = backend
        self.threads = threads
        #: what rebuilds this env on unpickling (see :meth:`__reduce__`); make_batch
        #: replaces it with the preset name and overrides
        self.recipe: tuple = ("task", type(task), task.cfg)
        self._treedef = None
        self.n_agents = task.n_agents
        wanted = {"no_autoreset": not autoreset, "reuse_outputs": bool(reuse_outputs)}
        for cap, what in (
            ("no_autoreset", "autoreset=False"),
            ("reuse_outputs", "reuse_outputs=True"),
        ):
            if wanted[cap] and cap not in cls.capabilities:
                raise UnsupportedError(self._needs(cap, what))
        self.autoreset = bool(autoreset)
        self.reuse_outputs = bool(reuse_outputs)
        if not isinstance(final_images, (bool, np.bool_)):
            raise ValueError(f"final_images must be True or False, got {final_images!r}")
        self.final_images = bool(final_images)
        #: the agents' cameras (:class:`mjmarl.sensors.Camera`), or None; with them,
        #: ``reset``/``step`` return observations as a dict (:meth:`step`)
        self.camera = task.camera
        if self.camera is not None and "camera" not in cls.capabilities:
            raise UnsupportedError(self._needs("camera", "camera (config camera != 'none')"))
        #: the images are added here to the backend's outputs (the CPU's); a backend
        #: that ``renders_in_step`` (warp) returns them itself
        self._host_images = self.camera is not None and not cls.renders_in_step
        self.backend = cls(
            TaskCore(task),
            self.num_envs,
            threads=threads,
            autoreset=self.autoreset,
            reuse_outputs=self.reuse_outputs,
            final_images=self.final_images,
        )
        #: the backend's physics object (``to_mjdata``, ``qpos``, ``replace``, ...)
        self.physics = self.backend.physics
        self._xp = self.backend.xp
        self._device_actions = self.backend.device_actions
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
        #: ``{key: Box}`` of one agent's camera images (:attr:`camera`'s spaces; empty
        #: without a camera): beside ``observation_space``, the "state" entry
        self.image_spaces = {
            k: gymnasium.spaces.Box(lo, hi, shape, dtype)
            for k, (shape, dtype, lo, hi) in (self.camera.spaces if self.camera else {}).items()
        }
        #: one agent's observation space as wrappers show it: ``observation_space``, or
        #: with a camera the ``Dict`` of :data:`STATE` (first: an OrderedDict, as
        #: gymnasium sorts a plain dict's keys) and :attr:`image_spaces`
        self.agent_observation_space = (
            gymnasium.spaces.Dict(
                OrderedDict([(STATE, self.observation_space), *self.image_spaces.items()])
            )
            if self.image_spaces
            else self.observation_space
        )
        #: the task's agent groups (:mod:`mjmarl.tasks.groups`); one for most tasks
        self.groups = task.groups
        check_groups(self.groups, self.n_agents, self.discrete)
        #: whether the team has several agent groups (per-group spaces, policies, returns)
        self.grouped = len(self.groups) > 1
        #: every agent's name along the agent axis
        self.agent_names = task.agent_names
        #: ``{group name: (observation space, action space)}`` of its agents: the
        #: group's own (D_g entries, A_g channels or Discrete(n_g)); the env's
        #: spaces themselves for a task of one group
        self.group_spaces = {
            g.name: (
                (self.observation_space, self.action_space)
                if not self.grouped
                else (
                    gymnasium.spaces.Box(g.obs_low, g.obs_high, dtype=np.float32),
                    gymnasium.spaces.Discrete(g.n_discrete)
                    if self.discrete
                    else gymnasium.spaces.Box(g.action_low, g.action_high, dtype=np.float32),
                )
            )
            for g in self.groups
        }
        #: (N,) number of discrete actions of each agent (its group's), if discrete
        self._n_discrete = (
            np.concatenate([np.full(g.count, g.n_discrete, np.int64) for g in self.groups])
            if self.discrete
            else None
        )

    # ------------------------------------------------------------ pickling
    def __reduce__(self):
        """Pickle (and ``copy.deepcopy``) as the recipe that builds this env: the
        preset name and config overrides (or the Task's class and Config when the
        env was built from a Task), backend, ``num_envs``, ``threads``,
        ``autoreset``, ``reuse_outputs`` and ``final_images``.  Unpickling builds a fresh env (a new
        MuJoCo batch or MJX model; jitted code compiles again).  A BatchEnv holds
        no episode: states are separate values (see :meth:`state_to_host`)."""
        return (
            _rebuild,
            (
                self.recipe,
                self.num_envs,
                self.backend_name,
                self.threads,
                self.autoreset,
                self.reuse_outputs,
                self.final_images,
            ),
        )

    def state_to_host(self, state: EnvState) -> list[np.ndarray]:
        """``state``'s leaves as NumPy copies, for pickling: no task classes inside
        (a task of a ``.py`` file is importable only once its preset is loaded),
        and no view of buffers a later step overwrites (``reuse_outputs``).
        :meth:`state_from_host` makes the state again."""
        return [np.array(leaf) for leaf in jax.tree.leaves(state)]

    def state_from_host(self, leaves) -> EnvState:
        """The state :meth:`state_to_host` flattened (structure from a reset of this
        env; ValueError if ``leaves`` do not fit it)."""
        if self._treedef is None:
            state, _ = self.backend.reset(self.env_keys(np.zeros((self.num_envs, 2), np.uint32)))
            self._treedef = jax.tree.structure(state)
            self._leaf_shapes = [np.shape(x) for x in jax.tree.leaves(state)]
        leaves = list(leaves)
        if [np.shape(x) for x in leaves] != self._leaf_shapes:
            raise ValueError("the saved state does not fit this env (another preset or num_envs?)")
        xp = self._xp
        return jax.tree.unflatten(self._treedef, [xp.asarray(x) for x in leaves])

    # ------------------------------------------------------------------ API
    def reset(self, key) -> tuple[EnvState, jax.Array]:
        """New episodes of every env from ``key`` (see :meth:`env_keys`)."""
        out = self.backend.reset(self.env_keys(key))
        if not self._host_images:
            return out
        state, obs = out
        return state, {STATE: obs, **self.backend.images(state.phys)}

    def step(self, state: EnvState, actions):
        """Validated step: raises ValueError on a bad action array.

        Returns ``(state, obs, reward, terminated, truncated, info)``.  With a camera
        (:attr:`camera`), ``obs`` and ``info["final_obs"]`` are dicts: ``"state"``
        (B, N, D) float32 and the images of :attr:`mjmarl.sensors.Camera.spaces`
        with leading (B, N), rendered from the physics state that the returned state
        holds (after an auto-reset, the new episode's first pose) or, for
        ``final_obs``, the one the episode ended in (none with ``final_images=False``)."""
        if self._device_actions and isinstance(actions, jax.Array):
            out = self.backend.step(state, self._check_device_actions(actions))
        else:
            out = self.backend.step(state, self.check_actions(actions))
        return self._with_images(out) if self._host_images else out

    def step_unchecked(self, state: EnvState, actions):
        """Fast path: a finite float32 (B, N, A) array, or int32 (B, N) in range if discrete.

        Nothing is checked; NaN actions would reach the physics.
        """
        out = self.backend.step(state, actions)
        return self._with_images(out) if self._host_images else out

    def _with_images(self, out):
        """A step's outputs with the observations made dicts holding the images."""
        new, obs, reward, terminated, truncated, info = out
        images = self.backend.images(new.phys)
        final_images = {}  # final_images=False: final_obs holds the state entry only
        if self.final_images:
            final = info["final_state"]
            final_images = images
            if final is not new:  # an auto-reset: the ended envs' final frames differ
                ended = np.flatnonzero(np.asarray(info["done"]))
                final_images = {k: v.copy() for k, v in images.items()}
                for k, v in self.backend.images(final.phys, ended).items():
                    final_images[k][ended] = v
        info = {**info, "final_obs": {STATE: info["final_obs"], **final_images}}
        return new, {STATE: obs, **images}, reward, terminated, truncated, info

    def controls(self, state: EnvState, actions):
        """Controls (B, nu) that ``actions`` give at ``state`` (the task's act; on
        the CPU backend computed on the host under NumPy)."""
        return self.backend.controls(state, actions)

    def rollout(self, state: EnvState, obs, policy, n_steps: int, key):
        """``n_steps`` steps under ``policy(obs, key) -> actions`` (or ``(actions, extras)``).

        Returns ``(state, obs, traj)``: the state and observation after the last
        step and a dict of (n_steps, B, ...) arrays: ``obs`` (seen before each
        step), ``actions``, ``reward``, ``terminated``, ``truncated``, ``done``,
        ``final_obs``, ``global_state``, ``final_global_state`` and the policy's
        ``extras``.  With the ``pure`` capability (MJX) the whole rollout is one
        ``lax.scan`` on the device (``policy`` must be a JAX function and is static:
        pass the same function object to reuse the compiled rollout); on CPU it is
        a Python loop over :meth:`step_unchecked` with the same outputs.
        """
        n_steps = check_n_steps(n_steps)
        if self._host_images:  # images render on the host, step by step
            return loop_rollout(self.step_unchecked, state, obs, policy, n_steps, key)
        return self.backend.rollout(state, obs, policy, n_steps, key)

    @property
    def sim(self):
        """Pure backends (MJX) only: the ``(mjx_model, data0)`` pytree that
        :meth:`pure_step` takes.

        Pass it as an argument of your own jitted function (never close over it)."""
        self.require("pure", "sim")
        return self.backend.sim

    def pure_step(self, sim, state: EnvState, actions):
        """Pure backends (MJX) only: :meth:`step_unchecked` as a pure JAX function of
        ``(sim, state, actions)``.

        Use it inside your own ``jit``/``lax.scan`` (e.g. a trainer that keeps the
        whole update on the device), with ``sim = env.sim`` passed in as an
        argument (:func:`mjmarl.engine.scan_rollout` scans it)."""
        self.require("pure", "pure_step")
        return self.backend.pure_step(sim, state, actions)

    def pure_reset(self, sim, keys) -> tuple[EnvState, jax.Array]:
        """Pure backends (MJX) only: :meth:`reset` of ``len(keys)`` envs as a pure JAX
        function.

        ``keys`` is a (B', 2) array of env keys (env ``i`` equals the env that
        :meth:`reset` draws from ``keys[i]``); ``sim = env.sim``.  For use inside
        your own ``jit`` / ``shard_map`` (see :mod:`mjmarl.engine.multidevice`)."""
        self.require("pure", "pure_reset")
        return self.backend.pure_reset(sim, keys)

    def supports(self, capability: str) -> bool:
        """Whether this env's backend has ``capability`` (see
        :data:`mjmarl.backends.base.CAPABILITIES`)."""
        return capability in self.backend.capabilities

    def require(self, capability: str, what: str) -> None:
        """:class:`UnsupportedError` naming the backends that have ``capability``
        unless this env's has it (``what``: the feature asked for, for the message)."""
        if capability not in self.backend.capabilities:
            raise UnsupportedError(self._needs(capability, what))

    def _needs(self, capability: str, what: str) -> str:
        names = " or ".join(repr(n) for n in supporting(capability)) or "another backend"
        return f"{what} needs backend={names} (this env runs on {self.backend_name!r})"

    def warmup(self) -> BatchEnv:
        """Compile every jitted piece now (reset, post-physics, auto-reset; on MJX
        the fused step).

        Otherwise the auto-reset compiles at the first episode end, inside
        whatever loop is running then (benchmarks call this first).
        """
        state, _ = self.reset(jax.random.PRNGKey(0))
        self.backend.warmup(state, np.zeros(self.action_shape, self.action_dtype))
        return self

    def compile_counts(self) -> dict[str, int]:
        """How many variants of each jitted piece (by name) have been compiled: one
        each after :meth:`warmup` and any number of steps, unless something
        retraced (tests and benchmarks check it)."""
        return self.backend.compile_counts()

    def global_state(self, state: EnvState) -> jax.Array:
        """(B, S) global state of the current step, for centralized critics."""
        return state.global_state

    def env_keys(self, key):
        """(B, 2) env keys of ``reset(key)``: ``key`` a PRNGKey (split into B env
        keys) or a (B, 2) array of keys (used as is); ValueError otherwise.  An array
        of the backend's host kind (NumPy on the CPU), so the reset compiles once."""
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
            k = self._n_discrete
            bad = (a < 0) | (a >= k)
            if bad.any():
                b, n = np.argwhere(bad)[0]
                raise ValueError(
                    f"discrete action {a[b, n]} of env {b}, agent {n} "
                    f"({self.agent_names[n]}) is outside 0..{k[n] - 1}"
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
            k = jnp.asarray(self._n_discrete, actions.dtype)
            if not bool(jnp.all((actions >= 0) & (actions < k))):
                self.check_actions(np.asarray(actions))  # copies to the host only to name it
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

    # ------------------------------------------------------------ groups
    def split_obs(self, obs) -> dict:
        """Padded observations (..., N, D) -> ``{group name: (..., N_g, D_g)}``, each
        group's agents and its own columns (:mod:`mjmarl.tasks.groups`); slices, so
        NumPy and JAX arrays alike, inside ``jit`` too."""
        if obs.shape[-2:] != (self.n_agents, self.task.obs_dim):
            raise ValueError(
                f"observations must end in (n_agents, obs_dim) = "
                f"{(self.n_agents, self.task.obs_dim)}, got shape {tuple(obs.shape)}"
            )
        return {g.name: obs[..., g.start : g.stop, : g.obs_dim] for g in self.groups}

    def join_actions(self, actions: dict):
        """``{group name: (B, N_g, A_g)}`` (discrete: (B, N_g) ints) -> the padded
        (B, N, A) array :meth:`step` takes (zeros in the channels a group does not
        read); ValueError naming a missing or unknown group or a wrong shape.  NumPy
        in, NumPy out; JAX arrays (e.g. inside ``jit``) give a JAX array."""
        if not isinstance(actions, dict):
            raise ValueError(f"join_actions takes a dict of group -> actions, got {type(actions)}")
        names = [g.name for g in self.groups]
        unknown = sorted(set(actions) - set(names))
        if unknown:
            raise ValueError(f"unknown agent group(s) {unknown}; this env's groups are {names}")
        missing = [n for n in names if n not in actions]
        if missing:
            raise ValueError(f"actions of agent group(s) {missing} are missing")
        use_jax = any(isinstance(a, jax.Array) for a in actions.values())
        xp = jnp if use_jax else np
        b = self.num_envs
        parts = []
        for g in self.groups:
            a = xp.asarray(actions[g.name])
            want = (b, g.count) if self.discrete else (b, g.count, g.act_dim)
            if a.shape != want:
                raise ValueError(
                    f"actions of agent group {g.name!r} must have shape {want}, got {a.shape}"
                )
            parts.append(a if self.discrete else pad_last(a, self.task.act_dim))
        return xp.concatenate(parts, axis=1)

    def replace_phys(self, state: EnvState, env, *, qpos=None, qvel=None) -> EnvState:
        """``state`` with env ``env``'s qpos and/or qvel replaced (tests and tools)."""
        return state._replace(phys=self.physics.replace(state.phys, env, qpos=qpos, qvel=qvel))

    def qpos(self, state: EnvState) -> np.ndarray:
        """(B, nq) joint positions (float64 on CPU, float32 on MJX)."""
        return self.physics.qpos(state.phys)


def make_batch(
    name: str,
    num_envs: int = 1,
    backend: str = "cpu",
    *,
    threads: int | None = None,
    autoreset: bool = True,
    reuse_outputs: bool = False,
    final_images: bool = True,
    **overrides,
) -> BatchEnv:
    """Batched env of preset ``name`` (see :func:`mjmarl.list_tasks`).

    ``overrides`` replace fields of the preset's Config (validated); ``threads``,
    ``autoreset``, ``reuse_outputs`` and ``final_images`` are :class:`BatchEnv`'s
    options.
    """
    check_not_forked()
    task = make_task(name, **overrides)
    env = BatchEnv(
        task,
        num_envs,
        backend,
        threads,
        autoreset=autoreset,
        reuse_outputs=reuse_outputs,
        final_images=final_images,
    )
    # a relative .toml path is made absolute so that an unpickling process in
    # another working directory finds the same file
    ref = str(Path(name).resolve()) if str(name).endswith(".toml") else name
    env.recipe = ("preset", ref, dict(overrides))
    return env


def _rebuild(
    recipe, num_envs, backend, threads, autoreset, reuse_outputs, final_images=True
) -> BatchEnv:
    """A BatchEnv from :meth:`BatchEnv.__reduce__`'s recipe (``final_images``'s
    default: pickles of earlier versions hold no such field)."""
    kind, *args = recipe
    opts = {"threads": threads, "autoreset": autoreset, "reuse_outputs": reuse_outputs,
            "final_images": final_images}  # fmt: skip
    if kind == "preset":
        name, overrides = args
        return make_batch(name, num_envs, backend, **opts, **overrides)
    cls, cfg = args
    return BatchEnv(cls(cfg), num_envs, backend, **opts)
