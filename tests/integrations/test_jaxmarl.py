"""JaxMARL's ``MultiAgentEnv`` interface over the MJX backend (JaxMARL 0.2).

One env (coverage-4ag, discrete actions, one hazard, 12-step episodes) serves the
module, so its jitted, vmapped reset and step compile once: a 30-step rollout of
B = 4 envs is checked against mjmarl's own MJX ``BatchEnv`` (same keys, same
actions), for determinism, auto-reset and dones; a drone is placed on the hazard
to check a death; and a compact IPPO (JaxMARL's ``ippo_ff`` structure: shared
actor-critic, GAE, clipped loss, written against the JaxMARL interface only) runs
a few updates.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jaxmarl.environments import MultiAgentEnv, State
from jaxmarl.environments.spaces import Box, Discrete

import mjmarl
from mjmarl.integrations.jaxmarl import JaxMarlEnv

PRESET = "coverage-4ag"
OVERRIDES = dict(action_mode="discrete", n_hazards=1, max_steps=12)
B, T = 4, 30


@pytest.fixture(scope="module")
def env():
    return JaxMarlEnv(PRESET, **OVERRIDES)


@pytest.fixture(scope="module")
def fns(env):
    """The module's jitted, vmapped reset and step (compiled once)."""
    return jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def stack(d, agents):
    """``{agent: (B, ...)}`` -> (B, N, ...)."""
    return np.stack([np.asarray(d[a]) for a in agents], 1)


def random_actions(seed=0):
    return np.random.default_rng(seed).integers(0, 5, (T, B, 4)).astype(np.int32)


def reset_keys(seed=0):
    return jax.random.split(jax.random.PRNGKey(seed), B)


def rollout(env, fns, keys, actions, step_seed=0):
    """T steps of B envs; every output stacked as NumPy (T, B, N, ...)."""
    reset, step = fns
    obs, state = reset(keys)
    out = {"obs0": stack(obs, env.agents), "state0": state, "states": []}
    rows = []
    for t, k in enumerate(jax.random.split(jax.random.PRNGKey(step_seed), T)):
        acts = {a: actions[t, :, i] for i, a in enumerate(env.agents)}
        obs, state, rew, done, info = step(jax.random.split(k, B), state, acts)
        out["states"].append(state)
        rows.append(
            dict(
                obs=stack(obs, env.agents),
                rew=stack(rew, env.agents),
                done=stack(done, env.agents),
                all=np.asarray(done["__all__"]),
                step=np.asarray(state.step),
                world=np.asarray(jax.vmap(env.world_state)(state)),
                info=jax.tree.map(np.asarray, info),
            )
        )
    out.update(jax.tree.map(lambda *x: np.stack(x), *rows))
    return out


@pytest.fixture(scope="module")
def ours(env, fns):
    return rollout(env, fns, reset_keys(), random_actions())


# ------------------------------------------------------------ API, no compile
def test_agents_spaces_and_classes_follow_the_task_and_pettingzoo(env):
    assert isinstance(env, MultiAgentEnv)
    pz = mjmarl.parallel_env(PRESET, **OVERRIDES)
    assert env.agents == pz.possible_agents == [f"drone_{i}" for i in range(4)]
    assert env.num_agents == 4 and env.agent_classes == {"drone": env.agents}
    task = env.task
    for a in env.agents:
        o, s = env.observation_space(a), env.action_space(a)
        assert isinstance(o, Box) and o.shape == (task.obs_dim,) and o.dtype == jnp.float32
        np.testing.assert_array_equal(o.low, task.obs_low)
        np.testing.assert_array_equal(o.high, task.obs_high)
        assert isinstance(s, Discrete) and s.n == pz.action_space(a).n == 5
    assert env.observation_space("drone_0") is env.observation_space("drone_3")
    ws = env.world_state_space
    assert ws.shape == (task.state_dim,)
    np.testing.assert_array_equal(ws.high, task.state_high)
    avail = env.get_avail_actions(None)
    assert set(avail) == set(env.agents) and all(
        np.all(m) and m.shape == (5,) for m in avail.values()
    )
    with pytest.raises(NotImplementedError, match="auto-reset"):
        env.step_env(None, None, None)


def test_continuous_preset_has_box_actions_with_the_task_bounds():
    env = JaxMarlEnv("picking-2ag-easy")
    s = env.action_space("robot_1")
    assert env.agents == ["robot_0", "robot_1"] and isinstance(s, Box)
    np.testing.assert_array_equal(s.low, env.task.action_low)
    np.testing.assert_array_equal(s.high, env.task.action_high)
    assert s.shape == (env.task.act_dim,)
    with pytest.raises(ValueError, match="discrete"):
        env.get_avail_actions(None)


def test_bad_actions_and_keys_raise(env):
    with pytest.raises(ValueError, match="missing \\['drone_3'\\]"):
        env.action_array({a: 0 for a in env.agents[:3]})
    with pytest.raises(ValueError, match="unknown \\['robot_0'\\]"):
        env.action_array({**{a: 0 for a in env.agents}, "robot_0": 1})
    with pytest.raises(ValueError, match="shape"):
        env.action_array({a: jnp.zeros(2, jnp.int32) for a in env.agents})
    # JaxMARL's unbatchify gives (1,) per agent; out-of-range discrete actions clip
    a = env.action_array({a: jnp.array([i + 3]) for i, a in enumerate(env.agents)})
    np.testing.assert_array_equal(a, [3, 4, 4, 4])
    with pytest.raises(ValueError, match="PRNGKey"):
        env.reset(jnp.zeros((2, 2), jnp.uint32))


# ------------------------------------------------------- jitted, vmapped runs
@pytest.mark.slow
def test_rollout_shapes_spaces_and_info_contract(env, ours):
    n, d = env.num_agents, env.task.obs_dim
    assert ours["obs"].shape == (T, B, n, d) and ours["obs"].dtype == np.float32
    assert ours["rew"].shape == ours["done"].shape == (T, B, n)
    assert ours["done"].dtype == bool and ours["all"].shape == (T, B)
    space = env.observation_space(env.agents[0])
    assert np.all(ours["obs"] >= space.low) and np.all(ours["obs"] <= space.high)
    # every info leaf is (num_agents,) per env: JaxMARL IPPO reshapes it to NUM_ACTORS
    for leaf in jax.tree.leaves(ours["info"]):
        assert leaf.shape == (T, B, n)
    terms = sum(ours["info"]["reward_terms"].values())
    np.testing.assert_allclose(terms, ours["rew"], atol=1e-6)


@pytest.mark.slow
def test_agrees_with_the_mjx_batch_env(env, ours):
    """Same keys and actions: our BatchEnv on MJX gives the same episode, resets included."""
    ref = mjmarl.make_batch(PRESET, B, backend="mjx", **OVERRIDES)
    state, obs = ref.reset(reset_keys())
    np.testing.assert_allclose(ours["obs0"], obs, atol=1e-6)
    actions = random_actions()
    for t in range(T):
        state, obs, rew, term, trunc, info = ref.step(state, jnp.asarray(actions[t]))
        np.testing.assert_allclose(ours["obs"][t], obs, atol=1e-4, err_msg=f"step {t}")
        np.testing.assert_allclose(ours["rew"][t], rew, atol=1e-5, err_msg=f"step {t}")
        np.testing.assert_array_equal(
            ours["done"][t], np.asarray(term) | np.asarray(trunc)[:, None]
        )
        np.testing.assert_array_equal(ours["all"][t], info["done"])
        np.testing.assert_allclose(ours["world"][t], state.global_state, atol=1e-4)
        np.testing.assert_array_equal(ours["step"][t], state.t)


@pytest.mark.slow
def test_same_reset_key_same_trajectory_and_step_key_unused(env, fns, ours):
    again = rollout(env, fns, reset_keys(), random_actions(), step_seed=99)
    for k in ("obs", "rew", "done", "all", "world"):
        np.testing.assert_array_equal(again[k], ours[k])
    other = rollout(env, fns, reset_keys(1), random_actions())
    assert not np.array_equal(other["obs0"], ours["obs0"])


@pytest.mark.slow
def test_auto_reset_at_max_steps(env, ours):
    """Episodes of 12 steps: steps 12 and 24 end every env, whose returned obs and
    state are the next episode's first; the state's step counter restarts."""
    ended = ours["all"]
    trunc = ours["info"]["truncated"][..., 0]
    for t in (11, 23):
        assert ended[t].all() and trunc[t].all() and ours["done"][t].all()
        np.testing.assert_array_equal(ours["step"][t], 0)
        assert ours["info"]["returned_episode"][t].all()
        # the returned obs are the new episode's: no drone has died, the known
        # covered fraction is back to 0 (drones spawn at rest: vx = vy = 0)
        np.testing.assert_array_equal(ours["obs"][t][..., 2:5], 0)
    np.testing.assert_array_equal(ours["step"][:11, 0], np.arange(1, 12))
    # episodes that end early (every drone dead or every target covered) end all agents
    assert np.all(ours["done"][ended].all(-1))
    np.testing.assert_array_equal(ended, ours["step"] == 0)


@pytest.mark.slow
def test_reset_state_is_honoured(env, ours):
    last = jax.tree.map(lambda x: x[0], ours["states"][10])  # env 0 before its 12th step
    other = jax.tree.map(lambda x: x[1], ours["states"][3])
    step = jax.jit(env.step)
    acts = {a: jnp.int32(0) for a in env.agents}
    obs, state, _, dones, _ = step(jax.random.PRNGKey(0), last, acts, other)
    assert dones["__all__"]
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(other), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.stack([obs[a] for a in env.agents]), other.obs)
    # not at an episode's end: reset_state is ignored
    _, state2, _, dones2, _ = step(jax.random.PRNGKey(0), other, acts, last)
    assert not dones2["__all__"] and int(state2.step) == int(other.step) + 1


@pytest.mark.slow
def test_dead_drone_is_done_while_the_env_goes_on(env, fns):
    reset, step = fns
    _, state = reset(reset_keys(2))
    hz = np.asarray(state.env.task.hazard_xy)[0, 0]
    q = np.array(state.env.phys.qpos[0])
    q[env.task.drones.qpos[1, :2]] = hz
    state = state.replace(env=env.batch.replace_phys(state.env, 0, qpos=q))
    noop = {a: jnp.zeros(B, jnp.int32) for a in env.agents}
    keys = reset_keys()
    obs, state, rew, dones, info = step(keys, state, noop)
    assert bool(dones["drone_1"][0]) and not dones["__all__"][0]
    assert not any(bool(dones[a][0]) for a in ("drone_0", "drone_2", "drone_3"))
    assert float(info["reward_terms"]["death"][0, 1]) == -env.task.cfg.death_penalty
    assert float(rew["drone_1"][0]) == pytest.approx(-env.task.cfg.death_penalty)
    assert np.asarray(state.done)[0].tolist() == [False, True, False, False]
    for t in range(2, 6):
        obs, state, rew, dones, info = step(keys, state, noop)
        assert bool(dones["drone_1"][0]) and not dones["__all__"][0]
        assert float(rew["drone_1"][0]) == 0.0 and np.all(np.asarray(obs["drone_1"][0]) == 0)
        assert int(state.step[0]) == t and np.asarray(state.done)[0, 1]
        assert not bool(dones["drone_0"][0])
    # the drone is dead in the global state too (alive flag of drone 1: index 5 * 1 + 4)
    assert float(env.world_state(jax.tree.map(lambda x: x[0], state))[9]) == 0.0


# ------------------------------------------------------------------ IPPO
class ActorCritic(nn.Module):
    """JaxMARL ippo_ff's shared actor-critic (64-64 tanh, categorical policy)."""

    action_dim: int

    @nn.compact
    def __call__(self, x):
        init = nn.initializers.orthogonal(np.sqrt(2))
        a = nn.tanh(nn.Dense(64, kernel_init=init)(x))
        a = nn.tanh(nn.Dense(64, kernel_init=init)(a))
        logits = nn.Dense(self.action_dim, kernel_init=nn.initializers.orthogonal(0.01))(a)
        c = nn.tanh(nn.Dense(64, kernel_init=init)(x))
        c = nn.tanh(nn.Dense(64, kernel_init=init)(c))
        return logits, jnp.squeeze(nn.Dense(1)(c), -1)


def batchify(x: dict, agents, num_actors):
    return jnp.stack([x[a] for a in agents]).reshape((num_actors, -1))


def unbatchify(x, agents, num_envs, num_agents):
    x = x.reshape((num_agents, num_envs, -1))
    return {a: x[i] for i, a in enumerate(agents)}


def make_train(env: MultiAgentEnv, num_envs=4, num_steps=8, updates=3, epochs=2, minibatches=2):
    """IPPO as JaxMARL's ippo_ff_mpe writes it, over any JaxMARL env."""
    num_actors = env.num_agents * num_envs
    net = ActorCritic(env.action_space(env.agents[0]).n)
    tx = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(3e-4, eps=1e-5))
    gamma, lam, clip_eps = 0.99, 0.95, 0.2

    def loss_fn(params, obs, act, old_logp, old_v, adv, targets):
        logits, v = net.apply(params, obs)
        logp = jnp.take_along_axis(jax.nn.log_softmax(logits), act[:, None], -1)[:, 0]
        v_clip = old_v + (v - old_v).clip(-clip_eps, clip_eps)
        v_loss = 0.5 * jnp.maximum((v - targets) ** 2, (v_clip - targets) ** 2).mean()
        ratio = jnp.exp(logp - old_logp)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv).mean()
        ent = -(jax.nn.softmax(logits) * jax.nn.log_softmax(logits)).sum(-1).mean()
        return pg + 0.5 * v_loss - 0.01 * ent

    def train(rng):
        rng, k = jax.random.split(rng)
        params = net.init(k, jnp.zeros(env.observation_space(env.agents[0]).shape))
        opt = tx.init(params)
        rng, k = jax.random.split(rng)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(k, num_envs))

        def env_step(carry, _):
            params, env_state, last_obs, rng = carry
            obs_b = batchify(last_obs, env.agents, num_actors)
            rng, k1, k2 = jax.random.split(rng, 3)
            logits, value = net.apply(params, obs_b)
            action = jax.random.categorical(k1, logits)
            logp = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], -1)[:, 0]
            env_act = unbatchify(action, env.agents, num_envs, env.num_agents)
            obs, env_state, reward, done, info = jax.vmap(env.step)(
                jax.random.split(k2, num_envs), env_state, env_act
            )
            info = jax.tree.map(lambda x: x.reshape((num_actors,)), info)
            tr = dict(
                done=batchify(done, env.agents, num_actors).squeeze(),
                action=action,
                value=value,
                reward=batchify(reward, env.agents, num_actors).squeeze(),
                logp=logp,
                obs=obs_b,
                ret=info["episode_return"],
            )
            return (params, env_state, obs, rng), tr

        def update(carry, _):
            params, opt, env_state, obs, rng = carry
            (params, env_state, obs, rng), traj = jax.lax.scan(
                env_step, (params, env_state, obs, rng), None, num_steps
            )
            _, last_val = net.apply(params, batchify(obs, env.agents, num_actors))

            def gae_step(c, tr):
                gae, next_v = c
                nd = 1.0 - tr["done"]
                delta = tr["reward"] + gamma * next_v * nd - tr["value"]
                gae = delta + gamma * lam * nd * gae
                return (gae, tr["value"]), gae

            _, adv = jax.lax.scan(
                gae_step, (jnp.zeros_like(last_val), last_val), traj, reverse=True
            )
            targets = adv + traj["value"]
            flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), (traj, adv, targets))

            def epoch(c, k):
                params, opt = c
                perm = jax.random.permutation(k, num_steps * num_actors)
                mb = jax.tree.map(lambda x: x[perm].reshape((minibatches, -1) + x.shape[1:]), flat)

                def minibatch(c, b):
                    params, opt = c
                    tr, a, tg = b
                    loss, grads = jax.value_and_grad(loss_fn)(
                        params, tr["obs"], tr["action"], tr["logp"], tr["value"], a, tg
                    )
                    upd, opt = tx.update(grads, opt)
                    return (optax.apply_updates(params, upd), opt), loss

                return jax.lax.scan(minibatch, (params, opt), mb)

            rng, k = jax.random.split(rng)
            (params, opt), losses = jax.lax.scan(epoch, (params, opt), jax.random.split(k, epochs))
            metric = {"loss": losses.mean(), "reward": traj["reward"].mean()}
            return (params, opt, env_state, obs, rng), metric

        params0 = params
        (params, _, env_state, _, _), metrics = jax.lax.scan(
            update, (params, opt, env_state, obs, rng), None, updates
        )
        return params0, params, env_state, metrics

    return train


@pytest.mark.slow
def test_ippo_updates_written_against_the_jaxmarl_interface(env):
    params0, params, env_state, metrics = jax.jit(make_train(env))(jax.random.PRNGKey(0))
    loss = np.asarray(metrics["loss"])
    assert loss.shape == (3,) and np.all(np.isfinite(loss))
    assert np.all(np.isfinite(np.asarray(metrics["reward"])))
    pairs = zip(jax.tree.leaves(params0), jax.tree.leaves(params), strict=True)
    moved = [float(jnp.abs(a - b).max()) for a, b in pairs]
    assert min(moved) > 0
    assert isinstance(env_state, State)
    # 3 updates x 8 steps = 24 steps of 12-step episodes: every env is back at step 0
    np.testing.assert_array_equal(np.asarray(env_state.step), 0)
