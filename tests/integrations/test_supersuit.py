"""SuperSuit's tutorial path over our ParallelEnv, unmodified:
``pettingzoo_env_to_vec_env_v1`` -> ``concat_vec_envs_v1(..., base_class=
"stable_baselines3")`` -> SB3 PPO, in one process and with worker processes
(SuperSuit copies the env with cloudpickle in both), plus ``black_death_v3`` over
a whole coverage episode with drone deaths."""

import multiprocessing

import numpy as np
import pytest
import supersuit as ss
from stable_baselines3 import PPO

import mjmarl
from mjmarl.integrations.supersuit import black_death_v3


def tutorial_vec(name, copies, num_cpus, **overrides):
    env = mjmarl.parallel_env(name, **overrides)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(vec, copies, num_cpus=num_cpus, base_class="stable_baselines3")


def reference_steps(name, seed, actions, **overrides):
    """Observations (steps, N, D) and rewards (steps, N) of our env stepped directly."""
    env = mjmarl.parallel_env(name, **overrides)
    obs, _ = env.reset(seed=seed)
    out_obs, out_rew = [np.stack([obs[a] for a in env.possible_agents])], []
    for act in actions:
        obs, rew, *_ = env.step({a: act[i] for i, a in enumerate(env.possible_agents)})
        out_obs.append(np.stack([obs[a] for a in env.possible_agents]))
        out_rew.append([rew[a] for a in env.possible_agents])
    return np.array(out_obs), np.array(out_rew, np.float32)


@pytest.mark.parametrize("num_cpus", [0, pytest.param(2, marks=pytest.mark.slow)])
def test_tutorial_path_copies_are_faithful_and_sb3_ppo_learns_on_it(num_cpus, request):
    # SuperSuit seeds worker j's copies s + j, s + j + 1, ...: with one copy per
    # worker every copy gets its own seed, s + i (docs/integrations.md)
    name, copies, n_agents = "picking-2ag-easy", 3 if num_cpus == 0 else num_cpus, 2
    if num_cpus:  # workers must start fresh, not forked from a process running JAX
        old = multiprocessing.get_start_method(allow_none=True)
        multiprocessing.set_start_method("forkserver", force=True)
        request.addfinalizer(lambda: multiprocessing.set_start_method(old, force=True))
    vec = tutorial_vec(name, copies, num_cpus)
    assert vec.num_envs == copies * n_agents
    # seeded through SuperSuit (copy i gets seed + i): each copy is our env
    obs = vec.venv.reset(seed=10)[0]
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (12, vec.num_envs) + vec.action_space.shape).astype(np.float32)
    got_obs, got_rew = [obs], []
    for a in acts:
        vec.step_async(a)
        o, r, _, _ = vec.step_wait()
        got_obs.append(o)
        got_rew.append(r)
    got_obs, got_rew = np.array(got_obs), np.array(got_rew)
    for i in range(copies):
        sl = slice(i * n_agents, (i + 1) * n_agents)
        ref_obs, ref_rew = reference_steps(name, 10 + i, acts[:, sl])
        np.testing.assert_array_equal(got_obs[:, sl], ref_obs)
        np.testing.assert_array_equal(got_rew[:, sl], ref_rew)
    assert not np.array_equal(got_obs[:, :n_agents], got_obs[:, n_agents : 2 * n_agents])
    # (no seed=: SB3 would call vec.seed(), which SuperSuit 3.11's vector env lacks)
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=96, n_epochs=1, verbose=0)
    model.learn(2 * 32 * vec.num_envs)
    assert model.num_timesteps == 2 * 32 * vec.num_envs
    vec.close()


def run_black_death_episode(wrapper, max_steps=120):
    """One whole coverage episode through ``wrapper``, SuperSuit's vector env and
    its SB3 base class: (steps, number of dead drones seen, final dones)."""
    # many hazards: random drones die within the episode
    env = wrapper(mjmarl.parallel_env("coverage-16ag-hazards", max_steps=max_steps, n_hazards=30))
    vec = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env), 1, num_cpus=0, base_class="stable_baselines3"
    )
    vec.venv.reset(seed=3)
    rng = np.random.default_rng(0)
    most_dead, was_dead = 0, np.zeros(vec.num_envs, bool)
    for t in range(1, max_steps + 5):
        acts = rng.uniform(-1, 1, (vec.num_envs,) + vec.action_space.shape).astype(np.float32)
        vec.step_async(acts)
        obs, rew, dones, infos = vec.step_wait()
        # black death: a finished drone sees zeros and gets reward 0 after its death
        dead = ~obs.any(-1)
        assert (rew[was_dead & dead] == 0).all()
        was_dead = dead
        if dones.all():
            assert all("terminal_observation" in i for i in infos)
            return t, most_dead, dones
        most_dead = max(most_dead, int(dead.sum()))
    raise AssertionError("the episode never ended")


def test_black_death_runs_a_whole_episode_with_deaths():
    steps, most_dead, dones = run_black_death_episode(black_death_v3)
    assert steps == 120 and most_dead > 0 and dones.all()


def test_supersuit_3_11_black_death_never_ends_an_episode():
    """SuperSuit 3.11.0's black_death_v3 ends an episode only when every agent is
    terminated *and* truncated (issue #254, fixed by PR #265 after the release), so
    at our time limit it steps an env whose episode is over.  When a SuperSuit
    release passes this test's first branch, mjmarl's copy can go."""
    if ss.__version__ != "3.11.0":
        pytest.skip(f"checks SuperSuit 3.11.0's bug, installed {ss.__version__}")
    with pytest.raises(ValueError, match="the episode is over"):
        run_black_death_episode(ss.black_death_v3)
