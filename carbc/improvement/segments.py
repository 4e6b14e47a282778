"""Reward filtering: the stretches of an exploring episode that beat the policy's own driving.

CarRacing pays ``1000 / N`` for each of a track's ``N`` tiles the car first touches and
costs 0.1 a frame, so on the same track (the same seed) two drives earn the same tile
reward for the same stretch of road, and the better drive is the one that needs fewer
frames for it. :func:`road_progress` reads the tile reward earned so far off the
rewards (each step's reward plus its frame cost; leaving the playfield's -100 earns
nothing); :func:`faster_segments` cuts an exploring episode into windows of
``length`` steps and keeps each window whose stretch of road (from the progress at its
start to the progress at its end) the policy's own, noise-free drive on the same seed
needed at least ``1 / (1 - margin)`` times as many frames for (and, with a ``horizon``, the
window and the steps after it together too: a fast entry into a bend that ends on the grass
is not kept). A window that earns no
tile, that leaves the playfield, or that goes beyond the road the noise-free drive
covered (how fast that drive would have been there is unknown) is never kept;
consecutive kept windows are merged into one segment.

:func:`stalls` finds where the noise-free drive itself goes wrong (a window of road it
covers far slower than its usual pace: off on the grass, spun, stopped), the places an
exploring drive that branches off it shortly before is most likely to beat it;
:func:`steady_windows` the stretches where it drives at its usual pace with no stall soon after,
the driving a round keeps as it is (``improve.anchor``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FRAME_COST", "faster_segments", "road_progress", "stalls", "steady_windows", "steps_to_cover"]

FRAME_COST = 0.1  # CarRacing's reward per frame without a new tile: -0.1
OFF_PLAYFIELD = -50.0  # a step's reward below this is the -100 of leaving the playfield


def road_progress(rewards) -> np.ndarray:
    """The tile reward earned before each step and after the last: ``[T + 1]``, from 0, non-decreasing."""
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    gained = np.where(rewards < OFF_PLAYFIELD, 0.0, np.maximum(rewards + FRAME_COST, 0.0))
    return np.concatenate([[0.0], np.cumsum(gained)])


def steps_to_cover(progress: np.ndarray, start: float, end: float, tolerance: float = 1e-6) -> float:
    """Frames a drive with ``progress`` (:func:`road_progress`) took from tile reward ``start`` to ``end``.

    ``inf`` when it never got to ``end`` (the exploring drive went further than it did).
    """
    first, last = _reached(progress, start, tolerance), _reached(progress, end, tolerance)
    return math.inf if last >= len(progress) else float(last - first)


def _reached(progress: np.ndarray, value: float, tolerance: float = 1e-6) -> int:
    """The first index of ``progress`` at ``value`` or beyond (``len(progress)``: never)."""
    return int(np.searchsorted(progress, value - tolerance, side="left"))


def _faster(noisy: np.ndarray, clean: np.ndarray, start: int, stop: int, margin: float) -> bool:
    """Whether the noisy drive took ``<= (1 - margin) x`` the clean one's frames for its road of ``start .. stop``.

    Both drives are timed from the first step at the window's first progress: a window that starts
    while its drive stands still is not credited with the standing time the other drive spent
    there (a drive never beats itself), and the noisy one is timed to the window's end.
    """
    if noisy[stop] <= noisy[start]:
        return False
    needed = steps_to_cover(clean, noisy[start], noisy[stop])
    took = stop - _reached(noisy, noisy[start])  # its window and the steps it stood still before it
    return math.isfinite(needed) and took <= (1.0 - margin) * needed


def _append_merged(kept: list[tuple[int, int]], start: int, stop: int) -> None:
    """Append window ``start .. stop`` to ``kept``, merged into the last stretch when it continues it."""
    if kept and kept[-1][1] == start:
        kept[-1] = (kept[-1][0], stop)
    else:
        kept.append((start, stop))


def faster_segments(
    noisy_rewards, clean_rewards, length: int, margin: float, horizon: int = 0, allowed=None
) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the steps of the exploring episode to imitate (see the module docstring).

    Args:
        noisy_rewards: the exploring episode's rewards, ``[T]``.
        clean_rewards: the policy's own drive on the same seed, its rewards.
        length: the window, in steps.
        margin: a window is kept when its frames (from the first step at its starting progress,
            :func:`_faster`) are ``<= (1 - margin) x`` the frames the clean drive needed.
        horizon: the window and the ``horizon`` steps after it must both be that much faster (and
            stay on the playfield), so that a fast entry into a bend that ends off the road is not kept.
        allowed: ``allowed(start, stop)``, whether a window may be kept at all (None: every one).
    """
    noisy_rewards = np.asarray(noisy_rewards, dtype=np.float64).reshape(-1)
    noisy, clean = road_progress(noisy_rewards), road_progress(clean_rewards)
    kept: list[tuple[int, int]] = []
    for start in range(0, len(noisy_rewards) - length + 1, length):
        stop = start + length
        if allowed is not None and not allowed(start, stop):
            continue
        ahead = min(stop + horizon, len(noisy_rewards))
        if (noisy_rewards[start:ahead] < OFF_PLAYFIELD).any() or not _faster(noisy, clean, start, stop, margin):
            continue
        if ahead == stop or _faster(noisy, clean, start, ahead, margin):
            _append_merged(kept, start, stop)
    return kept


def _window_earnings(rewards, length: int) -> np.ndarray:
    """The tile reward each whole window of ``length`` steps earned, ``[T // length]``."""
    progress = road_progress(rewards)
    whole = (len(progress) - 1) // length
    return np.diff(progress[: whole * length + 1 : length])


def stalls(rewards, length: int, slow: float, count: int) -> list[int]:
    """The first steps of the drive's first ``count`` stalls (``rewards``: its rewards, ``[T]``).

    The drive is cut into windows of ``length`` steps; a window stalls when it earns less tile
    reward than ``slow`` x the drive's mean window (the first, from a standstill, the last,
    partial one and a drive too short for two whole windows are not judged). A stall is a
    run of stalling windows; its first step is the start of its first window.
    """
    earned = _window_earnings(rewards, length)
    if len(earned) < 2:
        return []
    threshold = slow * float(earned.mean())
    starts = [k * length for k in range(1, len(earned)) if earned[k] < threshold <= earned[k - 1]]
    return starts[:count]


def steady_windows(rewards, length: int, slow: float, lead: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the stretches of a drive at its usual pace, no stall within ``lead`` windows after.

    A whole window of ``length`` steps is steady when it earns at least ``slow`` x the drive's
    mean window's tile reward (:func:`stalls`' rule, the standing start judged too) and so do the
    ``lead`` windows after it; a window followed by the drive leaving the playfield, or by the
    drive's end with fewer than ``lead`` whole windows left, is not (how it went on is unknown).
    Consecutive steady windows are merged.
    """
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    earned = _window_earnings(rewards, length)
    if len(earned) == 0:
        return []
    good = earned >= slow * float(earned.mean())
    if (rewards < OFF_PLAYFIELD).any():
        good[min(len(good), int(np.argmax(rewards < OFF_PLAYFIELD)) // length) :] = False
    kept: list[tuple[int, int]] = []
    for k in range(len(good) - lead):
        if good[k : k + lead + 1].all():
            start, stop = k * length, (k + 1) * length
            _append_merged(kept, start, stop)
    return kept
