"""Frame history: which frames a stack of N holds, one rule for the env, the training buffer and the driver.

At step ``s`` of an episode a stack holds the frames of steps ``s-N+1 .. s``, oldest
first; where the episode is younger than N frames, its first frame stands in for the
missing ones. That is what TorchRL's ``CatFrames`` gives in the env (its buffer starts
filled with the reset frame); everything that stacks frames outside the env (the
training buffer, :class:`FrameHistory` in the driver, ``carbc.modes``) goes through
:func:`history_rows`, and the tests prove both sides equal.

With ``env.mask_older_dashboards`` every frame of a stack but the newest has its
dashboard strip zeroed (:func:`hide_older_dashboards`; :class:`OlderDashboardMask` in
the env). Against copycat (de Haan et al. 2019, Wen et al. 2020): the strip's steering
and gyroscope bars show the previous actions, and a net with history can learn to copy
them instead of reading the road. The newest frame keeps its strip (speed, ABS, the
current wheel angle), as a 1-frame policy sees it.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import Compose, Transform

from carbc.sim.transforms import STRIP_TOP

__all__ = [
    "FrameHistory",
    "OlderDashboardMask",
    "hide_older_dashboards",
    "history_rows",
    "masks_older_dashboards",
    "observe_history",
    "stack_images",
]


def history_rows(rows: torch.Tensor, steps: torch.Tensor, frame_stack: int) -> torch.Tensor:
    """Rows ``[..., N]`` of each frame's stack, oldest first.

    ``rows`` are the frames' own rows in a table that holds each episode's frames in
    order, ``steps`` their steps within their episode (the first frame is step 0).
    """
    back = torch.arange(frame_stack - 1, -1, -1)  # N-1 .. 0 frames back
    return rows[..., None] - torch.minimum(back, steps.long()[..., None])


def stack_images(images: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """The stacks of ``rows`` ``[..., N]`` from per-frame ``images`` ``[R, C, H, W]``: ``[..., N*C, H, W]``."""
    return images[rows].flatten(-4, -3)


def observe_history(observe: Compose, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(observation, sensors)`` of raw frame stacks ``pixels`` uint8 ``[..., N, 96, 96, 3]``.

    ``observe`` is ``observation_transforms(cfg, stack=False)``; the images are stacked
    on the channel axis as :func:`stack_images` does, and the sensors are the newest frame's.
    """
    frames = observe(TensorDict(pixels=pixels, batch_size=pixels.shape[:-3]))
    return frames["observation"].flatten(-4, -3), frames["sensors"][..., -1, :]


def masks_older_dashboards(env_cfg) -> bool:
    """Whether ``env_cfg``'s stacks hide the dashboard of all frames but the newest (older configs lack the key)."""
    return bool(env_cfg.get("mask_older_dashboards", False)) and int(env_cfg["frame_stack"]) > 1


def hide_older_dashboards(stacks: torch.Tensor, frame_stack: int) -> torch.Tensor:
    """Zero the dashboard strip of every frame of ``stacks`` ``[..., N*C, 96, 96]`` but the newest, in place."""
    channels = stacks.shape[-3] // frame_stack
    stacks[..., : (frame_stack - 1) * channels, STRIP_TOP:, :] = 0
    return stacks


class OlderDashboardMask(Transform):
    """The env's side of :func:`hide_older_dashboards`, after ``CatFrames`` (a new tensor: CatFrames keeps its own)."""

    def __init__(self, frame_stack: int, in_keys=("observation",)):
        super().__init__(in_keys=list(in_keys), out_keys=list(in_keys))
        self.frame_stack = int(frame_stack)

    def _apply_transform(self, stacks: torch.Tensor) -> torch.Tensor:
        return hide_older_dashboards(stacks.clone(), self.frame_stack)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)


class FrameHistory:
    """The stacks of one episode, frame by frame: ``reset()``, then ``push(image)`` at every step.

    It keeps only the last N images and picks the stack's rows with :func:`history_rows`;
    ``mask_older_dashboards`` hides the older frames' dashboards (:func:`hide_older_dashboards`).
    """

    def __init__(self, frame_stack: int, mask_older_dashboards: bool = False):
        self.frame_stack = int(frame_stack)
        self.mask_older_dashboards = bool(mask_older_dashboards) and self.frame_stack > 1
        self.images: list[torch.Tensor] = []
        self.step = 0

    def reset(self) -> None:
        self.images, self.step = [], 0

    def push(self, image: torch.Tensor) -> torch.Tensor:
        """This step's stack ``[N*C, H, W]`` after the frame's ``image`` ``[C, H, W]``."""
        if self.frame_stack == 1:  # the stack is the frame
            self.step += 1
            return image
        self.images = [*self.images, image][-self.frame_stack :]
        first_row = self.step - len(self.images) + 1  # the episode row of images[0]
        rows = history_rows(torch.tensor(self.step), torch.tensor(self.step), self.frame_stack) - first_row
        self.step += 1
        stacks = stack_images(torch.stack(self.images), rows)
        return hide_older_dashboards(stacks, self.frame_stack) if self.mask_older_dashboards else stacks
