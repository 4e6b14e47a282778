"""A simulated person at the keyboard: the scripted expert's judgement through a person's eyes and hands.

The course's users drive CarRacing with four arrow keys, and their runs carry what people
do that the scripted expert does not. :class:`SimulatedPerson` reproduces it, so that
learning from a person's runs can be studied (and tested) without a person:

* judgement: at every step it asks the scripted expert (:class:`~carbc.sim.expert.ScriptedExpert`,
  with the person's own speed target and grip in the expert config) what the scene calls for;
* eyes: it acts on what it saw ``reaction_delay`` steps ago;
* hands: three keys (steering ``-steer_key`` / 0 / ``+steer_key``, gas ``gas_key``, brake
  ``brake_key``), each pressed or released for ``min_hold`` steps at least. A steering
  between the keys is played as a duty cycle: the key goes on and off so that its average
  follows the wanted steering (error diffusion, as a person taps a key through a long bend);
* attention: a lapse starts on average every ``lapse_every`` steps; for ``lapse_steps``
  steps the keys stay as they were, whatever the road does, and then the person recovers,
  late as always.

Its random stream (the lapses) is seeded by the person's ``seed`` and the track, so the same
track gives the same keys: a person's run is reproducible from its seed.

:func:`carbc.sim.teacher.make_teacher` builds the teacher an expert config describes (a person
when it has a ``person`` section), so every place that drives or labels with "the expert"
(``make demos``, ``carbc.evaluate policy=expert``, :class:`~carbc.sim.teacher.ExpertAction`)
drives a person too.
"""

from __future__ import annotations

import zlib
from collections import deque
from collections.abc import Mapping

import numpy as np

from carbc.config.schema import ExpertConfig, PersonConfig
from carbc.sim.expert import MAX_WHEEL_ANGLE, ScriptedExpert

__all__ = ["SimulatedPerson"]


class _Key:
    """One key (or a pair of opposite keys) that a person's hand holds at least ``min_hold`` steps."""

    def __init__(self, min_hold: int):
        self.min_hold = min_hold
        self.value = 0  # -1 / 0 / +1: which key is down
        self.held = min_hold  # steps since it last changed (free to change at once)

    def want(self, value: int) -> int:
        """Press ``value`` if the hand may change now; returns the key that is down this step."""
        if value != self.value and self.held >= self.min_hold:
            self.value, self.held = value, 0
        self.held += 1
        return self.value


class SimulatedPerson:
    """Keyboard driving of the scripted expert's intentions, late, held, and now and then absent.

    The same interface as :class:`~carbc.sim.expert.ScriptedExpert`: :meth:`reset` at each
    episode start, then :meth:`act` once per step with ``env.unwrapped``.

    Attributes after each :meth:`act`: ``intention`` (the expert's action for the scene the
    person reacts to), ``lapsing`` (whether this step's keys came from a lapse).
    """

    def __init__(self, config: ExpertConfig | Mapping):
        config = config if isinstance(config, ExpertConfig) else ExpertConfig.from_mapping(config)
        if config.person is None:
            raise ValueError("a simulated person needs an expert config with a person section (expert=person)")
        self.config = config
        self.person = PersonConfig.from_mapping(config.person, "expert.person")
        self.expert = ScriptedExpert(config)
        self.reset()

    def reset(self) -> None:
        p = self.person
        self.expert.reset()
        self._seen = deque(maxlen=p.reaction_delay + 1)  # the expert's actions for the scenes seen, oldest first
        self._steer, self._gas, self._brake = _Key(p.min_hold), _Key(p.min_hold), _Key(p.min_hold)
        self._error = 0.0  # the duty cycle's running error: wanted steering minus the keys' steering
        self._lapse_left = 0
        self._track_id = None
        self._rng = None
        self.intention = np.zeros(3, dtype=np.float32)
        self.lapsing = False

    def _load_track(self, track) -> None:
        centre = np.asarray([(x, y) for _, _, x, y in track], dtype=np.float64)
        self._rng = np.random.default_rng([int(self.person.seed), zlib.crc32(centre.tobytes()), 7])
        self._track_id = id(track)

    def act(self, env) -> np.ndarray:
        """The keys ``[steer, gas, brake]`` pressed at the current state of ``env.unwrapped``."""
        if self._track_id != id(env.track):
            self._load_track(env.track)
        p = self.person
        self._seen.append(self.expert.act(env))  # the expert follows the whole episode, seen or not
        late = len(self._seen) <= p.reaction_delay  # nothing seen yet that far back: no keys
        self.intention = np.zeros(3, dtype=np.float32) if late else self._seen[0]
        if self._lapse_left == 0 and p.lapse_every and self._rng.random() < 1.0 / p.lapse_every:
            self._lapse_left = p.lapse_steps
        self.lapsing = self._lapse_left > 0
        if self.lapsing:  # looking away: the hands stay as they are
            self._lapse_left -= 1
            for key in (self._steer, self._gas, self._brake):
                key.held += 1
        else:
            self._press(self.intention)
        return np.array(
            [self._steer.value * p.steer_key, self._gas.value * p.gas_key, self._brake.value * p.brake_key],
            dtype=np.float32,
        )

    def _press(self, intention: np.ndarray) -> None:
        """The keys for an intention: steering as a duty cycle of the steering keys, pedals on or off."""
        p = self.person
        # A steering action turns the wheels that many radians, up to their lock (0.4 rad): a key of
        # 1.0 is full lock, so the key's share of the time is the wanted angle over the key's.
        wanted = float(np.clip(intention[0] / min(p.steer_key, MAX_WHEEL_ANGLE), -1.0, 1.0))
        total = self._error + wanted
        target = 1 if total > 0.5 else -1 if total < -0.5 else 0
        pressed = self._steer.want(target)
        self._error = float(np.clip(total - pressed, -1.0, 1.0))  # bounded: no wind-up while a key is held
        self._gas.want(int(intention[1] > 0))
        self._brake.want(int(intention[2] > 0))
