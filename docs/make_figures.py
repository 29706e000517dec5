"""Renders docs/presets.png: one overview frame of picking, delivery and coverage.

    python docs/make_figures.py

Each panel is env 0 of a preset after 40 steps of random actions (seed 1), drawn
by mjmarl's own renderer with the task-state visuals (levels, requested shelves,
covered targets, hazards, dead drones).
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import jax
import numpy as np

import mjmarl
from mjmarl.policies import RandomPolicy
from mjmarl.util.atomic import atomic_path
from mjmarl.viz.render import FrameRenderer

PRESETS = ("picking-4ag", "delivery-small-4ag", "coverage-16ag-hazards")


def frame(preset: str, size: int = 360, steps: int = 40) -> np.ndarray:
    env = mjmarl.make_batch(preset, 1, threads=1)
    policy = RandomPolicy(env, seed=1)
    state, obs = env.reset(jax.random.PRNGKey(1))
    for _ in range(steps):
        state, obs, *_ = env.step(state, policy(state, obs))
    with FrameRenderer(env, size, size) as r:
        return r.render(state, 0)


def main() -> None:
    out = Path(__file__).resolve().parent / "presets.png"
    gap = np.full((360, 8, 3), 255, np.uint8)
    panels = [frame(p) for p in PRESETS]
    image = np.concatenate([panels[0], gap, panels[1], gap, panels[2]], axis=1)
    with atomic_path(out) as tmp:
        iio.imwrite(tmp, image, extension=".png")
    print(f"wrote {out} {image.shape}")


if __name__ == "__main__":
    main()
