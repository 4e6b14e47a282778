"""Pixel-side TorchRL transforms for CarRacing frames.

Both transforms (:class:`SensorStrip`, :class:`FrameImage`) work on a single frame
and on any batch of frames, so the same instance serves inside the environment and
on replay-buffer samples.

Dashboard geometry (CarRacing-v3, 96x96 ``state_pixels``). The renderer draws the
indicators on a 1000x800 surface in units of ``s = W/40`` (2.4 columns) and
``h = H/40`` (2.4 rows), then area-shrinks it to 96x96 with pygame's smoothscale:

============  =========================================  ============================
indicator     pixels                                     length of the bar
============  =========================================  ============================
black strip   rows 84-95                                 -
speed         white, cols 12-14, up from row 93.6        0.02 * |v| units
ABS wheel k   blue, cols 16.8+2.4k .. 19.2+2.4k, same    0.01 * omega_k units
steering      green, rows 86.4-91.2, from col 48         -10 * joint angle units
gyroscope     red, same rows, from col 72                -0.8 * angular velocity
============  =========================================  ============================

A bar's length is read as the summed coverage of one column (or row) that it
fully covers, so the reading has sub-pixel resolution. smoothscale spreads each
bar edge by a fixed amount (:data:`VERTICAL_EDGE_BLUR`, :data:`HORIZONTAL_EDGE_BLUR`,
measured against the renderer's geometry), which is removed.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import GrayScale, ToTensorImage, Transform
from torchrl.envs.transforms.functional import rgb_to_grayscale

__all__ = ["SENSOR_NAMES", "FrameImage", "SensorStrip"]

SENSOR_NAMES = ("speed", "abs_0", "abs_1", "abs_2", "abs_3", "steering", "gyroscope")

STRIP_TOP = 84  # first dashboard row
FULL_INTENSITY = 253.0  # a 255 bar fully covering a pixel reads 253 after smoothscale
UNIT = 2.4  # pixels per indicator unit, both axes (96/1000*25 and 96/800*20)

# Vertical bars: the column inside each bar that it always covers fully.
SPEED_COLUMN = 13
ABS_COLUMNS = (18, 20, 23, 25)
VERTICAL_BASELINE_ROW = 93.6  # bars grow up from here (down when negative)
VERTICAL_EDGE_BLUR = 0.23  # rows of spill that smoothscale adds to a bar
# Horizontal bars: the row they always cover fully, their origin column, and the
# columns a bar can reach (steering is limited to ~0.42 rad = 10 columns each way;
# the gyroscope window spans +-12 columns = 6.25 rad/s). The windows keep the
# score digits (cols 1-10) out of the reading.
HORIZONTAL_ROW = 88
STEERING_ORIGIN, STEERING_WINDOW = 48, slice(36, 60)
GYRO_ORIGIN, GYRO_WINDOW = 72, slice(60, 96)

# Scales that bring each physical quantity to about [0, 1] or [-1, 1].
SPEED_SCALE = 100.0  # |hull linear velocity|
OMEGA_SCALE = 200.0  # wheel angular velocity
STEERING_SCALE = 0.4  # front-wheel joint angle limit (rad)
GYRO_SCALE = 5.0  # hull angular velocity (rad/s)


# Every reading is a few exact integer sums over the strip's pixels (a bar's
# coverage), followed by a little arithmetic. The sums are one small matrix product
# over the pixels they read, SENSOR_PIXELS (flat indices into the uint8 strip
# [12, 96, 3]), with +-1 weights, SENSOR_SUMS:
#   columns 0-4: a vertical bar's coverage (speed, abs x4), its whole column;
#   columns 5-9: its coverage below the baseline minus above it (> 0: drawn down);
#   column 10, 11: steering, gyroscope: right of the origin minus left of it (each
#   side's edge spill into the other cancels).
# The white speed bar is read on green, the blue ABS bars on blue; steering is
# green and the gyroscope red on HORIZONTAL_ROW.
def _sensor_sums() -> tuple[np.ndarray, np.ndarray]:
    weights = np.zeros((96 - STRIP_TOP, 96, 3, 12), dtype=np.float32)
    below = int(VERTICAL_BASELINE_ROW) - STRIP_TOP + 1  # row 93 straddles the baseline: counted above
    for k, (column, channel) in enumerate(zip((SPEED_COLUMN, *ABS_COLUMNS), (1, 2, 2, 2, 2), strict=True)):
        weights[:, column, channel, k] = 1
        weights[:below, column, channel, 5 + k] = -1
        weights[below:, column, channel, 5 + k] = 1
    row = HORIZONTAL_ROW - STRIP_TOP
    for k, (origin, window, channel) in enumerate(
        ((STEERING_ORIGIN, STEERING_WINDOW, 1), (GYRO_ORIGIN, GYRO_WINDOW, 0))
    ):
        weights[row, window.start : origin, channel, 10 + k] = -1
        weights[row, origin : window.stop, channel, 10 + k] = 1
    weights = weights.reshape(-1, 12)
    pixels = np.flatnonzero(weights.any(-1))
    return pixels, weights[pixels]


SENSOR_PIXELS, SENSOR_SUMS = _sensor_sums()
# Bar length (rows or columns) -> scaled reading. The renderer draws -10 * steering
# angle and -0.8 * angular velocity: right is negative, hence the negative factors.
VERTICAL_FACTORS = (1.0 / np.array((0.02 * UNIT * SPEED_SCALE, *(0.01 * UNIT * OMEGA_SCALE,) * 4))).astype(np.float32)
HORIZONTAL_FACTORS = (-1.0 / np.array((10 * UNIT * STEERING_SCALE, 0.8 * UNIT * GYRO_SCALE))).astype(np.float32)


def read_sensors(pixels: torch.Tensor) -> torch.Tensor:
    """``[..., 96, 96, 3]`` uint8 frames -> ``[..., 7]`` float32 readings (see :data:`SENSOR_NAMES`).

    Speed and ABS are scaled to about [0, 1]; steering (front-wheel angle, positive
    = left) and gyroscope (hull angular velocity, positive = counter-clockwise) to
    about [-1, 1]. Signs follow Box2D's: they agree with the simulator's state.

    This runs in every env step, right after the simulator has filled the caches
    with its own work, so it is written for few operations (each costs several
    microseconds there): one gather of the pixels read, one matrix product giving
    every coverage sum (exact: integers), a little arithmetic. A frame reads the
    same alone or in any batch.
    """
    if pixels.shape[-3:] != (96, 96, 3):
        raise ValueError(f"SensorStrip expects CarRacing frames of shape [..., 96, 96, 3], got {tuple(pixels.shape)}")
    strip = pixels[..., STRIP_TOP:, :, :].cpu().numpy()  # uint8 [..., 12, 96, 3]: all that is read
    values = strip.reshape(*strip.shape[:-3], -1)[..., SENSOR_PIXELS].astype(np.float32)
    sums = np.einsum("...i,ij->...j", values, SENSOR_SUMS)  # numpy's own loop: no BLAS threads woken per step
    length = np.maximum(sums[..., :5] / np.float32(FULL_INTENSITY) - np.float32(VERTICAL_EDGE_BLUR), np.float32(0))
    vertical = np.where(sums[..., 5:10] > 0, -length, length) * VERTICAL_FACTORS
    horizontal = sums[..., 10:] / np.float32(FULL_INTENSITY) * HORIZONTAL_FACTORS
    return torch.from_numpy(np.concatenate([vertical, horizontal], axis=-1)).to(pixels.device)


class SensorStrip(Transform):
    """Write ``sensors`` = [speed, abs x4, steering, gyroscope] read from the dashboard.

    Args:
        in_keys: the raw uint8 HWC frame key (default ``"pixels"``).
        out_keys: where the float32 ``[..., 7]`` reading goes (default ``"sensors"``).

    The frame is left untouched. See :func:`read_sensors` for units and signs.
    """

    def __init__(self, in_keys=("pixels",), out_keys=("sensors",)):
        super().__init__(in_keys=list(in_keys), out_keys=list(out_keys))

    def _apply_transform(self, pixels: torch.Tensor) -> torch.Tensor:
        return read_sensors(pixels)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            pixel_spec = observation_spec[in_key]
            observation_spec[out_key] = Unbounded(
                shape=(*pixel_spec.shape[:-3], len(SENSOR_NAMES)),
                dtype=torch.float32,
                device=pixel_spec.device,
            )
        return observation_spec


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _gray_into(rgb: np.ndarray, gray: np.ndarray, weights: np.ndarray) -> None:
    """``gray`` (flat float32, P values) = TorchRL's ``rgb_to_grayscale`` of flat uint8 ``rgb`` (3P values) / 255.

    Each pixel's ``(r / 255 * w_r + g / 255 * w_g) + b / 255 * w_b`` in float32: the operations
    of ``ToTensorImage`` and ``rgb_to_grayscale`` in their order (no fast-math, so LLVM may
    neither reorder nor fuse them), so the values are theirs to the bit (all 256³ colours
    checked in the tests). One compiled pass: about 7 times as fast as the earlier numpy
    conversion split over 2 threads (experiments/LOG.md), and it needs no threads.
    """
    denominator = np.float32(255)
    w_r, w_g, w_b = weights[0], weights[1], weights[2]
    for p in range(gray.shape[0]):
        red = np.float32(rgb[3 * p]) / denominator * w_r
        green = np.float32(rgb[3 * p + 1]) / denominator * w_g
        gray[p] = (red + green) + np.float32(rgb[3 * p + 2]) / denominator * w_b


class FrameImage(ToTensorImage):
    """``pixels`` uint8 HWC -> ``observation`` float CHW in [0, 1], then optionally gray and score-masked.

    TorchRL's ``ToTensorImage`` (this class) followed by TorchRL's ``GrayScale``
    arithmetic and the score mask (rows 84-95, cols 0-11 zeroed, so a network cannot
    read the digits), done in one transform: the values are bit-identical to the
    three transforms chained, but the env pays TorchRL's per-transform step machinery
    (key lookups, ``_call``, the inverse pass, specs) once instead of three times.

    Args:
        gray: average the colour channels with TorchRL's ``rgb_to_grayscale`` (1 channel).
        mask_score: zero the score digits.
        in_keys, out_keys: the raw frame key and where the image goes.
    """

    SCORE_ROWS = slice(84, 96)
    SCORE_COLS = slice(0, 12)

    def __init__(self, gray: bool, mask_score: bool, in_keys=("pixels",), out_keys=("observation",)):
        super().__init__(in_keys=list(in_keys), out_keys=list(out_keys), from_int=True)
        self.gray, self.mask_score = bool(gray), bool(mask_score)

    def _apply_transform(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.convert(pixels)

    def convert(self, pixels: torch.Tensor) -> torch.Tensor:
        """The image of frames ``[..., 96, 96, 3]``, outside a TensorDict (``Driver``'s fast path)."""
        if self.gray and pixels.dtype == torch.uint8:
            image = self._gray(pixels)
        else:
            # ToTensorImage(from_int=True)'s own operations, in its order: HWC -> CHW, / 255, its dtype;
            # a new tensor (the division), safe to change in place
            image = pixels.movedim(-1, -3).div(255).to(self.dtype)
            if self.gray:
                image = rgb_to_grayscale(image)
        if self.mask_score:
            image[..., self.SCORE_ROWS, self.SCORE_COLS] = 0
        return image

    _GRAY_WEIGHTS = np.array([0.2989, 0.587, 0.114], dtype=np.float32)  # rgb_to_grayscale's, as float32

    @classmethod
    def _gray(cls, pixels: torch.Tensor) -> torch.Tensor:
        """``rgb_to_grayscale(ToTensorImage(pixels))``, the same float operations in the same order
        (:func:`_gray_into`), in one compiled pass over the batch."""
        frames = np.ascontiguousarray(pixels.cpu().numpy())
        gray = np.empty(frames.shape[:-1], dtype=np.float32)
        _gray_into(frames.reshape(-1), gray.reshape(-1), cls._GRAY_WEIGHTS)
        return torch.from_numpy(gray).unsqueeze(-3).to(pixels.device)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec = super().transform_observation_spec(observation_spec)
        if self.gray:  # TorchRL's own spec arithmetic for the channel reduction
            observation_spec = GrayScale(in_keys=self.out_keys).transform_observation_spec(observation_spec)
        return observation_spec  # masking changes neither shape, dtype nor bounds
