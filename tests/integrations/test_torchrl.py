"""TorchRL's ``PettingZooWrapper`` over our ParallelEnv, unmodified: its spec check,
whole episodes of coverage with drone deaths (``use_mask=True,
done_on_any=False``: the episode goes on after a death, TorchRL keeps sending the
dead drones' actions, which our env ignores), and the multi-agent PPO tutorial's
loop (MultiAgentMLP, ClipPPOLoss, GAE, a collector) for a few iterations."""

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torchrl.collectors import Collector
from torchrl.data.replay_buffers import ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.data.replay_buffers.storages import LazyTensorStorage
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

import mjmarl


def wrap(name, seed=0, **overrides):
    env = mjmarl.parallel_env(name, **overrides)
    return PettingZooWrapper(
        env,
        use_mask=True,
        done_on_any=False,
        return_state=True,
        seed=seed,
        categorical_actions=True,
    )


@pytest.mark.parametrize("name", ["picking-4ag", "coverage-16ag-hazards"])
def test_check_env_specs_and_groups(name):
    env = wrap(name)
    check_env_specs(env)
    (group,) = env.group_map
    assert env.group_map[group] == env._env.possible_agents
    obs = env.reset()
    n = len(env.group_map[group])
    assert obs[group, "observation"].shape == (n, env._env.observation_space(group + "_0").shape[0])
    assert obs["state"].shape == env._env.state_space.shape


def test_camera_dict_observations_pass_the_spec_check_and_keep_their_dtypes():
    """A camera preset's Dict spaces (issue 36): TorchRL nests them under the group's
    "observation" with each entry's own dtype and shape (uint8 HWC images, float32
    state), and a rollout's frames are the ones the spec promises."""
    env = wrap("picking-2ag-camera-small")
    check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    obs = td["next", "robot", "observation"]
    pz = env._env.observation_space("robot_0")
    assert set(obs.keys()) == set(pz.spaces) == {"state", "rgb"}
    assert obs["rgb"].dtype == torch.uint8 and obs["rgb"].shape == (20, 2, 16, 16, 3)
    assert obs["state"].dtype == torch.float32
    assert obs["state"].shape == (20, 2, pz["state"].shape[0])
    assert obs["rgb"].float().std() > 0  # pictures, not zeros


def test_whole_coverage_episodes_with_deaths_run_to_their_end():
    torch.manual_seed(0)  # the rollout's random actions
    max_steps = 100  # with many hazards: random drones die within the episode
    env = wrap("coverage-16ag-hazards", seed=1, max_steps=max_steps, n_hazards=30)
    td = env.rollout(2 * max_steps + 10, break_when_any_done=False)
    nxt = td["next"]
    done = nxt["done"].squeeze(-1).numpy()
    mask = nxt["drone", "mask"].numpy()  # live drones after each step
    # the first episode ends at max_steps, not at the first death
    first_death = int(np.argmax(~mask.all(-1)))
    assert (~mask.all(-1)).any() and first_death < max_steps - 1, "no drone died early"
    assert not done[: first_death + 1].any()
    assert done[max_steps - 1] and done.sum() == 2  # two whole episodes
    # a dead drone: its reward is 0 and its terminal flag stays up until the reset
    t, i = first_death, int(np.flatnonzero(~mask[first_death])[0])
    assert nxt["drone", "terminated"][t, i].item()
    rew = nxt["drone", "reward"].squeeze(-1).numpy()
    assert (rew[t + 1 : max_steps, i] == 0).all()
    # the episode that follows starts with every drone alive
    assert td["drone", "mask"][max_steps].all()
    assert env._env.ignored_actions > 0  # TorchRL sent the dead drones' actions


def test_mappo_tutorial_loop_runs_and_updates_the_policy():
    torch.manual_seed(0)
    base = wrap("picking-2ag-easy", max_steps=50)
    group = "robot"
    env = TransformedEnv(
        base, RewardSum(in_keys=[(group, "reward")], out_keys=[(group, "episode_reward")])
    )
    n_agents = len(base.group_map[group])
    obs_dim = env.observation_spec[group, "observation"].shape[-1]
    act_spec = env.full_action_spec[group, "action"]
    act_dim = act_spec.shape[-1]
    policy_net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=2 * act_dim,
            n_agents=n_agents,
            centralised=False,
            share_params=True,
            depth=2,
            num_cells=64,
            activation_class=torch.nn.Tanh,
        ),
        NormalParamExtractor(),
    )
    policy_module = TensorDictModule(
        policy_net, in_keys=[(group, "observation")], out_keys=[(group, "loc"), (group, "scale")]
    )
    policy = ProbabilisticActor(
        module=policy_module,
        spec=act_spec,
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[(group, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": act_spec.space.low[0], "high": act_spec.space.high[0]},
        return_log_prob=True,
        log_prob_key=(group, "sample_log_prob"),
    )
    critic_net = MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=1,
        n_agents=n_agents,
        centralised=True,
        share_params=True,
        depth=2,
        num_cells=64,
        activation_class=torch.nn.Tanh,
    )
    critic = TensorDictModule(
        critic_net, in_keys=[(group, "observation")], out_keys=[(group, "state_value")]
    )
    frames, minibatch, iters = 100, 50, 3
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames * iters)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(frames),
        sampler=SamplerWithoutReplacement(),
        batch_size=minibatch,
    )
    loss_module = ClipPPOLoss(
        actor_network=policy,
        critic_network=critic,
        clip_epsilon=0.2,
        entropy_coeff=1e-4,
        normalize_advantage=False,
    )
    loss_module.set_keys(
        reward=(group, "reward"),
        action=(group, "action"),
        sample_log_prob=(group, "sample_log_prob"),
        value=(group, "state_value"),
        done=(group, "done"),
        terminated=(group, "terminated"),
    )
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    gae = loss_module.value_estimator
    optim = torch.optim.Adam(loss_module.parameters(), 3e-4)
    before = [p.detach().clone() for p in policy.parameters()]
    n_iters, episode_ends = 0, 0
    for data in collector:
        with torch.no_grad():
            gae(
                data,
                params=loss_module.critic_network_params,
                target_params=loss_module.target_critic_network_params,
            )
        assert torch.isfinite(data["advantage"]).all()
        buffer.extend(data.reshape(-1))
        for _ in range(frames // minibatch):
            sub = buffer.sample()
            loss = loss_module(sub)
            total = loss["loss_objective"] + loss["loss_critic"] + loss["loss_entropy"]
            assert torch.isfinite(total)
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 1.0)
            optim.step()
            optim.zero_grad()
        collector.update_policy_weights_()
        episode_ends += int(data["next", "done"].sum())
        n_iters += 1
    collector.shutdown()
    assert n_iters == iters
    assert episode_ends == frames * iters // 50  # max_steps = 50: whole episodes
    changed = [not torch.equal(a, b) for a, b in zip(before, policy.parameters(), strict=True)]
    assert all(changed)
