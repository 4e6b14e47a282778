"""A privileged scripted driver for CarRacing-v3: pure pursuit plus curve-aware speed.

The expert reads the simulator's state, never pixels: track waypoints from
``env.unwrapped.track``, pose and velocity from ``env.unwrapped.car.hull``. It is

* line: the centre line relaxed into a smoother racing line that stays
  ``line_margin`` inside the road edges (:func:`racing_line`);
* steering: pure pursuit on that line, with a look-ahead that grows with speed,
  aimed from the rear axle, damped against excess yaw rate, rate-limited like a
  human's hands;
* speed: a per-track speed profile from the curvature ahead (``v = sqrt(a_lat /
  kappa)``) that respects braking distances (``v^2 + 2 a_brake d``), met with gas
  or brake; gas is cut while steering hard, while cornering uses most of the grip,
  and while the car slides (traction control), so it never floors it mid-curve.

Stochastic variant (``conf/expert/stochastic.yaml``): with ``lane_offset > 0`` the
expert has two driving styles, the racing line shifted ``lane_offset`` metres to the
left or to the right (through a curve: the inside or the outside line), each with its
own speed profile. It picks one at random per episode, or again every ``style_steps``
steps, and may add Gaussian steering noise. The random stream is seeded by
``style_seed`` and the track itself, so an episode's demonstration is reproducible
while different episodes (and segments) mix both styles: at the same frame the
demonstrations disagree, and each style still drives well.

The expert is a plain function of a gymnasium env
(``ScriptedExpert().act(env.unwrapped) -> np.ndarray([steer, gas, brake])``); its TorchRL
face, the transform that labels every state inside the env, is
:class:`carbc.sim.teacher.ExpertAction`. :func:`recording_drive` turns a label into the
executed action of a recording (DART's noise, forced stops, delayed pedals).
"""

from __future__ import annotations

import math
import zlib
from collections import deque
from collections.abc import Mapping

import numpy as np
import torch

from carbc.config.schema import STOP_STEPS, ExpertConfig, number, whole_number

__all__ = [
    "ExpertConfig",
    "ForcedStops",
    "NoisySteering",
    "ScriptedExpert",
    "recording_drive",
]

WHEELBASE = 3.24  # front-to-rear axle distance of CarRacing's car (car_dynamics WHEELPOS)
REAR_AXLE = 1.64  # rear axle behind the hull's origin
MAX_WHEEL_ANGLE = 0.4  # steering joint limit (rad)
ROAD_HALF_WIDTH = 40 / 6.0  # car_racing TRACK_WIDTH: centre line to road edge


def racing_line(centre: np.ndarray, max_offset: float, iterations: int) -> np.ndarray:
    """A smoother closed path within ``max_offset`` of the centre line.

    Each iteration pulls every point towards the midpoint of its neighbours (which
    lowers curvature), then clamps its sideways offset from the centre line. The
    result straightens corners across the road's width, so curves can be taken
    faster, while every point stays on the road (and every tile is crossed).
    """
    if iterations <= 0 or max_offset <= 0:
        return centre.copy()
    tangent = np.roll(centre, -1, axis=0) - np.roll(centre, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    offset = np.zeros(len(centre))
    for _ in range(iterations):
        path = centre + offset[:, None] * normal
        pull = 0.5 * (np.roll(path, 1, axis=0) + np.roll(path, -1, axis=0)) - path
        offset = np.clip(offset + 0.5 * np.einsum("ij,ij->i", pull, normal), -max_offset, max_offset)
    return centre + offset[:, None] * normal


class ScriptedExpert:
    """Pure-pursuit driver over a gymnasium ``CarRacing`` env's privileged state.

    Call :meth:`reset` at every episode start (it forgets the track), then
    :meth:`act` once per step with ``env.unwrapped``.
    """

    def __init__(self, config: ExpertConfig | Mapping | None = None):
        self.config = config if isinstance(config, ExpertConfig) else ExpertConfig.from_mapping(config)
        self.reset()

    def reset(self) -> None:
        self._track_id = None
        self._index = None
        self._steer = 0.0
        self._steps = 0
        self.style = 0  # which line is driven (0 = the racing line, or: 0 left / 1 right)
        self.offset = 0.0  # the car's distance from the line at the last act() (m, left > 0)
        self.heading_error = 0.0  # the angle between the car and the line there (rad)

    # ------------------------------------------------------------------ track
    def _load_track(self, track) -> None:
        c = self.config
        centre = np.asarray([(x, y) for _, _, x, y in track], dtype=np.float64)
        offset = c.lane_offset
        line = racing_line(centre, ROAD_HALF_WIDTH - c.line_margin - offset, int(c.line_iterations))
        if offset > 0:  # both lanes stay line_margin inside the road edges
            tangent = np.roll(centre, -1, axis=0) - np.roll(centre, 1, axis=0)
            tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
            normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)  # to the left
            lines = [line + offset * normal, line - offset * normal]
        else:
            lines = [line]
        self._lines = [self._line_plan(points) for points in lines]
        # The style stream: the same track (episode) and style_seed give the same choices.
        self._rng = np.random.default_rng([int(c.style_seed), zlib.crc32(centre.tobytes())])
        self._choose_style()
        self._track_id = id(track)
        self._index = None

    def _line_plan(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(points, segment lengths, target speeds)`` of a closed line."""
        seg = np.roll(points, -1, axis=0) - points  # segment i: point i -> i+1
        seg_len = np.linalg.norm(seg, axis=1)
        heading = np.arctan2(seg[:, 1], seg[:, 0])
        turn = np.angle(np.exp(1j * (np.roll(heading, -1) - heading)))  # wrap to [-pi, pi]
        curvature = np.abs(turn) / np.maximum(seg_len, 1e-6)
        # Smooth over +-2 segments: the polyline's corners are not the road's curve.
        kernel = np.ones(5) / 5
        curvature = np.convolve(np.concatenate([curvature[-2:], curvature, curvature[:2]]), kernel, "valid")
        return points, seg_len, self._plan_speeds(seg_len, curvature)

    def _choose_style(self) -> None:
        if len(self._lines) == 1:
            self.style = 0
        elif self.config.style >= 0:
            self.style = int(self.config.style)
        else:
            self.style = int(self._rng.integers(len(self._lines)))
        self._points, self._seg_len, self._speed_profile = self._lines[self.style]

    def _nearest(self, position: np.ndarray) -> int:
        n = len(self._points)
        candidates = np.arange(n)
        if self._index is not None:  # search near the last index so the start line cannot confuse it
            near = (self._index + np.arange(-3, 15)) % n  # never skip tiles where the loop closes
            if np.linalg.norm(self._points[near] - position, axis=1).min() < 20.0:
                candidates = near  # else: lost (spun, off the road): search the whole track
        d = np.linalg.norm(self._points[candidates] - position, axis=1)
        self._index = int(candidates[np.argmin(d)])
        return self._index

    def _point_ahead(self, index: int, distance: float) -> np.ndarray:
        n = len(self._points)
        i = index
        while distance > self._seg_len[i]:
            distance -= self._seg_len[i]
            i = (i + 1) % n
        return self._points[i] + (self._points[(i + 1) % n] - self._points[i]) * (distance / self._seg_len[i])

    def _plan_speeds(self, seg_len: np.ndarray, curvature: np.ndarray) -> np.ndarray:
        """Target speed at every waypoint: the curve limit ahead, reachable by braking.

        ``v(i) = min_j sqrt(a_lat / kappa_j + 2 a_brake d(i, j))`` over the waypoints j
        within ``horizon`` metres ahead of i (and at most ``max_speed``).
        """
        c = self.config
        n = len(seg_len)
        v_curve_sq = c.lateral_accel / np.maximum(curvature, 1e-6)
        ahead = int(np.ceil(c.horizon / max(seg_len.min(), 1e-6))) + 1
        offsets = np.arange(min(ahead, n))
        window = (np.arange(n)[:, None] + offsets[None, :]) % n  # [n, ahead]
        distance = np.concatenate([[0.0], np.cumsum(np.concatenate([seg_len, seg_len]))])
        travelled = distance[np.arange(n)[:, None] + offsets[None, :]] - distance[np.arange(n)][:, None]
        reachable = np.sqrt(v_curve_sq[window] + 2.0 * c.brake_decel * travelled)
        reachable[travelled >= c.horizon] = np.inf
        return np.minimum(reachable.min(axis=1), c.max_speed)

    def _measure_deviation(self, index: int, position: np.ndarray, forward: np.ndarray) -> None:
        """Where the car is against the line: ``offset`` (m, left > 0) and ``heading_error`` (rad).

        Measured at the rear axle, the point pure pursuit steers, against the nearer of
        the two line segments that meet at the nearest waypoint (the distance to the
        polyline there, so a corner's waypoints do not inflate it). A takeover gate
        reads them (:class:`carbc.sim.takeover.ExpertTakeover`).
        """
        n = len(self._points)
        best = None
        for a in ((index - 1) % n, index):
            start, segment = self._points[a], self._points[(a + 1) % n] - self._points[a]
            length = max(float(np.linalg.norm(segment)), 1e-6)
            tangent = segment / length
            along = min(max(float((position - start) @ tangent), 0.0), length)
            distance = float(np.linalg.norm(position - (start + along * tangent)))
            if best is None or distance < best[0]:
                side = tangent[0] * (position - start)[1] - tangent[1] * (position - start)[0]
                best = (distance, math.copysign(distance, side), tangent)
        _, self.offset, tangent = best
        self.heading_error = abs(math.atan2(forward[0] * tangent[1] - forward[1] * tangent[0], forward @ tangent))

    def _target_speed(self, index: int) -> float:
        return float(self._speed_profile[index])

    # ------------------------------------------------------------------ act
    def act(self, env) -> np.ndarray:
        """The action ``[steer, gas, brake]`` for the current state of ``env.unwrapped``."""
        if self._track_id != id(env.track):
            self._load_track(env.track)
        c = self.config
        self._steps += 1
        if c.style_steps > 0 and self._steps % int(c.style_steps) == 0:
            self._choose_style()
        hull = env.car.hull
        angle = hull.angle
        forward = np.array([-math.sin(angle), math.cos(angle)])
        position = np.array(hull.position) - REAR_AXLE * forward
        speed = math.hypot(*hull.linearVelocity)

        index = self._nearest(position)
        self._measure_deviation(index, position, forward)
        lookahead = min(c.lookahead_min + c.lookahead_gain * speed, c.lookahead_max)
        to_target = self._point_ahead(index, lookahead) - position
        distance = max(np.linalg.norm(to_target), 1e-6)
        sin_alpha = (forward[0] * to_target[1] - forward[1] * to_target[0]) / distance  # left > 0
        wheel_angle = math.atan2(2.0 * WHEELBASE * sin_alpha, distance)  # left > 0
        # Yaw damping: steer against yaw rate beyond the path's (catches fishtailing early).
        wanted_yaw_rate = speed * 2.0 * sin_alpha / distance
        wheel_angle -= c.yaw_damping * (hull.angularVelocity - wanted_yaw_rate)
        wheel_angle = max(-MAX_WHEEL_ANGLE, min(MAX_WHEEL_ANGLE, wheel_angle))
        wanted = max(-1.0, min(1.0, -c.steer_gain * wheel_angle))  # action: left < 0
        self._steer += max(-c.steer_rate, min(c.steer_rate, wanted - self._steer))

        target = self._target_speed(index)
        gas = brake = 0.0
        steering_hard = abs(self._steer) > c.steer_gas_cut and speed > c.steer_gas_cut_speed
        cornering = abs(speed * wanted_yaw_rate) > c.gas_grip_fraction * c.lateral_accel  # grip spent turning
        velocity = np.array(hull.linearVelocity)
        slip = (
            math.degrees(
                math.atan2(
                    abs(forward[0] * velocity[1] - forward[1] * velocity[0]), max(float(forward @ velocity), 1e-6)
                )
            )
            if speed > 5.0
            else 0.0
        )
        sliding = slip > c.slip_gas_cut  # traction control: lift off while the car slides
        if speed < target - c.speed_band and not (steering_hard or cornering or sliding):
            gas = c.gas
        elif speed > target + c.speed_band:
            brake = c.brake
        steer = self._steer
        if c.steer_noise > 0:
            steer = max(-1.0, min(1.0, steer + float(self._rng.normal(0.0, c.steer_noise))))
        return np.array([steer, gas, brake], dtype=np.float32)


class NoisySteering:
    """The expert's label with Gaussian noise on its steering, clipped to the action box (DART's recording).

    DART (Laskey et al., 2017) records while the *executed* action carries noise and
    the stored label is the expert's clean action, so the demonstrations show the
    states a slightly wrong learner drifts into, and the way back. Successive noise
    values are correlated (``correlation`` rho: ``n_t = rho n_(t-1) + sqrt(1 - rho^2) std e_t``),
    so the car really drifts instead of jittering about the line. Seeded per episode.
    """

    def __init__(self, std: float, correlation: float = 0.0, seed: int = 0):
        self.std = number("noise.steer", std, minimum=0)
        self.correlation = number("noise.correlation", correlation, minimum=0, below=1)
        self.rng = np.random.default_rng(int(seed))
        self.noise = 0.0

    def __call__(self, label: torch.Tensor) -> torch.Tensor:
        innovation = self.rng.normal(0.0, self.std) * math.sqrt(1.0 - self.correlation**2)
        self.noise = self.correlation * self.noise + innovation
        action = label.clone()
        action[..., 0] = (action[..., 0] + self.noise).clamp(-1.0, 1.0)
        return action


STOP_BRAKE = 0.8  # a forced stop's brake: a standstill in 14-20 steps from 60-90 speed, below the wheel lock at 0.9


class ForcedStops:
    """Now and then the executed action brakes the car to a standstill; the labels stay the expert's.

    The DART idea applied to speed: a policy that brakes too hard, or too long, ends up
    standing in the middle of the track, a state no clean demonstration shows. Here a
    stop starts with probability ``1 / every`` at each step outside one (so on average
    ``every`` steps apart), and for ``steps`` steps the executed gas is 0 and the brake
    :data:`STOP_BRAKE`; the car stops, stands, and then the expert drives off again. The
    stored label of every one of those frames is still the expert's own action, so the
    demonstrations show what to do when standing still mid-track. Seeded per episode.

    With ``min_steer`` a stop starts only at a step whose steering is at least that large
    (``every`` then counts those steps alone): the car stops in a bend, wheels turned,
    where a policy that learnt "no gas while steering hard" from the fast expert stalls
    (experiments/LOG.md), and the expert drives off from there.
    """

    def __init__(self, every: float, steps: int, seed: int = 0, min_steer: float = 0.0):
        self.every = number("noise.stop_every", every, minimum=1, requirement="a number >= 1 (0: no stops)")
        self.steps = whole_number("noise.stop_steps", steps, 1)
        self.min_steer = number("noise.stop_min_steer", min_steer, minimum=0, below=1)
        self.rng = np.random.default_rng((int(seed), 1))  # its own stream: the steering noise stays as it was
        self.left = 0

    def __call__(self, label: torch.Tensor) -> torch.Tensor:
        may_start = not self.left and abs(float(label[..., 0])) >= self.min_steer
        if may_start and self.rng.random() < 1.0 / self.every:
            self.left = self.steps
        if not self.left:
            return label.clone()
        self.left -= 1
        action = label.clone()
        action[..., 1], action[..., 2] = 0.0, STOP_BRAKE
        return action


class DelayedPedals:
    """The executed gas and brake are the expert's own, ``delay`` steps late; the labels stay on time.

    The DART idea applied to the pedals' timing. A policy with history can read its last
    pedals off the screen (the speed's change from frame to frame) and copy them: it
    brakes for as long as it has been braking and stays off the gas after a brake, a
    copycat's inertia (de Haan et al., 2019) that clean demonstrations reward, since the
    expert's pedals come in runs. Here the executed pedals lag the label by ``delay``
    steps, so the car brakes late and long and waits for the gas, and in every such
    frame the stored label is already the expert's next move: releasing the brake while
    the car still brakes, braking while it still accelerates. Copying the past pedals is
    then wrong exactly where they change. The first ``delay`` steps of an episode drive
    with no pedals (the car rolls off on the next step's gas).
    """

    def __init__(self, delay: int):
        delay = whole_number("noise.pedal_delay", delay, 1, requirement="a whole number of steps >= 1 (0: none)")
        self.pending = deque([(0.0, 0.0)] * delay, maxlen=delay)

    def __call__(self, label: torch.Tensor) -> torch.Tensor:
        action = label.clone()
        action[..., 1], action[..., 2] = self.pending[0]
        self.pending.append((float(label[..., 1]), float(label[..., 2])))
        return action


def recording_drive(noise: Mapping | None, seed: int = 0):
    """The executed action as a function of the expert's label: DART's noise (``noise``: ``steer``,
    ``correlation``; :class:`NoisySteering`), delayed pedals (``pedal_delay``; :class:`DelayedPedals`)
    and forced stops (``stop_every``, ``stop_steps``, ``stop_min_steer``; :class:`ForcedStops`, last: a stop overrides
    the pedals), each when it is asked for; the label itself when ``noise`` is empty."""
    noise = noise or {}
    parts = []
    if int(noise.get("pedal_delay", 0) or 0):
        parts.append(DelayedPedals(noise["pedal_delay"]))
    if float(noise.get("steer", 0.0)):
        parts.append(NoisySteering(noise["steer"], noise.get("correlation", 0.0), seed))
    if float(noise.get("stop_every", 0)):
        steps, min_steer = noise.get("stop_steps", STOP_STEPS), noise.get("stop_min_steer", 0.0)
        parts.append(ForcedStops(noise["stop_every"], steps, seed, min_steer))

    def drive(label: torch.Tensor) -> torch.Tensor:
        action = label.clone()
        for part in parts:
            action = part(action)
        return action

    return drive
