"""Episode videos: frames with an action overlay, written as .mp4 or .gif.

`overlay` turns one raw CarRacing frame and the action taken on it (optionally with the
expert's action for comparison) into one video image: the frame upscaled, and a panel
below it with a bar per action component. `write_video` writes a sequence of such images
atomically, so an interrupted write never leaves a half-written file behind.
`record_episode` drives one scored episode again (same seed, same actions) and writes it.

Pillow (text labels) and imageio + imageio-ffmpeg (writing) are imported lazily, so the
rest of the package works without them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from carbc.config.schema import whole_number
from carbc.evaluation.episodes import DriverSpec, run_episode
from carbc.files import atomic_path
from carbc.sim.actions import ACTION_NAMES

__all__ = ["EXPERT_COLOUR", "POLICY_COLOUR", "overlay", "record_episode", "write_video"]

POLICY_COLOUR = (64, 160, 255)  # bars of the action being shown (the policy's)
EXPERT_COLOUR = (255, 160, 32)  # bars of the expert's action, when given

_BACKGROUND = (20, 20, 20)
_TRACK = (60, 60, 60)  # empty part of a bar
_TICK = (150, 150, 150)  # zero mark of the steering bar
_TEXT = (235, 235, 235)

# Panel layout in output pixels (the default font is a fixed size, so this is not scaled).
_MACRO_BLOCK = 16  # ffmpeg/libx264 wants sizes in multiples of 16
_MIN_WIDTH = 224  # narrowest panel that still fits labels, bars and values
_MARGIN = 6
_HEADER_H = 18  # legend line: "policy" / "expert"
_LABEL_W = 40  # "steer", "gas", "brake"
_VALUE_W = 44  # "+0.53"
_LINE_H = 12  # one bar line (policy, then expert) per component
_BAR_H = 8
_ROW_GAP = 4

_PANEL_H = _HEADER_H + len(ACTION_NAMES) * (2 * _LINE_H + _ROW_GAP) + _MARGIN

_SUFFIXES = (".mp4", ".gif")

_Colour = tuple[int, int, int]
_TextItem = tuple[tuple[int, int], str, _Colour]


def overlay(frame: np.ndarray, action: Any, expert_action: Any = None, scale: int = 4) -> np.ndarray:
    """Return `frame` upscaled by `scale` with a panel of action bars below it.

    `action` and `expert_action` are `[steer, gas, brake]` (a sequence, numpy array or
    torch tensor); steer is drawn as a bar growing left/right from the middle of its
    track, gas and brake as bars growing from the left. The policy's action uses
    `POLICY_COLOUR`, the expert's (when given) `EXPERT_COLOUR` on a second line under
    each component, with numeric values on the right. Values outside the action box are
    clipped for drawing only; the printed numbers are the values received.

    The result is uint8 RGB; its height and width are multiples of 16 and depend only on
    the frame's shape and `scale`, never on the actions or on whether an expert action is
    given, so every image of a video has the same size. The frame occupies the top-left
    `H*scale x W*scale` block unchanged (nearest-neighbour upscaling).
    """
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(
            f"overlay needs a uint8 RGB frame of shape [H, W, 3], got shape {frame.shape} dtype {frame.dtype}"
        )
    whole_number("video.scale", scale, 1)
    policy = _as_action(action, "action")
    expert = None if expert_action is None else _as_action(expert_action, "expert_action")

    canvas, texts = _layout(frame, int(scale), policy, expert)
    return _draw_text(canvas, texts)


def write_video(path: str | os.PathLike[str], images: Sequence[np.ndarray], fps: int = 50) -> Path:
    """Write `images` (uint8 RGB, all the same shape) as a video at `fps`; return the path.

    The format follows the suffix: `.mp4` (H.264 through imageio-ffmpeg) or `.gif`
    (Pillow through imageio). Parent directories are created. The file is written to a
    temporary name beside the target and moved into place only once complete; on any
    error the temporary file is removed and the error re-raised, so nothing half-written
    is left.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _SUFFIXES:
        raise ValueError(
            f"cannot write video {path}: unsupported suffix {path.suffix!r}, use one of {', '.join(_SUFFIXES)}"
        )
    if len(images) == 0:
        raise ValueError(f"cannot write video {path}: no images given")
    whole_number("video.fps", fps, 1)

    with atomic_path(path) as tmp:  # the same suffix: the writer picks the format by it
        if suffix == ".mp4":
            _write_mp4(tmp, images, int(fps))
        else:
            _write_gif(tmp, images, int(fps))
    return path


# --- overlay helpers -------------------------------------------------------------------


def _as_action(value: Any, name: str) -> np.ndarray:
    """`[steer, gas, brake]` from a sequence, array or (possibly grad-tracking) tensor."""
    if hasattr(value, "detach"):  # torch tensor, without importing torch
        value = value.detach().cpu().numpy()
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be 3 numbers [steer, gas, brake], got {value!r}") from error
    if array.size != 3:
        raise ValueError(f"{name} must be 3 numbers [steer, gas, brake], got shape {array.shape}")
    return array.reshape(3)


def _ceil_to(n: int, block: int) -> int:
    return -(-n // block) * block


def _fill(canvas: np.ndarray, x0: int, x1: int, y0: int, y1: int, colour: _Colour) -> None:
    """Fill canvas[y0:y1, x0:x1] (half-open, clipped to the canvas)."""
    if x1 > x0 and y1 > y0:
        canvas[y0:y1, x0:x1] = colour


def _layout(
    frame: np.ndarray, scale: int, policy: np.ndarray, expert: np.ndarray | None
) -> tuple[np.ndarray, list[_TextItem]]:
    """Canvas with the upscaled frame and all bars drawn, plus the text still to draw."""
    h, w = frame.shape[0] * scale, frame.shape[1] * scale
    width = _ceil_to(max(w, _MIN_WIDTH), _MACRO_BLOCK)
    height = _ceil_to(h + _PANEL_H, _MACRO_BLOCK)
    canvas = np.empty((height, width, 3), dtype=np.uint8)
    canvas[:] = _BACKGROUND
    canvas[:h, :w] = np.repeat(np.repeat(frame, scale, axis=0), scale, axis=1)

    texts: list[_TextItem] = []
    # Legend: a colour swatch and a name per actor shown.
    y = h + 3
    swatch = (y + 3, y + 3 + _BAR_H)
    _fill(canvas, _MARGIN, _MARGIN + _BAR_H, *swatch, POLICY_COLOUR)
    texts.append(((_MARGIN + _BAR_H + 4, y), "policy", _TEXT))
    if expert is not None:
        x = _MARGIN + 72
        _fill(canvas, x, x + _BAR_H, *swatch, EXPERT_COLOUR)
        texts.append(((x + _BAR_H + 4, y), "expert", _TEXT))

    bar_x0 = _MARGIN + _LABEL_W
    bar_x1 = width - _MARGIN - _VALUE_W
    value_x = bar_x1 + 6
    actors = [(policy, POLICY_COLOUR)] + ([] if expert is None else [(expert, EXPERT_COLOUR)])
    for i, label in enumerate(ACTION_NAMES):
        row_y = h + _HEADER_H + i * (2 * _LINE_H + _ROW_GAP)
        texts.append(((_MARGIN, row_y + _LINE_H // 2), label, _TEXT))
        for line, (values, colour) in enumerate(actors):
            y0 = row_y + line * _LINE_H + (_LINE_H - _BAR_H) // 2
            _draw_bar(
                canvas, bar_x0, bar_x1, y0, y0 + _BAR_H, float(values[i]), centred=(label == "steer"), colour=colour
            )
            texts.append(((value_x, row_y + line * _LINE_H), f"{values[i]:+.2f}", _TEXT))
    return canvas, texts


def _draw_bar(
    canvas: np.ndarray, x0: int, x1: int, y0: int, y1: int, value: float, centred: bool, colour: _Colour
) -> None:
    """One bar on a grey track: centred in [-1, 1] (steer) or from the left in [0, 1]."""
    value = float(np.nan_to_num(value, nan=0.0))
    _fill(canvas, x0, x1, y0, y1, _TRACK)
    if centred:
        mid = (x0 + x1) // 2
        end = mid + round(np.clip(value, -1.0, 1.0) * (x1 - x0) / 2)
        _fill(canvas, min(mid, end), max(mid, end), y0, y1, colour)
        _fill(canvas, mid, mid + 1, y0 - 2, y1 + 2, _TICK)  # zero mark, drawn over the bar
    else:
        end = x0 + round(np.clip(value, 0.0, 1.0) * (x1 - x0))
        _fill(canvas, x0, end, y0, y1, colour)


def _draw_text(canvas: np.ndarray, texts: list[_TextItem]) -> np.ndarray:
    """Draw the labels with Pillow's default font; return a new uint8 array."""
    try:
        from PIL import Image, ImageDraw
    except ImportError as error:
        raise ImportError("carbc.reports.video.overlay needs Pillow for its labels: pip install pillow") from error
    image = Image.fromarray(canvas)
    draw = ImageDraw.Draw(image)
    for xy, text, colour in texts:
        draw.text(xy, text, fill=colour)
    return np.asarray(image, dtype=np.uint8).copy()


# --- writers ---------------------------------------------------------------------------


def _check_image(image: np.ndarray, index: int, expected: tuple[int, ...] | None) -> np.ndarray:
    """The image as a uint8 [H, W, 3] array of the video's shape, else ValueError."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"video image {index} must be uint8 of shape [H, W, 3], got shape {image.shape} dtype {image.dtype}"
        )
    if expected is not None and image.shape != expected:
        raise ValueError(
            f"video image {index} has shape {image.shape}, but the video's images are {expected}; all must match"
        )
    return image


def _write_mp4(path: Path, images: Sequence[np.ndarray], fps: int) -> None:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the FFMPEG plugin's backend; fail clearly here)
    except ImportError as error:
        raise ImportError(
            "writing .mp4 needs imageio and imageio-ffmpeg: pip install imageio imageio-ffmpeg"
        ) from error
    expected = None
    with imageio.get_writer(
        str(path),
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        quality=8,
        macro_block_size=_MACRO_BLOCK,
        ffmpeg_log_level="error",
    ) as writer:
        for index, image in enumerate(images):
            image = _check_image(image, index, expected)
            expected = image.shape
            writer.append_data(image)


def _write_gif(path: Path, images: Sequence[np.ndarray], fps: int) -> None:
    try:
        import imageio.v3 as iio
    except ImportError as error:
        raise ImportError("writing .gif needs imageio and Pillow: pip install imageio pillow") from error
    frames: list[np.ndarray] = []
    for index, image in enumerate(images):
        frames.append(_check_image(image, index, frames[0].shape if frames else None))
    # The v3 Pillow plugin takes the per-frame duration in milliseconds; loop=0 loops forever.
    # (Pillow merges identical consecutive frames, adding up their durations.)
    duration_ms = max(1, round(1000 / fps))
    iio.imwrite(path, np.stack(frames), plugin="pillow", extension=".gif", duration=duration_ms, loop=0)


def record_episode(
    driver: DriverSpec,
    seed: int,
    max_steps: int,
    path: str | os.PathLike[str],
    fps: int = 50,
    scale: int = 4,
    expert_overlay: bool = False,
) -> float:
    """Drive the episode of ``seed`` (an evaluation driver, :mod:`carbc.evaluation.episodes`) and write it as a video.

    Each image shows the frame the driver saw and the action it took on it; with
    ``expert_overlay`` also the expert's action for the same state. Returns the
    episode's reward (the same as its scored episode: the rollout is deterministic).
    """
    keep = ("pixels", "action", "expert_action") if expert_overlay and driver.kind == "run" else ("pixels", "action")
    episode = run_episode((driver, int(seed), int(max_steps), keep))
    trace = episode.trace
    experts = trace.get("expert_action", trace["action"] if expert_overlay else None)
    images = [
        overlay(frame, action, None if experts is None else experts[t], scale=scale)
        for t, (frame, action) in enumerate(zip(trace["pixels"], trace["action"], strict=True))
    ]
    write_video(path, images, fps=fps)
    return episode.score.reward
