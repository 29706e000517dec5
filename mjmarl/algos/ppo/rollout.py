"""Rollouts of the PPO family: a Python loop over the MuJoCo C backend with jitted
inference (``backend="cpu"``), or rollout and learn fused in one jitted
``lax.scan`` over the MJX step (``backend="mjx"`` or ``"warp"``, Anakin style), split over
several devices with :mod:`mjmarl.engine.multidevice`; :class:`Runner` holds the env and
the jitted functions of a run.  Observations may be a camera env's dict (:mod:`.obs`):
the rollout moves and stacks each of its entries as it would the one array."""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjmarl.algos.ppo.args import Args
from mjmarl.algos.ppo.learn import learn
from mjmarl.algos.ppo.obs import to_host
from mjmarl.algos.ppo.state import (
    GreedyPolicy,
    Setup,
    TrainState,
    Transition,
    act,
    act_recurrent,
    init_rnn,
    init_train_states,
    next_reset,
    seed_keys,
)
from mjmarl.engine import multidevice as md


class EnvCarry(NamedTuple):
    """What the rollout carries between updates, besides the train state."""

    state: Any  # EnvState: flat (K * B) on cpu, (K, B, ...) on mjx
    obs: Any  # (K, B, N, D), or a camera env's dict of (K, B, N, ...) entries
    dead: jax.Array  # (K, B, N) bool: agents dead before the next step
    task_ret: jax.Array  # (K, B, N) running episode return without reward-shaping terms
    rnn: Any = None  # RNNCarry (K, B, N, ...) of a recurrent run, else None


def task_returns(setup: Setup, task_ret, reward, terms, done):
    """``(returns of the episodes that ended, new running returns)``, both (B, N),
    of the reward without ``setup.shaping_terms`` (NumPy or JAX arrays)."""
    r = reward
    for name in setup.shaping_terms:
        r = r - terms[name]
    ended = task_ret + r
    xp = np if isinstance(ended, np.ndarray) else jnp
    return ended, xp.where(done[:, None], xp.zeros_like(ended), ended)


def mjx_update(setup: Setup, env_step, sim, ts: TrainState, carry: EnvCarry):
    """Rollout (``lax.scan`` over ``env_step``) and learn of one seed, all in JAX.

    ``env_step(sim, state, actions)`` is the env's ``pure_step`` (or, on several
    devices, :func:`mjmarl.engine.multidevice.sharded_step` of it)."""

    def step(c, _):
        ts, state, obs, dead, task_ret, rnn = c
        reset = None
        if setup.recurrent:
            reset = rnn.reset
            ts, raw, actions, rnn = act_recurrent(setup, ts, obs, state.global_state, rnn)
        else:
            ts, raw, actions = act(setup, ts, obs)
        state2, obs2, reward, terminated, _, info = env_step(sim, state, actions)
        ended, task_ret = task_returns(setup, task_ret, reward, info["reward_terms"], info["done"])
        tr = Transition(
            obs,
            state.global_state,
            raw,
            reward,
            terminated,
            info["done"],
            info["final_obs"],
            info["final_global_state"],
            ~dead,
            info["episode_return"],
            ended,
            reset,
        )
        if setup.recurrent:
            rnn = rnn._replace(reset=next_reset(terminated, info["done"]))
        dead = terminated & ~info["done"][:, None]
        return (ts, state2, obs2, dead, task_ret, rnn), tr

    init = (ts, carry.state, carry.obs, carry.dead, carry.task_ret, carry.rnn)
    (ts, state, obs, dead, task_ret, rnn), traj = jax.lax.scan(
        step, init, None, setup.args.num_steps
    )
    ts, metrics = learn(setup, ts, traj, carry.rnn)
    return ts, EnvCarry(state, obs, dead, task_ret, rnn), metrics


def learner_sees_final_images(args: Args) -> bool:
    """Whether the learn step reads the camera images of ``final_obs`` (the frames the
    ended envs ended in): IPPO's critic takes the agent's observation, and CPPO-CFB
    samples the policy at the state reached; MAPPO's critic sees the global state
    (and the agent's state columns), so a MAPPO run asks its env for no final images
    (``final_images=False``: on warp one render of the batch per step, not two, and
    a rollout buffer of half the images)."""
    return args.algo in ("ippo", "cppo-cfb")


class Runner:
    """The env and the jitted functions of a run; :meth:`update` performs one update.

    With ``backend="mjx"`` and ``devices`` resolving to N > 1 devices, each seed's
    envs are split over a mesh of N devices (:mod:`mjmarl.engine.multidevice`):
    ``mesh`` is that mesh (else None), the env carry is split along its env
    axis (axis 1 of the (K, B, ...) arrays) and the train state is replicated.
    """

    def __init__(self, preset: str, args: Args, overrides: dict, critic_task=None):
        """``critic_task``: see :meth:`Setup.make` (a curriculum stage passes its target's)."""
        from mjmarl.backends import BACKENDS
        from mjmarl.engine import make_batch
        from mjmarl.engine.registry import make_task

        self.args, self.preset, self.overrides = args, preset, overrides
        k, b = args.num_seeds, args.num_envs
        self.mesh = None
        if md.resolve_devices(args.devices) > 1:  # Args allows it on device backends only
            self.mesh = md.make_mesh(args.devices)
            md.check_divisible(b, self.mesh.size, "--num-envs")
        if k > 1 and BACKENDS[args.backend].renders_in_step:
            if make_task(preset, **overrides).camera is not None:
                # the device renderer draws the whole batch at once (warp: a render
                # context of nworld = K x B), which a vmap over K seeds would split
                raise ValueError(
                    f"--num-seeds {k} with a camera on --backend {args.backend}: its "
                    "renderer draws every env of the batch at once, so a camera run trains "
                    "one seed per process there (--num-seeds 1, or the cpu backend)"
                )
        self.env = make_batch(
            preset,
            k * b,
            backend=args.backend,
            threads=args.threads,
            final_images=learner_sees_final_images(args),
            **overrides,
        )
        #: the whole update on the device (a backend with pure_step) or a host rollout loop
        self.on_device = self.env.supports("pure")
        self.setup = Setup.make(args, self.env, self.mesh, critic_task)
        self.k, self.b = k, b
        if self.mesh is not None:
            self._init_sharded()
        elif self.on_device:
            self.sim = self.env.sim
            fn = jax.vmap(partial(mjx_update, self.setup, self.env.pure_step), in_axes=(None, 0, 0))
            self._update = jax.jit(fn, donate_argnums=(1, 2))
        else:
            fn = act_recurrent if self.setup.recurrent else act
            self._act = jax.jit(jax.vmap(partial(fn, self.setup)))
            self._learn = jax.jit(jax.vmap(partial(learn, self.setup)))
            self.env.warmup()  # compile the auto-reset now, not inside the first rollout

    def _init_sharded(self) -> None:
        """The jitted update and reset of a run split over the devices of ``self.mesh``."""
        mesh = self.mesh
        self._replicated, self._envs = md.replicated(mesh), md.env_sharding(mesh, 1)
        self.sim = md.put(self.env.sim, self._replicated)
        step = md.sharded_step(self.env, mesh)
        fn = jax.vmap(partial(mjx_update, self.setup, step), in_axes=(None, 0, 0))
        out = (self._replicated, self._envs, self._replicated)  # ts, carry, metrics
        self._update = jax.jit(fn, donate_argnums=(1, 2), out_shardings=out)
        reset = jax.vmap(md.sharded_reset(self.env, mesh), in_axes=(None, 0))
        self._reset_sharded = jax.jit(reset, out_shardings=self._envs)

    # ----------------------------------------------------------- state
    def init(self) -> tuple[TrainState, EnvCarry]:
        """Fresh train states of every seed and the first observations of their envs.

        The env keys (hence the envs) of seed slot k are those of a one-seed,
        one-device run of seed ``seed + k``, whatever the number of devices."""
        train_keys, env_keys = seed_keys(self.args)
        ts = jax.jit(partial(init_train_states, self.setup))(train_keys)
        keys = jax.vmap(lambda kk: jax.random.split(kk, self.b))(env_keys)  # (K, B, 2)
        n = self.setup.n_agents
        dead = jnp.zeros((self.k, self.b, n), bool)
        task_ret = jnp.zeros((self.k, self.b, n), jnp.float32)
        rnn = init_rnn(self.setup, (self.k, self.b, n)) if self.setup.recurrent else None
        if self.mesh is not None:  # each device resets its own envs
            state, obs = self._reset_sharded(self.sim, md.put(keys, self._envs))
            return self.commit(ts, EnvCarry(state, obs, dead, task_ret, rnn))
        if self.on_device:  # (K, B, ...) by a vmap over seeds, as the update maps them:
            # the physics data may hold buffers shared by the batch (MuJoCo Warp's
            # contacts), which only a vmap knows to leave unsplit
            reset = jax.jit(jax.vmap(self.env.pure_reset, in_axes=(None, 0)))
            state, obs = reset(self.sim, keys)
            return self.commit(ts, EnvCarry(state, obs, dead, task_ret, rnn))
        state, obs = self.env.reset(keys.reshape(-1, 2))
        carry = EnvCarry(state, self._split(obs), dead, task_ret, rnn)
        return self.commit(ts, carry)

    def commit(self, ts: TrainState, carry: EnvCarry):
        """MJX: every array committed to the device, as the update's outputs are (a mix of
        committed and uncommitted inputs would compile the update twice); several
        devices: the train state replicated, the carry split along its env axis."""
        if self.mesh is not None:
            return md.put(ts, self._replicated), md.put(carry, self._envs)
        if self.on_device:
            return jax.device_put((ts, carry), self.env.physics.device)
        return ts, carry

    def _split(self, x, axis: int = 0):
        """``(..., K * B, ...) -> (..., K, B, ...)`` at ``axis``: the seeds' envs apart
        (every entry of a dict observation)."""
        k, b = self.k, self.b
        return jax.tree.map(lambda y: y.reshape(y.shape[:axis] + (k, b) + y.shape[axis + 1 :]), x)

    def _join(self, x):
        """``(K, B, ...) -> (K * B, ...)``: the seeds' envs as the env's one batch."""
        return jax.tree.map(lambda y: y.reshape((self.k * self.b,) + y.shape[2:]), x)

    def greedy(self, ts: TrainState, seed_slot: int) -> GreedyPolicy:
        """The deterministic policy of seed slot ``seed_slot`` of the K-seed ``ts``."""
        if self.mesh is not None:  # replicated global arrays: this process's copy
            ts = md.to_host(ts)
        one = jax.tree.map(lambda x: x[seed_slot], ts)
        return GreedyPolicy(self.setup, one.params["actor"], one.obs_stats, self.env.action_dtype)

    # ----------------------------------------------------------- one update
    def update(self, ts: TrainState, carry: EnvCarry):
        """One update of every seed: ``(ts, carry, metrics (K,) arrays)``."""
        if self.on_device:
            return self._update(self.sim, ts, carry)
        rnn0 = carry.rnn
        ts, carry, traj = self._rollout_cpu(ts, carry)
        ts, metrics = self._learn(ts, traj, rnn0)
        return ts, carry, metrics

    def _rollout_cpu(self, ts: TrainState, carry: EnvCarry):
        """``num_steps`` steps of the MuJoCo C backend; jitted policy inference per step."""
        state = carry.state
        obs, dead = self._join(to_host(carry.obs)), self._join(np.asarray(carry.dead))
        task_ret = self._join(np.asarray(carry.task_ret))
        rnn = carry.rnn
        steps = []
        for _ in range(self.args.num_steps):
            global_state = np.asarray(state.global_state)
            reset = None
            if self.setup.recurrent:
                reset = self._join(np.asarray(rnn.reset))
                ts, raw, actions, rnn = self._act(
                    ts, self._split(obs), self._split(global_state), rnn
                )
            else:
                ts, raw, actions = self._act(ts, self._split(obs))
            actions = self._join(np.asarray(actions))
            state, obs2, reward, terminated, _, info = self.env.step_unchecked(state, actions)
            terminated, done = np.asarray(terminated), np.asarray(info["done"])
            terms = {k: np.asarray(info["reward_terms"][k]) for k in self.setup.shaping_terms}
            ended, task_ret = task_returns(self.setup, task_ret, np.asarray(reward), terms, done)
            steps.append(
                Transition(
                    obs,
                    global_state,
                    self._join(np.asarray(raw)),
                    np.asarray(reward),
                    terminated,
                    done,
                    to_host(info["final_obs"]),
                    np.asarray(info["final_global_state"]),
                    ~dead,
                    np.asarray(info["episode_return"]),
                    ended,
                    reset,
                )
            )
            if self.setup.recurrent:
                rnn = rnn._replace(reset=jnp.asarray(self._split(next_reset(terminated, done))))
            dead = terminated & ~done[:, None]
            obs = to_host(obs2)

        # (T, K * B, ...) -> (K, T, B, ...): seeds first, for the learn step vmapped over seeds
        def stacked(xs):
            x = self._split(jax.tree.map(lambda *a: np.stack(a), *xs), 1)
            return jax.tree.map(lambda y: y.swapaxes(0, 1), x)

        traj = Transition(
            *(None if xs[0] is None else stacked(xs) for xs in zip(*steps, strict=True))
        )
        carry = EnvCarry(state, self._split(obs), self._split(dead), self._split(task_ret), rnn)
        return ts, carry, traj
