"""Record episodes of a preset as an MP4 video and/or a Rerun recording.

:func:`record` runs ``episodes`` episodes of one env (B = 1) under a policy
(a callable ``policy(state, obs) -> actions``, or ``"random"``;
:func:`mjmarl.policies.make_policy` resolves other names).  The video starts
with the reset state (frame 0) and then has one frame per control step, of the
state the step reached (the terminal state on an episode's last step, before
the auto-reset), so an event of step 1 is seen; video frame k is the Rerun
recording's ``step`` k (step 0: the reset).  A video of ``episodes`` episodes
of ``max_steps`` steps has ``1 + episodes * max_steps`` frames (fewer steps
when episodes terminate early).  A later episode's start (the state the
auto-reset began) is not a frame of its own: as in the Rerun recording, the
frame after an episode's last is its first step.  ``overlay=True`` draws the
episode's step and the agent ids on the frames.  Every file is written under a
temporary name and renamed when complete.

With a camera task (``camera`` != "none"), the Rerun recording holds each
agent's camera images (:mod:`mjmarl.viz.rerun_rec`), and ``camera_video``
writes a second MP4 of the agents' own views: frame k tiles every agent's
images of the observation at step k (the reset's, then the state each step
reached, as the main video), agent names above them
(:class:`mjmarl.viz.render.CameraTiles`; ``camera_video_scale`` enlarges them).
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

    steps: int  # control steps recorded
    frames: int  # frames rendered (video, rerun_video): 1 (the reset) + steps; else 0
    episode_returns: np.ndarray  # (episodes, N) return of each agent in each episode
    video: str | None
    rerun: str | None
    camera_video: str | None = None  # the agents' tiled camera views (1 + steps frames)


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
    overlay: bool = False,
    camera_video: str | os.PathLike | None = None,
    camera_video_scale: int | None = None,
    **overrides,
) -> RecordResult:
    """Run and record ``episodes`` episodes (see the module docs).

    ``preset`` is a preset name (``overrides`` replace its config fields) or a
    BatchEnv with ``num_envs=1``; ``camera``/``track_agent``/``width``/
    ``height`` set the video view; ``rerun_video`` also stores the frames in
    the Rerun recording; ``overlay`` draws the step and the agent ids on the
    frames; ``progress`` shows a bar of the steps (it ends at the last
    episode's real end); ``camera_video`` writes the agents' tiled camera
    views (a camera task only; ``camera_video_scale``: each image's pixels
    enlarged that many times, default: to at least 128 px high).
    """
    if not isinstance(episodes, (int, np.integer)) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if video is None and rerun is None and camera_video is None:
        raise ValueError("record needs an output: video=..., rerun=... and/or camera_video=...")
    env = make_batch(preset, 1, threads=1, **overrides) if isinstance(preset, str) else preset
    if overrides and not isinstance(preset, str):
        raise ValueError("config overrides need a preset name, not a BatchEnv")
    if env.num_envs != 1:
        raise ValueError(f"record needs an env with num_envs=1, got {env.num_envs}")
    act = as_policy(policy, env, seed)

    from mjmarl.viz.render import CameraTiles, FrameRenderer
    from mjmarl.viz.rerun_rec import check_final_images

    if rerun is not None or camera_video is not None:  # they show the agents' images
        check_final_images(env, "record")

    tiles = None
    if camera_video is not None:
        cam = getattr(env.task, "camera", None)
        if cam is None:
            raise ValueError(
                "camera_video needs a task with a camera (config camera = 'rgb', 'depth' or "
                f"'rgb+depth'); {env.task.name} has none"
            )
        tiles = CameraTiles.of(cam, env.task.agent_names, camera_video_scale)
    sinks = []
    need_frames = video is not None or rerun_video
    renderer = (
        FrameRenderer(env, width, height, camera, track_agent, overlay=overlay)
        if need_frames
        else None
    )
    try:
        if video is not None:
            from mjmarl.viz.video import VideoWriter

            sinks.append(VideoWriter(video, fps=1.0 / env.task.control_dt))
        if rerun is not None:
            from mjmarl.viz.rerun_rec import RerunSink

            sinks.append(RerunSink(env, rerun, log_video=rerun_video))
        if tiles is not None:
            from mjmarl.viz.video import VideoWriter

            sinks.append(_TileSink(tiles, VideoWriter(camera_video, fps=1.0 / env.task.control_dt)))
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
        frames=steps + 1 if need_frames else 0,
        episode_returns=np.stack([r[0] for r in returns]),
        video=None if video is None else os.fspath(video),
        rerun=None if rerun is None else os.fspath(rerun),
        camera_video=None if camera_video is None else os.fspath(camera_video),
    )


class _TileSink:
    """The camera video: a frame of the agents' tiled images per observation."""

    def __init__(self, tiles, writer):
        self.tiles, self.writer = tiles, writer

    def reset(self, state, frame=None, obs=None) -> None:
        self.writer.append(self.tiles.frame(_env0(obs)))

    def step(self, state, actions, reward, info, frame=None, obs=None) -> None:
        seen = info.get("final_obs", obs)  # the state the step reached, as the frame
        self.writer.append(self.tiles.frame(_env0(seen if isinstance(seen, dict) else obs)))

    def close(self, ok: bool = True) -> None:
        self.writer.close(ok)


def _env0(obs) -> dict:
    """Env 0's entries of a batched observation dict."""
    return {k: np.asarray(v)[0] for k, v in obs.items()}


def _run(env, act, episodes, seed, renderer, sinks, progress):
    from mjmarl.viz.video import VideoWriter

    max_steps = env.task.max_steps
    bar = _progress(episodes * max_steps, progress)
    returns = []

    def caption(t):
        return f"step {t}" if episodes == 1 else f"episode {len(returns)} step {t}"

    try:
        steps = 0
        state, obs = env.reset(seed_key(seed))
        frame = None if renderer is None else renderer.render(state, 0, caption(0))
        for s in sinks:
            if isinstance(s, VideoWriter):
                s.append(frame)
            else:
                s.reset(state, frame=frame, obs=obs)
        while len(returns) < episodes:
            actions = act(state, obs)
            state, obs, reward, _, _, info = env.step(state, actions)
            steps += 1
            if renderer is not None:
                frame = renderer.render(info["final_state"], 0, caption(steps))
            for s in sinks:
                if isinstance(s, VideoWriter):
                    s.append(frame)
                else:
                    s.step(state, actions, reward, info, frame=frame, obs=obs)
            bar.update(1)
            if bool(info["done"][0]):
                returns.append((np.asarray(info["episode_return"][0]), steps))
                if steps < max_steps:  # ended early: the bar's total loses the steps not run
                    bar.total -= max_steps - steps
                    bar.refresh()
                steps = 0
    finally:
        bar.close()
    return returns


def _progress(total: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="step", disable=not enabled, desc="recording")
