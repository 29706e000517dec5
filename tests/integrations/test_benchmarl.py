"""BenchMARL (1.5.2) runs mjmarl presets through mjmarl.integrations.benchmarl.

MAPPO (continuous actions) and QMIX (action_mode="discrete") experiments run two
iterations each on picking-2ag-easy; the collected batches are replayed through
our own ParallelEnv and must match it exactly.  A MAPPO experiment on a coverage
preset with hazards runs through an episode in which drones die.
"""

from __future__ import annotations

import copy
import json
import pickle
import shutil

import numpy as np
import pytest
import torch
from benchmarl.algorithms import MappoConfig, QmixConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.experiment.callback import Callback
from benchmarl.models import CnnConfig, MlpConfig

import mjmarl
from mjmarl.integrations import benchmarl as mjb
from mjmarl.util.paths import presets_dir

PRESET = "picking-2ag-easy"
OVERRIDES = {"max_steps": 12}  # episodes end inside a 20-step batch: resets are collected


class Batches(Callback):
    """Keeps every collected batch and training result."""

    def __init__(self):
        super().__init__()
        self.batches, self.losses, self.evaluations = [], [], []

    def on_batch_collected(self, batch):
        self.batches.append(batch.clone())

    def on_train_end(self, training_td, group):
        self.losses.append((group, training_td.clone()))

    def on_evaluation_end(self, rollouts):
        self.evaluations.append([r.clone() for r in rollouts])


class Filmed(mjb.MjMarlTaskClass):
    """Our task class, keeping the frames BenchMARL's evaluation renders."""

    frames: list = []

    @staticmethod
    def render_callback(experiment, env, data):
        frame = mjb.MjMarlTaskClass.render_callback(experiment, env, data)
        Filmed.frames.append(frame)
        return frame


def experiment_config(tmp_path, on_policy: bool, **fields) -> ExperimentConfig:
    """BenchMARL's default config shrunk to 2 iterations of 2 envs x 20 steps, CPU, no loggers;
    one evaluation episode (at the first iteration only), a checkpoint at the end."""
    cfg = ExperimentConfig.get_from_yaml()
    prefix = "on_policy_" if on_policy else "off_policy_"
    small = {
        "max_n_iters": 2,
        "max_n_frames": None,
        "loggers": [],
        "create_json": True,  # evaluation runs only with a logger or this
        "save_folder": str(tmp_path),
        "evaluation_episodes": 1,
        "evaluation_interval": 40_000,
        "render": False,
        "checkpoint_at_end": True,
        "keep_checkpoints_num": None,
        prefix + "collected_frames_per_batch": 40,
        prefix + "n_envs_per_worker": 2,
    }
    if on_policy:
        small.update(on_policy_n_minibatch_iters=1, on_policy_minibatch_size=40)
    else:
        small.update(
            off_policy_n_optimizer_steps=2,
            off_policy_train_batch_size=16,
            off_policy_memory_size=1000,
        )
    for k, v in {**small, **fields}.items():
        assert hasattr(cfg, k), k
        setattr(cfg, k, v)
    return cfg


def small_mlp() -> MlpConfig:
    model = MlpConfig.get_from_yaml()
    model.num_cells = [32]
    return model


def replay(preset, overrides, seed, actions):
    """What our ParallelEnv gives under ``actions`` (T, N, ...), as TorchRL's wrapper lays it
    out: observations before and after each step, rewards, dones and the mask of agents
    still in the episode, zeros for agents that have left it (TorchRL fills them so), after
    ``reset(seed=seed)`` (the wrapper's, when it is built) and ``reset()`` (the collector's);
    an ended episode resets from the env's own generator.  Only live agents get actions."""
    env = mjmarl.parallel_env(preset, **overrides)
    agents = env.possible_agents
    zero = np.zeros(env.observation_space(agents[0]).shape, np.float32)
    env.reset(seed=seed)
    obs, _ = env.reset()
    out = {k: [] for k in ("first", "next", "reward", "done", "mask")}
    for a in actions:
        out["first"].append(np.stack([obs.get(ag, zero) for ag in agents]))
        live = env.agents
        obs, r, term, trunc, _ = env.step({ag: a[i] for i, ag in enumerate(agents) if ag in live})
        out["next"].append(np.stack([obs.get(ag, zero) for ag in agents]))
        out["reward"].append([r.get(ag, 0.0) for ag in agents])
        out["done"].append([term.get(ag, True) or trunc.get(ag, True) for ag in agents])
        out["mask"].append([ag in env.agents for ag in agents])
        if not env.agents:
            obs, _ = env.reset()
    return {k: np.array(v, np.float32) for k, v in out.items()}


def check_batch_is_our_env(batch, group, preset, overrides, seed):
    """Every env of the collected batch is our env, step for step: env k is seeded seed + 1 + k
    (TorchRL's SerialEnv builds one env first, to read its specs)."""
    actions = batch[group, "action"].numpy()
    for k in range(batch.batch_size[0]):
        ours = replay(preset, overrides, seed + 1 + k, actions[k])
        got = {
            "first": batch[group, "observation"][k],
            "next": batch["next", group, "observation"][k],
            "reward": batch["next", group, "reward"][k, ..., 0],
            "done": batch["next", group, "done"][k, ..., 0],
            "mask": batch["next", group, "mask"][k],
        }
        for key, value in got.items():
            np.testing.assert_array_equal(value.numpy().astype(np.float32), ours[key], key)
    # two envs, two different episodes
    assert not torch.equal(batch[group, "observation"][0], batch[group, "observation"][1])


def test_task_class_names_checks_pickles_and_copies(tmp_path):
    task = mjb.task(PRESET, **OVERRIDES)
    assert (task.name, task.preset, task.config) == (PRESET, PRESET, OVERRIDES)
    assert task.env_name() == "mjmarl"
    assert task.supports_continuous_actions() and task.supports_discrete_actions()
    # BenchMARL pickles the task into config.pkl and deep-copies configs
    for twin in (pickle.loads(pickle.dumps(task)), copy.deepcopy(task)):
        assert twin == task and twin.config is not task.config
    # the env function travels to worker processes; it builds envs, never carries one
    fn = task.get_env_fun(num_envs=2, continuous_actions=False, seed=3, device="cpu")
    assert pickle.loads(pickle.dumps(fn)) == fn
    assert fn.overrides == {**OVERRIDES, "action_mode": "discrete"}
    assert task.config == OVERRIDES  # not changed by the discrete env function

    # an action_mode in the config pins the kind of actions
    pinned = mjb.task(PRESET, action_mode="discrete")
    assert pinned.supports_discrete_actions() and not pinned.supports_continuous_actions()
    with pytest.raises(ValueError, match="no continuous actions"):
        pinned.get_env_fun(1, continuous_actions=True, seed=0, device="cpu")
    wheels = mjb.task(PRESET, action_mode="wheels")
    assert wheels.supports_continuous_actions() and not wheels.supports_discrete_actions()

    # a .toml path: the stem names the task (BenchMARL puts it in folder names)
    path = tmp_path / "mine.toml"
    shutil.copy(presets_dir() / f"{PRESET}.toml", path)
    own = mjb.task(path, max_steps=5)
    assert (own.name, own.preset) == ("mine", str(path))
    assert own != mjb.task(PRESET, max_steps=5)
    assert own.max_steps(None) == 5

    # typos fail here, not inside the experiment
    with pytest.raises(ValueError, match="max_stpes"):
        mjb.task(PRESET, max_stpes=5)
    with pytest.raises(ValueError, match="unknown preset"):
        mjb.task("picking-2ag-eazy")


@pytest.mark.slow
def test_mappo_experiment_runs_on_our_env_and_checkpoints(tmp_path):
    seed = 5
    callback = Batches()
    experiment = Experiment(
        task=mjb.task(PRESET, **OVERRIDES),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=small_mlp(),
        seed=seed,
        config=experiment_config(tmp_path, on_policy=True),
        callbacks=[callback],
    )
    assert experiment.continuous_actions
    assert experiment.group_map == {"robot": ["robot_0", "robot_1"]}
    assert experiment.max_steps == OVERRIDES["max_steps"]
    assert set(experiment.state_spec.keys()) == {"state"}  # MAPPO's critic reads the state
    experiment.run()

    assert (experiment.n_iters_performed, experiment.total_frames) == (2, 80)
    assert len(callback.batches) == 2
    for batch in callback.batches:
        assert batch.batch_size == (2, 20)
        assert batch["robot", "observation"].shape[2] == 2
    # the first batch, replayed through our ParallelEnv, step for step
    check_batch_is_our_env(callback.batches[0], "robot", PRESET, OVERRIDES, seed)
    # each iteration trained the robot group once (one minibatch), with finite losses
    assert [g for g, _ in callback.losses] == ["robot", "robot"]
    for _, td in callback.losses:
        assert torch.isfinite(td["loss_objective"]).all()
        assert torch.isfinite(td["loss_critic"]).all()
    # one evaluation episode, to the preset's max_steps
    assert len(callback.evaluations) == 1
    (rollout,) = callback.evaluations[0]
    assert rollout.batch_size[0] == OVERRIDES["max_steps"]
    assert rollout["next", "done"][-1].item() and not rollout["next", "done"][:-1].any()
    # BenchMARL's marl-eval json reports that episode's return
    results = json.loads((experiment.folder_name / f"{experiment.name}.json").read_text())
    step = results["mjmarl"][PRESET]["mappo"][f"seed_{seed}"]["step_0"]
    ret = rollout["next", "robot", "reward"].sum(0).mean().item()
    assert step["robot_return"] == pytest.approx([ret])

    # the checkpoint and config.pkl restore the experiment
    checkpoint = experiment.folder_name / "checkpoints" / "checkpoint_80.pt"
    assert checkpoint.is_file()
    restored = Experiment.reload_from_file(str(checkpoint))
    assert restored.task == experiment.task
    assert (restored.n_iters_performed, restored.total_frames) == (2, 80)
    restored.close()


@pytest.mark.slow
def test_qmix_experiment_runs_discrete_actions_and_renders(tmp_path):
    seed = 2
    preset, overrides = "delivery-tiny-2ag", {"max_steps": 12, "shaping": 0.5}
    callback = Batches()
    Filmed.frames = []
    experiment = Experiment(
        task=Filmed(preset, overrides),
        algorithm_config=QmixConfig.get_from_yaml(),
        model_config=small_mlp(),
        seed=seed,
        # evaluation explores too (a greedy untrained Q-net stands still: nothing to film)
        config=experiment_config(
            tmp_path,
            on_policy=False,
            render=True,
            evaluation_deterministic_actions=False,
            exploration_eps_init=0.5,
            exploration_eps_end=0.5,
        ),
        callbacks=[callback],
    )
    assert not experiment.continuous_actions
    spec = experiment.action_spec["robot", "action"]
    assert spec.shape == (2,) and spec.space.n == 6  # Discrete(6) of the ground robots
    assert set(experiment.state_spec.keys()) == {"state"}  # QMIX's mixer reads the state
    experiment.run()

    assert (experiment.n_iters_performed, experiment.total_frames) == (2, 80)
    batch = callback.batches[0]
    actions = batch["robot", "action"]
    assert actions.dtype == torch.int64 and 0 <= actions.min() and actions.max() < 6
    assert len(actions.unique()) > 1  # epsilon-greedy explores
    check_batch_is_our_env(batch, "robot", preset, {**overrides, "action_mode": "discrete"}, seed)
    assert batch["next", "robot", "reward"].unique().numel() > 1  # shaping: rewards vary
    # two optimizer steps per iteration, finite TD losses
    assert len(callback.losses) == 2
    for _, td in callback.losses:
        assert td.batch_size == (2,) and torch.isfinite(td["loss"]).all()
    # the evaluation episode was filmed: an RGB frame after every step but the last (TorchRL's
    # rollout calls back while the episode goes on), of a lit scene that moves
    (rollout,) = callback.evaluations[0]
    assert rollout.batch_size[0] == overrides["max_steps"]
    frames = np.stack(Filmed.frames)
    assert frames.shape == (overrides["max_steps"] - 1, 480, 480, 3) and frames.dtype == np.uint8
    assert frames.mean() > 20 and not (frames[0] == frames[-1]).all()


@pytest.mark.slow
def test_mappo_runs_coverage_episodes_through_deaths(tmp_path):
    """Drones that die leave the episode, which goes on to max_steps (done_on_any=False);
    TorchRL's actions for dead drones are ignored by our env."""
    seed, preset = 2, "coverage-16ag-hazards"
    overrides = {"max_steps": 40, "n_hazards": 30, "n_targets": 4}  # deaths in 40 steps
    callback = Batches()
    experiment = Experiment(
        task=mjb.task(preset, **overrides),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=small_mlp(),
        seed=seed,
        config=experiment_config(
            tmp_path,
            on_policy=True,
            max_n_iters=1,
            on_policy_collected_frames_per_batch=80,  # one whole episode in each of 2 envs
            on_policy_minibatch_size=80,
            evaluation_interval=80_000,
        ),
        callbacks=[callback],
    )
    assert experiment.group_map == {"drone": [f"drone_{i}" for i in range(16)]}
    experiment.run()

    (batch,) = callback.batches
    assert batch.batch_size == (2, 40)
    done = batch["next", "drone", "done"][..., 0]
    episode_done = batch["next", "done"][..., 0]
    for k in range(2):
        # drones died mid-episode, yet the episode ended only at max_steps
        assert (done[k].any(-1) & ~episode_done[k]).any()
        assert episode_done[k].nonzero().flatten().tolist() == [39]
        # a dead drone stays out: no reward, no observation, masked until the end
        for i in range(16):
            died = done[k, :39, i].nonzero().flatten()
            if len(died):
                t = died[0]
                assert (batch["next", "drone", "reward"][k, t + 1 :, i] == 0).all()
                assert (batch["next", "drone", "observation"][k, t + 1 :, i] == 0).all()
                assert not batch["next", "drone", "mask"][k, t:, i].any()
    check_batch_is_our_env(batch, "drone", preset, overrides, seed)
    ((_, losses),) = callback.losses
    assert torch.isfinite(losses["loss_objective"]).all()
    # the evaluation episode also runs to its end
    ((rollout,),) = callback.evaluations
    assert rollout.batch_size[0] == overrides["max_steps"]


def test_mappo_with_benchmarls_cnn_trains_on_camera_observations(tmp_path):
    """A camera preset (issue 36): the group's observation is a nested entry of the
    uint8 image and the float32 state; BenchMARL's Cnn model reads both (its in_keys)
    and two MAPPO iterations move its conv and MLP weights."""
    model = CnnConfig.get_from_yaml()
    model.cnn_num_cells, model.mlp_num_cells = [8], [16]
    cb = Batches()
    exp = Experiment(
        task=mjb.task("picking-2ag-camera-small", max_steps=12),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model,
        critic_model_config=small_mlp(),
        seed=0,
        config=experiment_config(tmp_path, True),
        callbacks=[cb],
    )
    assert set(exp.policy.in_keys) == {
        ("robot", "observation", "state"),
        ("robot", "observation", "rgb"),
    }
    before = {k: v.detach().clone() for k, v in exp.policy.named_parameters()}
    exp.run()
    rgb = cb.batches[0]["robot", "observation", "rgb"]
    assert rgb.dtype == torch.uint8 and rgb.shape[-3:] == (16, 16, 3)
    moved = {k for k, v in exp.policy.named_parameters() if not torch.equal(before[k], v)}
    assert any(".cnn." in k for k in moved) and any(".mlp." in k for k in moved), moved
