"""Torch features extractor of camera envs for Stable-Baselines3 (``--algo sb3-ppo``).

:class:`CameraExtractor` is SB3's ``features_extractor_class`` of a
``MultiInputPolicy`` over the dict observations of :class:`mjmarl.wrappers.sb3.
MjMarlVecEnv` on a camera env (``{"state": (D,) float32, "rgb": (H, W, 3) uint8,
"depth": (H, W, 1) float32, "segmentation": (H, W, 1) uint8}``, the entries the
env's camera has).  It mirrors the JAX trainers' encoder
(:class:`mjmarl.algos.ppo.networks.ObsEncoder`): each image entry scaled to [0, 1]
by its space's bounds (RGB / 255, depth as it is, segmentation ids / (classes -
1)), a small CNN per entry (conv layers of ``channels`` filters, ``kernel`` x
``kernel``, stride ``stride``, padding ``kernel // 2`` (the SAME output size for an
odd kernel), ReLU; flattened; a ReLU linear layer of ``features`` units), the
features concatenated after the state vector (VecNormalize normalises the state
entry only).  The features then go through SB3's MLP (``net_arch``).

SB3 wraps an env with channel-last RGB in ``VecTransposeImage`` and divides such
uint8 RGB images by 255 itself before the extractor (``normalize_images``); the
extractor reads the layout and scaling SB3 gives each entry from the (possibly
transposed) observation space it is built with, so it is correct either way.

The module imports torch: :mod:`mjmarl.algos.sb3_ppo` imports it only when a camera
env is trained, and an SB3 checkpoint refers to :class:`CameraExtractor` by this
module's name.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from mjmarl.engine.batch import STATE


class _ImageCNN(nn.Module):
    """(M, C, H, W) images in [0, 1] -> (M, features)."""

    def __init__(self, shape_chw, channels, kernel: int, stride: int, features: int):
        super().__init__()
        layers: list[nn.Module] = []
        c = shape_chw[0]
        for out in channels:
            layers += [nn.Conv2d(c, out, kernel, stride, padding=kernel // 2), nn.ReLU()]
            c = out
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n = self.convs(torch.zeros((1,) + tuple(shape_chw))).shape[1]
        self.head = nn.Sequential(nn.Linear(n, features), nn.ReLU())

    def forward(self, x):
        return self.head(self.convs(x))


class CameraExtractor(BaseFeaturesExtractor):
    """Dict observation (state + camera images) -> state followed by one CNN's
    features per image entry (module docs).  ``observation_space`` is the Dict space
    SB3 gives (after its ``VecTransposeImage``); ``sb3_scales_images`` says whether
    SB3 divides uint8 RGB by 255 before the extractor (its policies'
    ``normalize_images``, default True); False: the extractor does."""

    def __init__(
        self,
        observation_space: spaces.Dict,
        channels: tuple[int, ...] = (16, 32),
        kernel: int = 3,
        stride: int = 2,
        features: int = 64,
        sb3_scales_images: bool = True,
    ):
        if not isinstance(observation_space, spaces.Dict) or STATE not in observation_space.spaces:
            raise ValueError(
                f"CameraExtractor needs a Dict observation space with a {STATE!r} entry, got "
                f"{observation_space}"
            )
        keys = [k for k in observation_space.spaces if k != STATE]
        if not keys:
            raise ValueError("CameraExtractor needs at least one image entry besides 'state'")
        state_dim = int(np.prod(observation_space[STATE].shape))
        cnns, layout = {}, {}
        for k in keys:
            sp = observation_space[k]
            if len(sp.shape) != 3:
                raise ValueError(f"image entry {k!r} must be 3-D (H, W, C), got shape {sp.shape}")
            # SB3 scales uint8 0..255 images itself (preprocess_obs) and transposes the
            # channel-last ones of them to (C, H, W) (VecTransposeImage)
            rgb_like = is_image_space(sp)
            first = rgb_like and is_image_space_channels_first(sp)
            scaled_by_sb3 = rgb_like and sb3_scales_images
            chw = sp.shape if first else (sp.shape[2], sp.shape[0], sp.shape[1])
            low, high = float(np.min(sp.low)), float(np.max(sp.high))
            if scaled_by_sb3:
                low, span = 0.0, 1.0
            else:
                span = high - low if high > low else 1.0  # one-class segmentation: all 0
            layout[k] = (first, low, span)
            cnns[k] = _ImageCNN(chw, tuple(channels), int(kernel), int(stride), int(features))
        super().__init__(observation_space, state_dim + len(keys) * int(features))
        self.cnns = nn.ModuleDict(cnns)
        self._layout = layout

    def forward(self, observations: dict) -> torch.Tensor:
        state = observations[STATE]
        parts = [state.reshape(state.shape[0], -1)]
        for k, cnn in self.cnns.items():
            first, low, span = self._layout[k]
            x = observations[k].float()
            if not first:
                x = x.permute(0, 3, 1, 2)
            parts.append(cnn((x - low) / span))
        return torch.cat(parts, dim=1)
