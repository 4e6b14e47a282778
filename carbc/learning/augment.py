"""Image augmentation for CarRacing frames.

Two kinds (``conf/augmentation/``):

* **materialised** — every demonstration frame gets a mirrored copy: a row of its own in
  the training buffer beside the originals, tagged with its ``augmentation`` kind and
  ``source`` frame, so a user can count and audit them. Its image is made from the stored
  frame whenever the row is sampled: the image of :func:`mirror_frames`' output, built as
  its dashboard redrawn by :func:`mirror_dashboard` and its road flipped on the image
  (``StackedObservation``). The road (rows 0-83) is flipped left-right and steering
  negated; the dashboard is *not* flipped but redrawn as the mirrored car would show
  it: steering and gyroscope bars reflected about their origins (their sensors change
  sign), left and right ABS bars swapped (wheels 0<->1, 2<->3); speed and score stay.
* **random, at sample time** — :class:`RandomColour`, :class:`RandomShift`,
  :class:`RandomNoise`: replay-buffer transforms on the float ``observation``, drawn
  anew for every sample. A replay buffer calls ``.eval()`` on its transforms, so they
  are switched by config, never by training mode.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numba
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from carbc.sim.transforms import (
    ABS_COLUMNS,
    GYRO_ORIGIN,
    STEERING_ORIGIN,
    STEERING_WINDOW,
    STRIP_TOP,
    UNIT,
)

__all__ = [
    "AUGMENTATIONS",
    "RANDOM_AUGMENTATIONS",
    "RandomColour",
    "RandomNoise",
    "RandomShift",
    "mirror_actions",
    "mirror_dashboard",
    "mirror_dashboards_",
    "mirror_frames",
    "random_augmentations",
]

AUGMENTATIONS = {"none": 0, "mirror": 1}  # the ``augmentation`` tag of stored rows

_ABS_FIRST_COL, _ABS_LAST_COL = 16, 27  # ABS bars span cols 16.8 .. 26.4
_ABS_SWAP = (1, 0, 3, 2)  # mirrored car: left and right wheels trade places
_GYRO_REFLECT = slice(GYRO_ORIGIN - 12, GYRO_ORIGIN + 12)  # +-12 cols around the origin


def _abs_coverage() -> torch.Tensor:
    """``[4, cols]``: how much of each dashboard column in 16..26 wheel k's bar covers."""
    cols = torch.arange(_ABS_FIRST_COL, _ABS_LAST_COL, dtype=torch.float32)
    starts = 7 * UNIT + UNIT * torch.arange(4, dtype=torch.float32)  # wheel k: place 7+k
    left = torch.maximum(cols[None], starts[:, None])
    right = torch.minimum(cols[None] + 1, starts[:, None] + UNIT)
    return (right - left).clamp(0, 1)


_ABS_COVERAGE_NUMPY = _abs_coverage().numpy()


def _reflect(pixels: torch.Tensor) -> torch.Tensor:
    """The data movement of a mirror: road flipped left-right, steering and gyroscope bars reflected."""
    out = pixels.clone()
    out[..., :STRIP_TOP, :, :] = pixels[..., :STRIP_TOP, :, :].flip(-2)
    strip = pixels[..., STRIP_TOP:, :, :]
    # steering: the window is symmetric about its origin, so a flip of it reflects the bar
    assert STEERING_WINDOW.start + STEERING_WINDOW.stop == 2 * STEERING_ORIGIN
    out[..., STRIP_TOP:, STEERING_WINDOW, :] = strip[..., STEERING_WINDOW, :].flip(-2)
    out[..., STRIP_TOP:, _GYRO_REFLECT, :] = strip[..., _GYRO_REFLECT, :].flip(-2)
    return out


# Where each value of a mirrored dashboard strip comes from in the strip (flat positions):
# the reflection applied to the positions themselves, so one gather does it. The road's
# rows only trade places within rows, the strip's within the strip.
_FRAME_SHAPE = (96, 96, 3)
_STRIP_SHAPE = (_FRAME_SHAPE[0] - STRIP_TOP, *_FRAME_SHAPE[1:])
_FRAME_POSITIONS = torch.arange(math.prod(_FRAME_SHAPE)).reshape(_FRAME_SHAPE)
_STRIP_SOURCE = (_reflect(_FRAME_POSITIONS)[STRIP_TOP:] - _FRAME_POSITIONS[STRIP_TOP, 0, 0]).reshape(-1)
_STRIP_SOURCE_NUMPY = _STRIP_SOURCE.numpy()
_ABS_SWAPPED_COLUMNS = tuple(ABS_COLUMNS[k] for k in _ABS_SWAP)  # the column each redrawn wheel k is read from


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _mirror_strips(strips: np.ndarray, rows: np.ndarray, source: np.ndarray, coverage: np.ndarray) -> None:
    """Mirror rows ``rows`` of uint8 ``strips`` ``[R, 12*96*3]`` (flat dashboard strips) in place.

    Every value moves to where the reflection puts it (``source``: :data:`_STRIP_SOURCE`), then
    each ABS column is redrawn from the swapped wheels' full columns, ``coverage``-weighted, and
    rounded. The weights are multiples of 0.2 on integer pixels, so no sum comes near a
    rounding tie, and any order of the 4-term sums rounds alike (the tests compare torch's einsum).
    """
    original = np.empty(strips.shape[1], dtype=np.uint8)
    width = _STRIP_SHAPE[1] * 3
    for row in rows:
        strip = strips[row]
        original[:] = strip
        for position in range(strip.shape[0]):
            strip[position] = original[source[position]]
        for r in range(_STRIP_SHAPE[0]):
            for c in range(_ABS_LAST_COL - _ABS_FIRST_COL):
                for h in range(3):
                    value = np.float32(0)
                    for k in range(4):
                        wheel_column = _ABS_SWAPPED_COLUMNS[k]
                        value += coverage[k, c] * np.float32(original[r * width + wheel_column * 3 + h])
                    strip[r * width + (_ABS_FIRST_COL + c) * 3 + h] = np.uint8(min(max(np.rint(value), 0.0), 255.0))


def mirror_dashboards_(frames: torch.Tensor, which: torch.Tensor) -> torch.Tensor:
    """Mirror the dashboards of frames ``which`` of uint8 ``frames`` ``[F, 96, 96, 3]`` in place
    (:func:`mirror_dashboard`'s result; the road is left alone). One compiled pass, no copies."""
    if frames.dtype != torch.uint8 or tuple(frames.shape[1:]) != _FRAME_SHAPE or not frames.is_contiguous():
        raise ValueError(f"mirror_dashboards_ takes contiguous uint8 frames [F, 96, 96, 3], not {list(frames.shape)}")
    if len(which) and (int(which.min()) < 0 or int(which.max()) >= len(frames)):  # the kernel does not check
        raise IndexError(f"mirror_dashboards_: frame indices must be in 0..{len(frames) - 1}")
    flat = frames.numpy().reshape(len(frames), -1)[:, STRIP_TOP * _STRIP_SHAPE[1] * 3 :]  # a view: each frame's strip
    _mirror_strips(flat, which.numpy().astype(np.int64), _STRIP_SOURCE_NUMPY, _ABS_COVERAGE_NUMPY)
    return frames


def mirror_dashboard(strips: torch.Tensor) -> torch.Tensor:
    """Mirrored copies of uint8 dashboard strips ``[..., 12, 96, 3]`` (frame rows 84-95): bars
    reflected, ABS bars swapped, speed and score kept (see the module doc)."""
    if tuple(strips.shape[-3:]) != _STRIP_SHAPE:
        raise ValueError(f"mirror_dashboard takes dashboard strips [..., 12, 96, 3], not {list(strips.shape)}")
    out = strips.to("cpu", torch.uint8, copy=True).contiguous()
    flat = out.numpy().reshape(-1, _STRIP_SOURCE.numel())
    _mirror_strips(flat, np.arange(len(flat)), _STRIP_SOURCE_NUMPY, _ABS_COVERAGE_NUMPY)
    return out.to(strips.device)


def mirror_frames(pixels: torch.Tensor) -> torch.Tensor:
    """Mirrored copies of uint8 frames ``[..., 96, 96, 3]``: the road flipped left-right, the
    dashboard redrawn by :func:`mirror_dashboard` (see the module doc)."""
    if tuple(pixels.shape[-3:]) != _FRAME_SHAPE:
        raise ValueError(f"mirror_frames takes CarRacing frames [..., 96, 96, 3], not {list(pixels.shape)}")
    return torch.cat([pixels[..., :STRIP_TOP, :, :].flip(-2), mirror_dashboard(pixels[..., STRIP_TOP:, :, :])], -3)


def mirror_actions(actions: torch.Tensor) -> torch.Tensor:
    """``[steer, gas, brake]`` of the mirrored car: steering changes sign."""
    out = actions.clone()
    out[..., 0] = -out[..., 0]
    return out


class _ObservationAugmentation(Transform):
    """Base: a random change of the float ``observation`` [..., C, 96, 96], per sample."""

    def __init__(self, in_keys=("observation",), generator: torch.Generator | None = None):
        super().__init__(in_keys=list(in_keys), out_keys=list(in_keys))
        self.generator = generator

    def _uniform(self, shape, low: float, high: float, like: torch.Tensor) -> torch.Tensor:
        u = torch.rand(shape, generator=self.generator, dtype=like.dtype)
        return (low + (high - low) * u).to(like.device)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset  # sample-time only: the env's observations are never augmented


class RandomColour(_ObservationAugmentation):
    """Brightness and contrast jitter: ``x' = clamp((x - mean) * c + mean + b, 0, 1)``."""

    def __init__(self, brightness: float = 0.1, contrast: float = 0.2, **kwargs):
        super().__init__(**kwargs)
        self.brightness, self.contrast = brightness, contrast

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        batch = (*obs.shape[:-3], 1, 1, 1)
        b = self._uniform(batch, -self.brightness, self.brightness, obs)
        c = self._uniform(batch, 1 - self.contrast, 1 + self.contrast, obs)
        mean = obs.mean(dim=(-3, -2, -1), keepdim=True)
        return ((obs - mean) * c + mean + b).clamp(0, 1)


class RandomShift(_ObservationAugmentation):
    """Shift the road part (rows 0-83) by up to ``pixels`` in x and y (edges repeat).

    The dashboard stays in place, so the sensors it shows are unchanged. One gather for the
    whole batch: each sample's road rows and columns, shifted and clamped to the road's edges
    (what replicate padding repeats), index its pixels.
    """

    def __init__(self, pixels: int = 4, **kwargs):
        super().__init__(**kwargs)
        self.pixels = int(pixels)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        if self.pixels <= 0:
            return obs
        flat = obs.reshape(-1, *obs.shape[-3:])
        samples, channels, width = flat.shape[0], flat.shape[-3], flat.shape[-1]
        shifts = torch.randint(0, 2 * self.pixels + 1, (samples, 2), generator=self.generator).to(obs.device)
        shifts = shifts - self.pixels  # [dy, dx] per sample, in -pixels..pixels
        rows = (torch.arange(STRIP_TOP, device=obs.device) + shifts[:, :1]).clamp(0, STRIP_TOP - 1)  # [N, 84]
        cols = (torch.arange(width, device=obs.device) + shifts[:, 1:]).clamp(0, width - 1)  # [N, W]
        source = (rows[:, :, None] * width + cols[:, None, :]).reshape(samples, 1, -1)  # flat road positions
        road = flat.flatten(-2).gather(-1, source.expand(samples, channels, -1)).unflatten(-1, (STRIP_TOP, width))
        return torch.cat([road, flat[..., STRIP_TOP:, :]], dim=-2).reshape(obs.shape)


class RandomNoise(_ObservationAugmentation):
    """Additive Gaussian pixel noise of standard deviation ``std`` (then clamped to [0, 1])."""

    def __init__(self, std: float = 0.02, **kwargs):
        super().__init__(**kwargs)
        self.std = std

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(obs.shape, generator=self.generator, dtype=obs.dtype).to(obs.device)
        return (obs + self.std * noise).clamp(0, 1)


RANDOM_AUGMENTATIONS = {"colour": RandomColour, "shift": RandomShift, "noise": RandomNoise}


def random_augmentations(
    names: Sequence[str], options: Mapping | None = None, generator: torch.Generator | None = None
) -> list[Transform]:
    """Sample-time augmentation transforms by name (``colour``, ``shift``, ``noise``)."""
    unknown = sorted(set(names) - set(RANDOM_AUGMENTATIONS))
    if unknown:
        raise ValueError(f"unknown random augmentation(s) {unknown}; known: {sorted(RANDOM_AUGMENTATIONS)}")
    options = dict(options or {})
    return [RANDOM_AUGMENTATIONS[n](**dict(options.get(n, {})), generator=generator) for n in names]
