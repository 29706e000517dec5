"""The MARL libraries over a task of two agent groups (tests/groups_toy.py: scouts
and pickers with their own spaces): TorchRL gets one group per agent group with
its own specs, BenchMARL trains a MAPPO policy per group, JaxMARL's
agent_classes and per-agent spaces follow the groups."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import mjmarl

from ..groups_toy import SCOUT_DROP, TwoKinds

TOML = str(Path(__file__).parents[1] / "groups_toy.toml")
GROUPS = {"scout": ["scout_0", "scout_1"], "picker": ["picker_0", "picker_1"]}


def toy(mode="unicycle"):
    return TwoKinds(TwoKinds.Config(n_agents=4, n_items=4, max_steps=12, action_mode=mode))


def wrap(task, group_map):
    return PettingZooWrapper(
        mjmarl.parallel_env(task),
        group_map=group_map,
        return_state=True,
        use_mask=True,
        categorical_actions=True,
        done_on_any=False,
        seed=0,
    )


@pytest.mark.parametrize("mode", ["unicycle", "discrete"])
def test_torchrl_gets_one_group_per_agent_group(mode):
    env = mjmarl.parallel_env(toy(mode))
    d = env.core.task.obs_dim
    for group_map in (env.group_map, None):  # ours, and TorchRL's default by name prefix
        wrapped = wrap(toy(mode), group_map)
        assert wrapped.group_map == GROUPS
        check_env_specs(wrapped)
        obs = wrapped.reset()
        assert obs["scout", "observation"].shape == (2, d - SCOUT_DROP)
        assert obs["picker", "observation"].shape == (2, d)
        assert obs["state"].shape == env.state_space.shape
        act = wrapped.full_action_spec
        if mode == "discrete":
            assert act["scout", "action"].space.n == 5 and act["picker", "action"].space.n == 6
        else:
            assert act["scout", "action"].shape == (2, 2)
            assert act["picker", "action"].shape == (2, 3)
    # a rollout through TorchRL equals our env under the same actions (the wrapper
    # resets with seed=0 when it is built, the rollout without a seed)
    torch.manual_seed(0)
    td = wrap(toy(mode), None).rollout(12)
    ours = mjmarl.parallel_env(toy(mode))
    ours.reset(seed=0)
    ours.reset()
    for t in range(12):
        acts = {}
        for g, agents in GROUPS.items():
            a = td[g, "action"][t].numpy()
            acts.update({ag: a[j] for j, ag in enumerate(agents)})
        obs, rew, *_ = ours.step(acts)
        for g, agents in GROUPS.items():
            got = td["next", g, "observation"][t].numpy()
            np.testing.assert_array_equal(got, np.stack([obs[a] for a in agents]))
            np.testing.assert_allclose(
                td["next", g, "reward"][t, :, 0].numpy(), [rew[a] for a in agents]
            )


@pytest.mark.slow
def test_benchmarl_mappo_trains_a_policy_per_group(tmp_path):
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment

    from mjmarl.integrations import benchmarl as mjb

    from .test_benchmarl import Batches, experiment_config, small_mlp

    callback = Batches()
    experiment = Experiment(
        task=mjb.task(TOML),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=small_mlp(),
        seed=0,
        config=experiment_config(
            tmp_path, on_policy=True, evaluation_episodes=0, create_json=False
        ),
        callbacks=[callback],
    )
    assert experiment.group_map == GROUPS
    assert set(experiment.state_spec.keys()) == {"state"}
    experiment.run()
    assert experiment.n_iters_performed == 2
    batch = callback.batches[0]
    d = mjmarl.make_task(TOML).obs_dim
    assert batch["scout", "observation"].shape[-1] == d - SCOUT_DROP
    assert batch["picker", "observation"].shape[-1] == d
    assert batch["scout", "action"].shape[-1] == 2 and batch["picker", "action"].shape[-1] == 3
    # each iteration trained each group's own policy, with finite losses
    assert sorted(g for g, _ in callback.losses) == ["picker", "picker", "scout", "scout"]
    for _, td in callback.losses:
        assert torch.isfinite(td["loss_objective"]).all()
    scout_pol, picker_pol = (experiment.group_policies[g] for g in ("scout", "picker"))
    assert scout_pol is not picker_pol


@pytest.mark.slow
def test_jaxmarl_agent_classes_spaces_padded_actions_and_cut_observations():
    from jaxmarl.environments.spaces import Box, Discrete

    from mjmarl.integrations.jaxmarl import JaxMarlEnv, JaxMarlState

    env = JaxMarlEnv(toy())
    d = env.task.obs_dim
    assert env.agents == GROUPS["scout"] + GROUPS["picker"]
    assert env.agent_classes == GROUPS
    assert isinstance(env.observation_spaces["scout_0"], Box)
    assert env.observation_spaces["scout_1"].shape == (d - SCOUT_DROP,)
    assert env.observation_spaces["picker_0"].shape == (d,)
    assert env.action_spaces["scout_0"].shape == (2,)
    assert env.action_spaces["picker_1"].shape == (3,)
    acts = {a: np.full(env.action_spaces[a].shape, 0.5, np.float32) for a in env.agents}
    arr = np.asarray(env.action_array(acts))
    np.testing.assert_array_equal(arr[:2], [[0.5, 0.5, 0.0]] * 2)  # the scouts' padding
    np.testing.assert_array_equal(arr[2:], np.full((2, 3), 0.5))
    with pytest.raises(ValueError, match=r"'scout_0' must have shape \(2,\)"):
        env.action_array({**acts, "scout_0": np.zeros(3)})
    with pytest.raises(ValueError, match="need a preset name"):
        JaxMarlEnv(toy(), max_steps=3)
    # each agent's observation is its padded row cut to its group's entries
    padded = np.arange(4 * d, dtype=np.float32).reshape(4, d)
    state = JaxMarlState(done=np.zeros(4, bool), step=0, env=None, obs=padded)
    obs = env.get_obs(state)
    for i, a in enumerate(env.agents):
        assert obs[a].shape == env.observation_spaces[a].shape
        np.testing.assert_array_equal(obs[a], padded[i, : obs[a].shape[0]])
    disc = JaxMarlEnv(toy("discrete"))
    assert isinstance(disc.action_spaces["scout_0"], Discrete)
    assert disc.action_spaces["scout_0"].n == 5
    assert disc.action_spaces["picker_0"].n == 6
    clipped = disc.action_array({a: 9 for a in disc.agents})
    np.testing.assert_array_equal(np.asarray(clipped), [4, 4, 5, 5])
    masks = disc.get_avail_actions(None)
    assert masks["scout_0"].shape == (5,) and masks["picker_0"].shape == (6,)
