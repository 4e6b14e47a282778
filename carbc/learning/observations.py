"""Observations built when a sample is drawn, from the raw frames of its rows' history.

:class:`StackedObservation` reads the raw frames of each sampled row's history from the
stores (memory-mapped), mirrors those of a mirrored copy, and runs the env's own observation
transforms (:func:`carbc.sim.env.observation_transforms`) on them, so training sees exactly
what the driving policy will see. Nothing per frame is kept in RAM but the row, so the data
a run can use is bounded by the disk, not the memory (``make bench``, memory row).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from carbc.demos.store import PixelTable
from carbc.learning.augment import AUGMENTATIONS, mirror_dashboards_
from carbc.sim.env import observation_transforms
from carbc.sim.history import hide_older_dashboards, masks_older_dashboards, observe_history, stack_images
from carbc.sim.transforms import STRIP_TOP

__all__ = ["StackedObservation"]


class StackedObservation(Transform):
    """Build ``observation`` and ``sensors`` of sampled rows from the raw frames of their history.

    For a batch of rows it gathers the raw frames of every row's ``history`` from
    ``pixels`` (the rows' ``source`` frames), mirrors those of mirrored copies
    (:func:`~carbc.learning.augment.mirror_frames`'s result), runs the env's observation
    transforms on them and concatenates each stack on the channel axis (oldest
    first): what ``CatFrames`` gives in the env; ``sensors`` are the newest frame's.
    The values are the env's, bit for bit.

    ``cache=True`` instead builds every row's image once (4 bytes per value: 4/3 of
    the raw frame per row in gray, 4 times in rgb, a mirrored row as much again) and
    only gathers at sample time: faster, at a memory cost that grows with the data
    (``make bench``, image_cache and memory rows). Validation sets, a fixed few
    episodes, use it.
    """

    CHUNK = 1024  # rows per transform call while building the cache

    def __init__(self, pixels: PixelTable | torch.Tensor, rows: TensorDictBase, env_cfg: Mapping, cache: bool = False):
        super().__init__(in_keys=["history"], out_keys=["observation", "sensors"])
        self.observe = observation_transforms(env_cfg, stack=False)
        if isinstance(pixels, torch.Tensor) and len(pixels):
            pixels = PixelTable([pixels])  # its gather: about 15 times a memory-mapped tensor's own indexing
        self.pixels, self.source, self.kind = pixels, rows["source"].long(), rows["augmentation"]
        self.mask_older_dashboards = masks_older_dashboards(env_cfg)
        self.images = self.sensors = None
        if cache and len(rows):
            self.images, self.sensors = self._observe_rows(torch.arange(len(rows)))
            self.pixels = None

    def _observe_rows(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every row's own image ``[R, C, 96, 96]`` and sensors ``[R, 7]``, chunk by chunk."""
        images = sensors = None
        for start in range(0, len(rows), self.CHUNK):
            chunk = rows[start : start + self.CHUNK]
            observation, sensor = self._observe_stacks(chunk[:, None])
            if images is None:
                images = torch.empty((len(rows), *observation.shape[1:]))
                sensors = torch.empty((len(rows), *sensor.shape[1:]))
            images[start : start + len(chunk)], sensors[start : start + len(chunk)] = observation, sensor
        return images, sensors

    def _observe_stacks(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(observation, sensors)`` of the stacks of rows ``history`` ``[..., N]``, from the raw frames.

        A mirrored frame's dashboard is redrawn on its raw pixels (:func:`mirror_dashboards_`),
        but its road is flipped on its image: the image is made pixel by pixel, so flipping
        it equals imaging the flipped road, to the bit (tested), and costs one strided copy
        instead of a gather of the whole RGB frame and a copy back."""
        pixels = self.pixels[self.source[history]]
        mirrored = (self.kind[history] == AUGMENTATIONS["mirror"]).flatten().nonzero().squeeze(-1)
        if len(mirrored):
            mirror_dashboards_(pixels.view(-1, *pixels.shape[-3:]), mirrored)
        observation, sensors = observe_history(self.observe, pixels)
        if len(mirrored):
            # per frame [frames, C, 96, 96]: a view (observe_history's stacks are contiguous), written in place
            roads = observation.view(-1, observation.shape[-3] // history.shape[-1], *observation.shape[-2:])
            roads = roads[..., :STRIP_TOP, :]
            roads.index_copy_(0, mirrored, roads.index_select(0, mirrored).flip(-1))
        return observation, sensors

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        history = tensordict["history"]
        if self.images is None:
            observation, sensors = self._observe_stacks(history)
        else:
            observation, sensors = stack_images(self.images, history), self.sensors[history[..., -1]]
        if self.mask_older_dashboards:  # the stacks are new tensors either way
            hide_older_dashboards(observation, history.shape[-1])
        tensordict["observation"], tensordict["sensors"] = observation, sensors
        return tensordict

    _call = forward

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset
