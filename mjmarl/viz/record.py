"""Record episodes of a preset as an MP4 video and/or a Rerun recording.

:func:`record` runs ``episodes`` episodes of one env (B = 1) under a policy
(a callable ``policy(state, obs) -> actions``, or ``"random"``;
:func:`mjmarl.policies.make_policy` resolves other names) and writes, for every
control step, one video frame of the state the step reached (the terminal state on an episode's
last step, before the auto-reset) and one row of the Rerun recording.  A video
of ``episodes`` episodes of ``max_steps`` steps has exactly
``episodes * max_steps`` frames (fewer steps when episodes terminate early).
Both files are written under temporary names and renamed when complete.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from mjmarl.engine import BatchEnv, make_batch, seed_key
from mjmarl.evaluate import as_policy


@dataclasses.dataclass(frozen=True)
class RecordResult:
    """What :func:`record` wrote and saw."""

    steps: int  # control steps recorded (= video frames)
    episode_returns: np.ndarray  # (episodes, N) return of each agent in each episode
    video: str | None
    rerun: str | None


def record(
    preset: str | BatchEnv,
    policy="random",
    episodes: int = 1,
    *,
    video: str | os.PathLike | None = None,
    rerun: str | os.PathLike | None = None,
    seed: int = 0,
    width: int = 480,
    height: int = 480,
    camera: str = "overview",
    track_agent: int = 0,
    rerun_video: bool = False,
    progress: bool = True,
    **overrides,
) -> RecordResult:
    """Run and record ``episodes`` episodes (see the module docs).

    ``preset`` is a preset name (``overrides`` replace its config fields) or a
    BatchEnv with ``num_envs=1``; ``camera``/``track_agent``/``width``/
    ``height`` set the video view; ``rerun_video`` also stores the frames in
    the Rerun recording.
    """
    if not isinstance(episodes, (int, np.integer)) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if video is None and rerun is None:
        raise ValueError("record needs an output: video=... and/or rerun=...")
    env = make_batch(preset, 1, threads=1, **overrides) if isinstance(preset, str) else preset
    if overrides and not isinstance(preset, str):
        raise ValueError("config overrides need a preset name, not a BatchEnv")
    if env.num_envs != 1:
        raise ValueError(f"record needs an env with num_envs=1, got {env.num_envs}")
    act = as_policy(policy, env, seed)

    from mjmarl.viz.render import FrameRenderer

    sinks = []
    need_frames = video is not None or rerun_video
    renderer = FrameRenderer(env, width, height, camera, track_agent) if need_frames else None
    try:
        if video is not None:
            from mjmarl.viz.video import VideoWriter

            sinks.append(VideoWriter(video, fps=1.0 / env.task.control_dt))
        if rerun is not None:
            from mjmarl.viz.rerun_rec import RerunSink

            sinks.append(RerunSink(env, rerun, log_video=rerun_video))
        returns = _run(env, act, int(episodes), seed, renderer, sinks, progress)
    except BaseException:
        for s in sinks:
            s.close(ok=False)
        raise
    finally:
        if renderer is not None:
            renderer.close()
    for s in sinks:
        s.close(ok=True)
    steps = int(sum(r[1] for r in returns))
    return RecordResult(
        steps=steps,
        episode_returns=np.stack([r[0] for r in returns]),
        video=None if video is None else os.fspath(video),
        rerun=None if rerun is None else os.fspath(rerun),
    )


def _run(env, act, episodes, seed, renderer, sinks, progress):
    from mjmarl.viz.video import VideoWriter

    bar = _progress(episodes * env.task.max_steps, progress)
    state, obs = env.reset(seed_key(seed))
    for s in sinks:
        if not isinstance(s, VideoWriter):
            s.reset(state)
    returns = []
    steps = 0
    while len(returns) < episodes:
        actions = act(state, obs)
        state, obs, reward, _, _, info = env.step(state, actions)
        steps += 1
        frame = None if renderer is None else renderer.render(info["final_state"], 0)
        for s in sinks:
            if isinstance(s, VideoWriter):
                s.append(frame)
            else:
                s.step(state, actions, reward, info, frame=frame)
        bar.update(1)
        if bool(info["done"][0]):
            returns.append((np.asarray(info["episode_return"][0]), steps))
            steps = 0
    bar.close()
    return returns


def _progress(total: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="step", disable=not enabled, desc="recording")
