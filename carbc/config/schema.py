"""The config schema: every config group's keys, types and ranges, in one place.

Each group is a frozen dataclass (typed fields, checked in ``__post_init__``), built from
a mapping by ``from_mapping``; a bad value is a :class:`ConfigError` (a ``ValueError``):
one sentence naming the key, its value and what to give, e.g.
``env.frame_stack=0 must be >= 1 (1 = no stacking)``. The entry points turn it into one
``error:`` line and exit code 2 (:func:`carbc.config.user_errors`).

* :func:`validate_command` checks a command's whole config (train, evaluate, collect,
  dagger, teach) once, before anything is collected, driven or written;
* :func:`validate_group` checks one group, e.g. the ``env`` or ``expert`` of a config read
  back from disk (a checkpoint, a store's manifest);
* the helpers :func:`whole_number`, :func:`number`, :func:`choice`, :func:`flag` and
  :func:`workers_setting` are the one implementation of each kind of check (an int that
  is not a bool, in a range; a real number in a range; ...) for the few objects that
  take a setting directly (:class:`~carbc.sim.expert.ForcedStops`, ...).

The values a default config uses are written in ``conf/`` alone. A field's default here
is the value a group has when its key is absent: the "off" value of an optional feature
(noise, a stochastic expert's styles), or the value the config gives it
(:class:`ExpertConfig`, :class:`GateConfig`: tests/test_configs.py holds them equal).

Nothing here imports torch or any stage: the ``head`` and ``network`` groups are checked by
carbc's registered classes, which ``carbc.learning`` registers here (:func:`register_group`).
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import KW_ONLY, MISSING, dataclass, field, fields
from typing import Any, ClassVar

from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = [
    "AUGMENTATIONS",
    "BALANCE_MODES",
    "CHECKPOINT_KEEPS",
    "COLORS",
    "COMMANDS",
    "GROUPS",
    "IMPROVE_METHODS",
    "ROUND_FINALS",
    "STOP_STEPS",
    "AugmentationConfig",
    "BetaConfig",
    "ConfigError",
    "DaggerConfig",
    "DataConfig",
    "EnvConfig",
    "ExpertConfig",
    "ExplorationConfig",
    "GateConfig",
    "Group",
    "ImproveConfig",
    "KeysConfig",
    "NoiseConfig",
    "OptimizerConfig",
    "PPOConfig",
    "PersonConfig",
    "ProtocolConfig",
    "SeedsConfig",
    "SelfImitationConfig",
    "TrainConfig",
    "VideoConfig",
    "choice",
    "flag",
    "improve_config",
    "improve_settings",
    "number",
    "validate_command",
    "validate_group",
    "whole_number",
    "workers_setting",
]

COLORS = ("rgb", "gray")  # env.color
BALANCE_MODES = ("none", "class_weights", "sampler")  # data.balance
CHECKPOINT_KEEPS = ("best", "last", "driving")  # train.checkpoint
ROUND_FINALS = {"best": "the round scored highest on protocol", "last": ""}  # dagger.final, improve.final
STOP_STEPS = 30  # a forced stop's steps when a noise config names none: the car stops and stands
AUGMENTATIONS = {"materialise": ("mirror",), "random": ("colour", "shift", "noise")}  # augmentation.*
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._+-]*")  # a protocol name: a file name under eval/
_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")  # train.device


class ConfigError(ValueError):
    """A config value that cannot work: one sentence naming the key, its value and what to give."""


# ---------------------------------------------------------------------------------------- the checks


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def whole_number(key: str, value, minimum: int | None = 1, maximum: int | None = None, *, requirement=None) -> int:
    """``value`` (the setting ``key``) as an int: an integer that is not a bool, from ``minimum`` to ``maximum``.

    Otherwise :class:`ConfigError`: ``<key>=<value> must be <requirement>`` (by default
    ``a whole number >= <minimum>``, or ``from <minimum> to <maximum>``).
    """
    if _is_int(value) and (minimum is None or value >= minimum) and (maximum is None or value <= maximum):
        return int(value)
    if requirement is None:
        requirement = "a whole number"
        if minimum is not None and maximum is not None:
            requirement += f" from {minimum} to {maximum}"
        elif minimum is not None:
            requirement += f" >= {minimum}"
        elif maximum is not None:
            requirement += f" <= {maximum}"
    raise ConfigError(f"{key}={value} must be {requirement}")


def change_share(key: str, value) -> float:
    """A fine-tuning's share of its change to keep (``train.interpolate``, ``improve.interpolate``): in (0, 1]."""
    return number(
        key, value, above=0, maximum=1, requirement="a number in (0, 1] (1: the fine-tuned weights as they are)"
    )


def number(
    key: str,
    value,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    above: float | None = None,
    below: float | None = None,
    requirement=None,
) -> float:
    """``value`` as a float: a finite real number (not a bool) ``>= minimum``, ``<= maximum``, ``> above``, ``< below``.

    Otherwise :class:`ConfigError`: ``<key>=<value> must be <requirement>`` (by default the
    bounds in words: ``a number > 0``, ``a number in [0, 1)``, ...).
    """
    ok = _is_real(value) and math.isfinite(value)
    ok = ok and (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
    ok = ok and (above is None or value > above) and (below is None or value < below)
    if ok:
        return float(value)
    if requirement is None:
        low = f"[{minimum:g}" if minimum is not None else f"({above:g}" if above is not None else None
        high = f"{maximum:g}]" if maximum is not None else f"{below:g})" if below is not None else None
        if low and high:
            requirement = f"a number in {low}, {high}"
        elif low:
            requirement = f"a number >= {minimum:g}" if minimum is not None else f"a number > {above:g}"
        elif high:
            requirement = f"a number <= {maximum:g}" if maximum is not None else f"a number < {below:g}"
        else:
            requirement = "a finite number"
    raise ConfigError(f"{key}={value} must be {requirement}")


def choice(key: str, value, choices: Sequence[str] | Mapping[str, str], *, note: str = "") -> str:
    """``value`` if it is one of ``choices`` (a mapping: each choice with what it means, in the message).

    Otherwise :class:`ConfigError`: ``<key>=<value!r> is not one of <choices><note>``.
    """
    if isinstance(value, str) and value in choices:
        return value
    if isinstance(choices, Mapping):
        named = ", ".join(f"{name} ({meaning})" if meaning else name for name, meaning in choices.items())
    else:
        named = ", ".join(choices)
    raise ConfigError(f"{key}={value!r} is not one of {named}{note}")


def flag(key: str, value) -> bool:
    """``value`` if it is ``true`` or ``false``; otherwise :class:`ConfigError`."""
    if isinstance(value, bool):
        return value
    raise ConfigError(f"{key}={value!r} must be true or false")


def text(key: str, value, *, optional: bool = False, what: str = "a name") -> str | None:
    """``value`` as a non-empty string (or ``None`` where ``optional``); otherwise :class:`ConfigError`."""
    if value is None and optional:
        return None
    if isinstance(value, str) and value:
        return value
    raise ConfigError(f"{key}={value!r} must be {what}{' or null' if optional else ''}")


def workers_setting(value, key: str = "workers") -> int | str:
    """``workers``: ``auto`` (the cores available) or a whole number >= 1; otherwise :class:`ConfigError`."""
    if value == "auto":
        return "auto"
    return whole_number(key, value, 1, requirement="auto (the cores available) or a whole number >= 1")


def _plain(mapping, key: str) -> dict:
    """``mapping`` (a DictConfig, resolved, or a mapping) as a plain dict; a group that is not one is an error."""
    if isinstance(mapping, DictConfig):
        mapping = OmegaConf.to_container(mapping, resolve=True)
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{key}={mapping!r} must be a config group (key: value, ...)")
    return dict(mapping)


def _list(key: str, value, *, optional: bool = False) -> list | None:
    if value is None and optional:
        return None
    if isinstance(value, ListConfig):
        value = OmegaConf.to_container(value, resolve=True)
    if isinstance(value, list | tuple):
        return list(value)
    raise ConfigError(f"{key}={value!r} must be a list{' or null' if optional else ''}")


# ---------------------------------------------------------------------------------------- the groups


@dataclass(frozen=True)
class Group:
    """A config group's checked values. ``key`` is where the group sits (``env``, ``train.selection``), for messages.

    Subclasses name their group (``GROUP``) and check their fields in ``__post_init__``;
    with ``STRICT`` an unknown key is an error, else it is left to Hydra's own composition
    (which refuses a key a group does not have) and ignored here.
    """

    GROUP: ClassVar[str] = ""
    STRICT: ClassVar[bool] = False
    _: KW_ONLY
    key: str = field(default="", repr=False, compare=False)

    @classmethod
    def from_mapping(cls, mapping, key: str | None = None):
        """The checked group of ``mapping`` (a DictConfig or a plain mapping; ``None``: all defaults)."""
        key = key or cls.GROUP
        values = {} if mapping is None else _plain(mapping, key)
        names = [f.name for f in fields(cls) if f.name != "key"]
        unknown = sorted(set(values) - set(names))
        if unknown and cls.STRICT:
            raise ConfigError(f"unknown {key} option(s) {unknown}; known options are {sorted(names)}")
        required = [f.name for f in fields(cls) if f.name != "key" and _required(f)]
        missing = [name for name in required if name not in values]
        if missing:
            raise ConfigError(f"{key} has no {', '.join(missing)}; give {key}.{missing[0]}=<value>")
        return cls(**{name: values[name] for name in names if name in values}, key=key)

    def __post_init__(self) -> None:
        if not self.key:
            object.__setattr__(self, "key", self.GROUP)
        self.check()

    def check(self) -> None:
        """Check (and convert) the fields; raise :class:`ConfigError` on the first bad one."""

    def at(self, name: str) -> str:
        """The dotted key of field ``name``: ``env.frame_stack``."""
        return f"{self.key}.{name}" if self.key else name

    def set(self, name: str, value) -> None:
        """Replace field ``name`` with its checked (converted) value."""
        object.__setattr__(self, name, value)

    def values(self) -> dict:
        """The checked fields as a plain dict."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "key"}


def _required(f) -> bool:
    return f.default is MISSING and f.default_factory is MISSING


ENV_IDS = ("CarRacing-v3",)  # the envs carbc drives; nothing else reaches gym.make


@dataclass(frozen=True)
class EnvConfig(Group):
    """``env`` (``conf/env/``): the game and the observation pipeline."""

    GROUP = "env"
    id: str
    color: str
    mask_score: bool
    frame_stack: int
    mask_older_dashboards: bool = False  # absent in runs from before the option
    max_steps: int | None = None  # absent in runs from before the option

    def check(self) -> None:
        # gym.make("module:Env") imports `module` first: an id read back from a shared run
        # directory could otherwise run a file lying beside it
        if self.id not in ENV_IDS:
            raise ConfigError(
                f"{self.at('id')}={self.id!r} is refused: carbc drives {', '.join(ENV_IDS)} only (gymnasium would "
                f"import the module named before a colon); give {self.at('id')}=CarRacing-v3"
            )
        choice(self.at("color"), self.color, COLORS, note=f"; pick {self.at('color')}=rgb or {self.at('color')}=gray")
        flag(self.at("mask_score"), self.mask_score)
        whole_number(self.at("frame_stack"), self.frame_stack, 1, requirement=">= 1 (1 = no stacking)")
        flag(self.at("mask_older_dashboards"), self.mask_older_dashboards)
        if self.max_steps is not None:
            requirement = ">= 1 (steps before an episode is truncated)"
            whole_number(self.at("max_steps"), self.max_steps, 1, requirement=requirement)


@dataclass(frozen=True)
class ExpertConfig(Group):
    """``expert`` (``conf/expert/``): the scripted expert's knobs; units are the simulator's (m, m/s, s).

    The defaults are ``conf/expert/default.yaml``'s (tests/test_configs.py holds them equal)
    and, for the stochastic knobs, off; a missing key takes its default, so an expert
    config read back from an older store's manifest still builds. Counts stay ints, every
    other value becomes a float.
    """

    GROUP = "expert"
    STRICT = True
    lookahead_min: float = 6.0  # pure-pursuit look-ahead at standstill
    lookahead_gain: float = 0.18  # extra look-ahead per unit of speed (s)
    lookahead_max: float = 22.0
    steer_gain: float = 1.0  # action per radian of wheel angle requested
    steer_rate: float = 0.25  # max change of the steering action per step
    max_speed: float = 110.0  # target speed on straights
    lateral_accel: float = 250.0  # allowed v^2 * curvature in curves
    brake_decel: float = 90.0  # deceleration assumed when planning braking (m/s^2)
    horizon: float = 70.0  # how far ahead the speed planner looks (m)
    speed_band: float = 3.0  # no gas / no brake within this band around the target
    gas: float = 1.0  # gas when below target
    brake: float = 0.8  # brake when well above target (>= 0.9 locks the wheels)
    steer_gas_cut: float = 0.15  # no gas while |steer| exceeds this ...
    steer_gas_cut_speed: float = 20.0  # ... above this speed (it must be able to start)
    slip_gas_cut: float = 4.0  # no gas while the slip angle exceeds this (degrees)
    yaw_damping: float = 0.05  # wheel angle (rad) per rad/s of yaw rate beyond the path's
    gas_grip_fraction: float = 0.6  # no gas while lateral acceleration exceeds this share of lateral_accel
    line_margin: float = 2.5  # racing line keeps this far from the road edge (m)
    line_iterations: int = 300  # smoothing passes of the racing line (0 = centre line)
    lane_offset: float = 0.0  # > 0: two styles, the line shifted this far left or right (m)
    style_steps: int = 0  # steps between style choices (0 = one style per episode)
    steer_noise: float = 0.0  # standard deviation of Gaussian noise on the steering action
    style_seed: int = 0  # seeds the style choices and noise (with the track)
    style: int = -1  # -1: styles drawn at random; 0 / 1: always the left / right line
    person: Any = None  # a simulated person's hands and eyes on top (PersonConfig; None: the scripted expert)

    POSITIVE: ClassVar[tuple[str, ...]] = ("steer_rate", "max_speed", "lateral_accel", "brake_decel", "horizon")
    FRACTIONS: ClassVar[tuple[str, ...]] = ("gas", "brake", "gas_grip_fraction")
    WHOLE: ClassVar[dict[str, int | None]] = {"line_iterations": 0, "style_steps": 0, "style_seed": None}

    @property
    def stochastic(self) -> bool:
        return self.lane_offset > 0 or self.steer_noise > 0

    def check(self) -> None:
        for f in fields(self):
            name, value = f.name, getattr(self, f.name)
            if name == "key":
                continue
            if name == "person":
                value = None if value is None else PersonConfig.from_mapping(value, self.at(name)).values()
            elif name == "style":
                if not (_is_int(value) and value in (-1, 0, 1)):
                    raise ConfigError(f"{self.at(name)}={value} must be -1 (random), 0 (left line) or 1 (right line)")
                value = int(value)
            elif name in self.WHOLE:
                value = whole_number(self.at(name), value, self.WHOLE[name])
            elif name in self.POSITIVE:
                value = number(self.at(name), value, above=0)
            elif name in self.FRACTIONS:
                value = number(self.at(name), value, minimum=0, maximum=1)
            elif name in ("lane_offset", "steer_noise"):
                value = number(self.at(name), value, minimum=0)
            else:
                value = number(self.at(name), value)
            self.set(name, value)


@dataclass(frozen=True)
class PersonConfig(Group):
    """``expert.person`` (``conf/expert/person*.yaml``): how a simulated person at the keyboard differs from the expert.

    The person judges the scene as the scripted expert does (at the expert config's own
    speed target and grip), and drives it through a person's limits: it sees late, it has
    three keys, a key stays pressed (or released) a while, and now and then it looks away.
    A missing key takes the default below: a quick, attentive person.
    """

    GROUP = "person"
    STRICT = True
    reaction_delay: int = 0  # steps between the scene and the keys it calls for
    min_hold: int = 1  # a key, once pressed or released, stays so at least this many steps
    lapse_every: float = 0  # a lapse of attention starts on average this many steps apart (0: never)
    lapse_steps: int = 20  # a lapse's steps: the keys stay as they were, whatever the road does
    steer_key: float = 1.0  # LEFT / RIGHT steer -steer_key / +steer_key
    gas_key: float = 0.5  # UP
    brake_key: float = 0.8  # DOWN
    seed: int = 0  # the person's own random stream (lapses), with the track

    def check(self) -> None:
        self.set("reaction_delay", whole_number(self.at("reaction_delay"), self.reaction_delay, 0))
        self.set("min_hold", whole_number(self.at("min_hold"), self.min_hold, 1))
        every = self.lapse_every
        if not (_is_real(every) and (every == 0 or every >= 1) and math.isfinite(every)):
            raise ConfigError(f"{self.at('lapse_every')}={every}: give the mean steps between lapses (>= 1; 0: none)")
        self.set("lapse_every", float(every))
        self.set("lapse_steps", whole_number(self.at("lapse_steps"), self.lapse_steps, 1))
        for name in ("steer_key", "gas_key", "brake_key"):
            self.set(name, number(self.at(name), getattr(self, name), above=0, maximum=1))
        self.set("seed", whole_number(self.at("seed"), self.seed, 0))


@dataclass(frozen=True)
class GateConfig(Group):
    """``gate`` (``conf/gate/``): HG-DAgger's corridor, when the expert takes over and when it hands back.

    The defaults are ``conf/gate/default.yaml``'s (tests/test_configs.py holds them equal).
    """

    GROUP = "gate"
    STRICT = True
    enter: float = 3.0  # take over beyond this distance from the racing line (m)
    leave: float = 1.0  # hand back within this distance (m) ...
    heading: float = 0.6  # ... and within half this heading error; beyond it, take over (rad)
    min_steps: int = 10  # steps a takeover lasts at least

    def check(self) -> None:
        enter = number(self.at("enter"), self.enter, above=0)
        leave = number(self.at("leave"), self.leave, above=0)
        if leave > enter:
            raise ConfigError(
                f"{self.at('leave')}={leave:g} must lie in (0, {self.at('enter')}={enter:g}]: the car is handed "
                "back nearer the line than where it is taken over"
            )
        self.set("enter", enter)
        self.set("leave", leave)
        self.set("heading", number(self.at("heading"), self.heading, above=0))
        self.set("min_steps", whole_number(self.at("min_steps"), self.min_steps, 1))


@dataclass(frozen=True)
class NoiseConfig(Group):
    """``data.noise`` / collect's ``noise``: the recording noise on the executed action (a missing key: none)."""

    GROUP = "noise"
    steer: float = 0.0  # DART: the steering noise's standard deviation
    correlation: float = 0.0  # of successive steering noise values
    stop_every: float = 0  # forced stops, on average this many steps apart (0: none)
    stop_steps: int = STOP_STEPS  # each stop's steps of braking
    stop_min_steer: float = 0.0  # a stop starts only where the steering is at least this
    pedal_delay: int = 0  # the executed pedals are this many steps late

    def check(self) -> None:
        self.set("steer", number(self.at("steer"), self.steer, minimum=0))
        self.set("correlation", number(self.at("correlation"), self.correlation, minimum=0, below=1))
        every = self.stop_every
        if not (_is_real(every) and (every == 0 or every >= 1) and math.isfinite(every)):
            raise ConfigError(
                f"{self.at('stop_every')}={every}: give the mean steps between forced stops (>= 1; 0 for none)"
            )
        requirement = f"a whole number >= 1 (each forced stop's length in steps; {self.at('stop_every')}=0: no stops)"
        whole_number(self.at("stop_steps"), self.stop_steps, 1, requirement=requirement)
        requirement = "a number in [0, 1): the steering a stop needs to start (0: anywhere)"
        number(self.at("stop_min_steer"), self.stop_min_steer, minimum=0, below=1, requirement=requirement)
        requirement = "a whole number of steps >= 0: the pedals' lag (0: on time)"
        whole_number(self.at("pedal_delay"), self.pedal_delay, 0, requirement=requirement)


@dataclass(frozen=True)
class KeysConfig(Group):
    """``data.keys``: the labels a person's keyboard runs train on (:mod:`carbc.learning.keys`).

    A missing key leaves the labels as recorded.
    """

    GROUP = "keys"
    STRICT = True
    lag: Any = 0  # frame t trains on the keys of t + lag; auto: estimated from the runs
    smooth: int = 1  # the keys' mean over this many steps around each frame (1: the keys themselves)
    drift: int = 0  # zero weight for this many steps before each time the car leaves the road (0: none)

    def check(self) -> None:
        if self.lag != "auto":
            requirement = "a whole number of steps >= 0, or auto (estimated from the runs)"
            whole_number(self.at("lag"), self.lag, 0, 100, requirement=requirement)
        whole_number(self.at("smooth"), self.smooth, 1, 101, requirement="a whole number of steps from 1 (none) to 101")
        whole_number(self.at("drift"), self.drift, 0, requirement="a whole number of steps >= 0 (0: none)")


@dataclass(frozen=True)
class DataConfig(Group):
    """``data`` (``conf/data/``): the demonstrations a run trains on, and its validation split.

    ``data.val_episodes`` is checked as a whole number here; its range depends on the
    stores' episodes and is checked where they are split.
    """

    GROUP = "data"
    store: str | None
    episodes: int
    first_seed: int
    max_steps: int
    name: str
    noise: Any
    extra_stores: list
    val_episodes: int
    val_from: str
    val_tail: float
    balance: str
    image_cache: bool
    keys: Any = None  # a person's keys as labels (KeysConfig); absent in runs from before the option
    extra_weight: float = 1.0  # each frame of the extra stores weighs this much in the loss; absent in older runs
    own_stores: list = field(default_factory=list)  # the policy's own driving (make improve); absent in older runs
    own_weight: Any = 1.0  # each frame of the own stores weighs this much in the loss (a list: one per own store)

    def check(self) -> None:
        text(self.at("store"), self.store, optional=True, what="a store's path")
        requirement = "a number > 0 (1: the extra stores' frames weigh as much as the store's)"
        self.set("extra_weight", number(self.at("extra_weight"), self.extra_weight, above=0, requirement=requirement))
        self.set("own_weight", self._own_weights())
        self.set("keys", KeysConfig.from_mapping(self.keys or {}, self.at("keys")))
        whole_number(self.at("episodes"), self.episodes, 1)
        whole_number(self.at("first_seed"), self.first_seed, 0)
        whole_number(self.at("max_steps"), self.max_steps, 1)
        text(self.at("name"), self.name, what="a store name")
        self.set("noise", NoiseConfig.from_mapping(self.noise or {}, self.at("noise")))
        for name in ("extra_stores", "own_stores"):
            for i, store in enumerate(_list(self.at(name), getattr(self, name))):
                text(f"{self.at(name)}[{i}]", store, what="a store's path")
        whole_number(self.at("val_episodes"), self.val_episodes, None)
        choice(self.at("val_from"), self.val_from, {"all": "every store", "store": "data.store only"})
        requirement = "between 0 and 1 (a fraction of each run)"
        number(self.at("val_tail"), self.val_tail, above=0, below=1, requirement=requirement)
        choice(self.at("balance"), self.balance, BALANCE_MODES)
        flag(self.at("image_cache"), self.image_cache)

    def _own_weights(self) -> float | list[float]:
        """``own_weight``: one number > 0 for every own store, or a list of them, one per own store."""
        requirement = "a number > 0 (1: the own stores' frames weigh as much as the demonstrations')"
        if not isinstance(self.own_weight, list | tuple | ListConfig):
            return number(self.at("own_weight"), self.own_weight, above=0, requirement=requirement)
        weights = _list(self.at("own_weight"), self.own_weight)
        stores = len(_list(self.at("own_stores"), self.own_stores))
        if len(weights) != stores:
            raise ConfigError(
                f"{self.at('own_weight')}={weights} must hold one weight per own store ({self.at('own_stores')} "
                f"names {stores}), or be one number for all"
            )
        return [
            number(f"{self.at('own_weight')}[{i}]", w, above=0, requirement=requirement) for i, w in enumerate(weights)
        ]


@dataclass(frozen=True)
class ProtocolConfig(Group):
    """A protocol (``conf/protocol/``; ``train.selection``): named seeds, and steps per episode.

    The seeds are ``seeds``, or ``first_seed + i`` for ``i < count`` when ``seeds`` is null.
    """

    GROUP = "protocol"
    name: str
    max_steps: int
    seeds: list | None = None
    first_seed: int | None = None
    count: int | None = None
    also_at: list | None = None  # shorter step counts scored from the same episodes (their first k steps)

    def check(self) -> None:
        name = self.name
        if not (isinstance(name, str) and _NAME.fullmatch(name)):
            raise ConfigError(
                f"{self.at('name')}={name!r} must be a plain name (letters, digits, . _ + -): it names eval/<name>.json"
            )
        whole_number(self.at("max_steps"), self.max_steps, 1)
        if self.seeds is None:
            whole_number(self.at("first_seed"), self.first_seed, 0)
            whole_number(self.at("count"), self.count, 1)
        else:
            seeds = _list(self.at("seeds"), self.seeds)
            for i, seed in enumerate(seeds):
                whole_number(f"{self.at('seeds')}[{i}]", seed, 0)
            if not seeds:
                raise ConfigError(f"{self.at('seeds')}=[] names no episode; give seeds or first_seed and count")
            self.set("seeds", seeds)
        also = _list(self.at("also_at"), self.also_at, optional=True) or []
        for i, steps in enumerate(also):
            requirement = f"a whole number of steps from 1 to {self.at('max_steps')}-1"
            whole_number(f"{self.at('also_at')}[{i}]", steps, 1, self.max_steps - 1, requirement=requirement)
        self.set("also_at", also)

    def seed_list(self) -> list[int]:
        """The protocol's seeds, in order."""
        if self.seeds is not None:
            return [int(s) for s in self.seeds]
        return [int(self.first_seed) + i for i in range(int(self.count))]


@dataclass(frozen=True)
class OptimizerConfig(Group):
    """``optimizer`` (``conf/optimizer/``): a ``torch.optim`` class, ``_partial_``; its learning rate and decay."""

    GROUP = "optimizer"
    lr: float | None = None
    weight_decay: float | None = None
    momentum: float | None = None

    def check(self) -> None:
        if self.lr is not None:
            number(self.at("lr"), self.lr, above=0, requirement=f"a number > 0 (e.g. {self.at('lr')}=1e-3)")
        for name in ("weight_decay", "momentum"):
            if getattr(self, name) is not None:
                number(self.at(name), getattr(self, name), minimum=0)


@dataclass(frozen=True)
class AugmentationConfig(Group):
    """``augmentation`` (``conf/augmentation/``): copies added to the training rows, and transforms drawn per sample."""

    GROUP = "augmentation"
    materialise: list
    random: list
    options: Any = None

    def check(self) -> None:
        for kind in ("materialise", "random"):
            known = AUGMENTATIONS[kind]
            names = _list(self.at(kind), getattr(self, kind))
            unknown = [name for name in names if name not in known]
            if unknown:
                raise ConfigError(f"{self.at(kind)}={names} names {unknown}; known: {', '.join(known)}")
        if self.options is not None:
            _plain(self.options, self.at("options"))


@dataclass(frozen=True)
class TrainConfig(Group):
    """``train`` (``conf/train/``): the optimisation loop, what ``checkpoint.pt`` keeps, and where it trains."""

    GROUP = "train"
    steps: int
    batch_size: int
    sequence_length: int
    eval_every: int
    log_every: int
    threads: int
    checkpoint: str
    history_dropout: float
    keyframe_weight: float
    ema_decay: float
    device: str
    deterministic: bool
    init_from: str | None
    frame_from: str | None
    scheduler: Any
    selection: Any = None  # needed by checkpoint=driving alone
    interpolate: float = 1.0  # with init_from: the share of the fine-tuning's change checkpoint.pt keeps

    COUNTS: ClassVar[tuple[str, ...]] = ("steps", "batch_size", "eval_every", "log_every", "threads", "sequence_length")

    def check(self) -> None:
        for name in self.COUNTS:
            whole_number(self.at(name), getattr(self, name), 1)
        keep = choice(self.at("checkpoint"), self.checkpoint, CHECKPOINT_KEEPS)
        if keep == "driving":
            if self.selection is None:
                raise ConfigError(
                    f"{self.at('checkpoint')}=driving needs {self.at('selection')} (name, first_seed, count, max_steps)"
                )
            self.set("selection", ProtocolConfig.from_mapping(self.selection, self.at("selection")))
        requirement = "a probability in [0, 1) (0 turns it off)"
        self.set(
            "history_dropout",
            number(self.at("history_dropout"), self.history_dropout, minimum=0, below=1, requirement=requirement),
        )
        requirement = "a number >= 0 (0: every frame weighs the same)"
        number(self.at("keyframe_weight"), self.keyframe_weight, minimum=0, requirement=requirement)
        requirement = "a number in [0, 1) (e.g. 0.999; 0 turns the average off)"
        self.set("ema_decay", number(self.at("ema_decay"), self.ema_decay, minimum=0, below=1, requirement=requirement))
        device = str(self.device)
        if not _DEVICE.fullmatch(device):
            raise ConfigError(f"{self.at('device')}={device} is not one of auto, cpu, cuda (or cuda:<index>)")
        flag(self.at("deterministic"), self.deterministic)
        text(self.at("init_from"), self.init_from, optional=True, what="a run directory or checkpoint.pt")
        self.set("interpolate", change_share(self.at("interpolate"), self.interpolate))
        if self.interpolate < 1 and not self.init_from:
            raise ConfigError(
                f"{self.at('interpolate')}={self.interpolate} needs {self.at('init_from')}: the weights to move from"
            )
        text(self.at("frame_from"), self.frame_from, optional=True, what="a run directory or checkpoint.pt")
        if self.scheduler is not None:
            _plain(self.scheduler, self.at("scheduler"))


@dataclass(frozen=True)
class BetaConfig(Group):
    """``dagger.beta``: the probability that the expert drives a step, per round i = 1..R.

    ``constant`` (start), ``linear`` (start -> end) or ``exponential`` (start * decay^(i-1));
    every value in [0, 1], so every round's β is a probability.
    """

    GROUP = "dagger.beta"
    KINDS: ClassVar[tuple[str, ...]] = ("constant", "linear", "exponential")
    kind: str
    start: float
    end: float | None = None
    decay: float | None = None

    def check(self) -> None:
        kind = choice(self.at("kind"), self.kind, self.KINDS)
        self.set("start", number(self.at("start"), self.start, minimum=0, maximum=1))
        needed = {"linear": "end", "exponential": "decay"}.get(kind)
        for name in ("end", "decay"):
            value = getattr(self, name)
            if value is None and name == needed:
                raise ConfigError(f"{self.at('kind')}={kind} needs {self.at(name)}=<a number in [0, 1]>")
            if value is not None:
                self.set(name, number(self.at(name), value, minimum=0, maximum=1))

    def betas(self, rounds: int) -> list[float]:
        """β for rounds 1..``rounds``."""
        if self.kind == "constant":
            return [self.start] * rounds
        if self.kind == "linear":
            return [
                self.start + (self.end - self.start) * (i / (rounds - 1) if rounds > 1 else 0.0) for i in range(rounds)
            ]
        return [self.start * self.decay**i for i in range(rounds)]


class RoundSeeds:
    """A rounds group (``dagger``, ``improve=self_imitation``) whose rounds each drive ``episodes`` new seeds."""

    def rollout_seeds(self, round_index: int) -> list[int]:
        """The seeds of round ``round_index``'s (1..R) episodes: ``first_seed + (i - 1) * episodes + k``."""
        return [self.first_seed + (round_index - 1) * self.episodes + k for k in range(self.episodes)]


@dataclass(frozen=True)
class DaggerConfig(RoundSeeds, Group):
    """``dagger`` (``conf/dagger/``): DAgger's rounds (``python -m carbc.dagger``)."""

    GROUP = "dagger"
    LABELS: ClassVar[dict[str, str]] = {"expert": "DAgger", "takeover": "HG-DAgger"}
    labels: str
    rounds: int
    episodes: int
    max_steps: int
    first_seed: int
    beta: Any
    fine_tune: bool
    steps_per_round: int
    start_from: str | None
    final: str

    def check(self) -> None:
        choice(self.at("labels"), self.labels, self.LABELS)
        whole_number(self.at("rounds"), self.rounds, 0)
        whole_number(self.at("episodes"), self.episodes, 1)
        whole_number(self.at("max_steps"), self.max_steps, 1)
        whole_number(self.at("first_seed"), self.first_seed, 0)
        self.set("beta", BetaConfig.from_mapping(self.beta, self.at("beta")))
        flag(self.at("fine_tune"), self.fine_tune)
        whole_number(self.at("steps_per_round"), self.steps_per_round, 1)
        text(self.at("start_from"), self.start_from, optional=True, what="a finished training run")
        choice(self.at("final"), self.final, ROUND_FINALS)


@dataclass(frozen=True)
class ExplorationConfig(Group):
    """``improve.noise``: the exploration noise on the policy's executed actions (self-imitation)."""

    GROUP = "improve.noise"
    STRICT = True
    steer: float  # the steering noise's standard deviation
    pedal: float  # the speed noise's: + more gas and less brake, - the other way
    correlation: float  # of successive values (AR(1)): slow drifts, not jitter
    press_on: bool = False  # the speed noise's magnitude only: more gas, less brake
    pulse: int | None = None  # the noise in pulses of this many steps (None: all the way) ...
    pause: int = 0  # ... each after this many noise-free steps

    def check(self) -> None:
        if self.pulse is not None:
            whole_number(self.at("pulse"), self.pulse, 1)
        whole_number(self.at("pause"), self.pause, 0)
        self.set("steer", number(self.at("steer"), self.steer, minimum=0, maximum=2))
        self.set("pedal", number(self.at("pedal"), self.pedal, minimum=0, maximum=1))
        self.set("correlation", number(self.at("correlation"), self.correlation, minimum=0, below=1))
        flag(self.at("press_on"), self.press_on)


@dataclass(frozen=True)
class BranchConfig(Group):
    """``improve.branch``: exploring drives that branch off the noise-free one shortly before it stalls."""

    GROUP = "improve.branch"
    STRICT = True
    lead: int  # the noise starts this many steps before a stall
    length: int  # a branch drives this many steps from its branching point
    stalls: int  # a track's first stalls branched off, at most
    slow: float  # a window stalls below this share of the drive's mean window's tiles

    def check(self) -> None:
        whole_number(self.at("lead"), self.lead, 0)
        whole_number(self.at("length"), self.length, 1)
        whole_number(self.at("stalls"), self.stalls, 1)
        self.set("slow", number(self.at("slow"), self.slow, above=0, maximum=1))


@dataclass(frozen=True)
class AnchorConfig(Group):
    """``improve.anchor``: the noise-free drives' steady stretches, trained on as driven beside the kept ones."""

    GROUP = "improve.anchor"
    STRICT = True
    weight: float  # each of their frames' weight in the loss
    slow: float  # a window below this share of the drive's mean window's tiles is not steady
    lead: int  # ... nor are the this many windows before it

    def check(self) -> None:
        self.set("weight", number(self.at("weight"), self.weight, above=0))
        self.set("slow", number(self.at("slow"), self.slow, minimum=0, maximum=1))
        whole_number(self.at("lead"), self.lead, 0)


@dataclass(frozen=True)
class ImproveConfig(Group):
    """``improve`` (``conf/improve/``): how ``python -m carbc.improve`` improves a run, what every method shares.

    ``method`` picks the method's own group class (:data:`IMPROVE_METHODS`), which checks the rest.
    """

    GROUP = "improve"
    STRICT = True
    method: str
    rounds: int  # rounds, each ending in a score on the protocol
    first_seed: int  # the method's own episodes (conf/seeds.yaml: seeds.improve)
    final: str
    budget_steps: int  # env steps at most, all rounds together

    def check(self) -> None:
        choice(self.at("method"), self.method, tuple(IMPROVE_METHODS))
        whole_number(self.at("rounds"), self.rounds, 1)
        whole_number(self.at("first_seed"), self.first_seed, 0)
        choice(self.at("final"), self.final, ROUND_FINALS)
        whole_number(self.at("budget_steps"), self.budget_steps, 1)


@dataclass(frozen=True)
class SelfImitationConfig(RoundSeeds, ImproveConfig):
    """``improve=self_imitation``: reward-filtered self-imitation (expert iteration)."""

    episodes: int
    tries: int
    max_steps: int
    noise: Any
    segment: int
    margin: float
    horizon: int
    segment_weight: float
    steps_per_round: int
    lr: float | None
    interpolate: float = 1.0
    branch: Any = None
    anchor: Any = None

    def check(self) -> None:
        super().check()
        whole_number(self.at("horizon"), self.horizon, 0)
        if self.branch is not None:
            self.set("branch", BranchConfig.from_mapping(self.branch, self.at("branch")))
        if self.anchor is not None:
            self.set("anchor", AnchorConfig.from_mapping(self.anchor, self.at("anchor")))
        self.set("interpolate", change_share(self.at("interpolate"), self.interpolate))
        self.set("segment_weight", number(self.at("segment_weight"), self.segment_weight, above=0))
        whole_number(self.at("episodes"), self.episodes, 1)
        whole_number(self.at("tries"), self.tries, 1)
        whole_number(self.at("max_steps"), self.max_steps, 2)
        self.set("noise", ExplorationConfig.from_mapping(self.noise, self.at("noise")))
        requirement = f"a whole number of steps from 2 to {self.at('max_steps')}"
        whole_number(self.at("segment"), self.segment, 2, self.max_steps, requirement=requirement)
        self.set("margin", number(self.at("margin"), self.margin, minimum=0, below=1))
        whole_number(self.at("steps_per_round"), self.steps_per_round, 1)
        if self.lr is not None:
            self.set("lr", number(self.at("lr"), self.lr, above=0))


@dataclass(frozen=True)
class PPOConfig(ImproveConfig):
    """``improve=ppo``: online fine-tuning (TorchRL's collectors, ``ClipPPOLoss``, ``GAE``) with a cloning term."""

    COLLECTORS: ClassVar[dict[str, str]] = {
        "multi_sync": "TorchRL's MultiSyncCollector",
        "ray": "TorchRL's RayCollector",
    }
    collector: str
    envs_per_worker: int
    frames_per_round: int
    frames_per_batch: int
    epochs: int
    minibatch: int
    lr: float
    clip_epsilon: float
    gamma: float
    lmbda: float
    entropy_coeff: float
    critic_coeff: float
    init_std: float
    critic_warmup: int
    bc_coeff: float
    bc_decay: float
    reward_scale: float
    max_grad_norm: float

    def check(self) -> None:
        super().check()
        choice(self.at("collector"), self.collector, self.COLLECTORS)
        whole_number(self.at("envs_per_worker"), self.envs_per_worker, 1)
        batch = whole_number(self.at("frames_per_batch"), self.frames_per_batch, 2)
        requirement = f"a whole number of frames, a multiple of {self.at('frames_per_batch')}={batch}"
        rounds = whole_number(self.at("frames_per_round"), self.frames_per_round, batch, requirement=requirement)
        if rounds % batch:
            raise ConfigError(f"{self.at('frames_per_round')}={rounds} must be {requirement}")
        whole_number(self.at("epochs"), self.epochs, 1)
        whole_number(self.at("minibatch"), self.minibatch, 1, batch, requirement=f"a whole number from 1 to {batch}")
        self.set("lr", number(self.at("lr"), self.lr, above=0))
        self.set("clip_epsilon", number(self.at("clip_epsilon"), self.clip_epsilon, above=0, below=1))
        self.set("gamma", number(self.at("gamma"), self.gamma, minimum=0, maximum=1))
        self.set("lmbda", number(self.at("lmbda"), self.lmbda, minimum=0, maximum=1))
        for name in ("entropy_coeff", "critic_coeff", "bc_coeff"):
            self.set(name, number(self.at(name), getattr(self, name), minimum=0))
        self.set("init_std", number(self.at("init_std"), self.init_std, above=0))
        whole_number(self.at("critic_warmup"), self.critic_warmup, 0)
        self.set("bc_decay", number(self.at("bc_decay"), self.bc_decay, minimum=0, maximum=1))
        self.set("reward_scale", number(self.at("reward_scale"), self.reward_scale, above=0))
        self.set("max_grad_norm", number(self.at("max_grad_norm"), self.max_grad_norm, above=0))


IMPROVE_METHODS = {"self_imitation": SelfImitationConfig, "ppo": PPOConfig}  # improve.method


def improve_config(mapping, key: str = "improve") -> ImproveConfig:
    """The ``improve`` group checked by its method's class (:data:`IMPROVE_METHODS`)."""
    method = _plain(mapping, key).get("method")
    choice(f"{key}.method", method, tuple(IMPROVE_METHODS))
    return IMPROVE_METHODS[method].from_mapping(mapping, key)


def improve_settings(mapping) -> dict:
    """The ``improve`` group as checked plain values, each setting it lacks at its default.

    Two runs' settings compare by these: a run recorded before a setting existed had that
    setting's default (every setting is added with the default that keeps the old behaviour).
    """

    def plain(group: Group) -> dict:
        return {k: plain(v) if isinstance(v, Group) else v for k, v in group.values().items()}

    return plain(improve_config(mapping))


@dataclass(frozen=True)
class VideoConfig(Group):
    """``video`` (evaluate.yaml): the episodes re-driven into videos, and how they look."""

    GROUP = "video"
    FORMATS: ClassVar[tuple[str, ...]] = ("mp4", "gif")
    episodes: list
    format: str
    fps: int
    scale: int
    expert_overlay: bool

    def check(self) -> None:
        for i, episode in enumerate(_list(self.at("episodes"), self.episodes)):
            seed = _is_int(episode) or (isinstance(episode, str) and episode.lstrip("-").isdigit())
            if episode not in ("best", "worst") and not seed:
                raise ConfigError(f"{self.at('episodes')}[{i}]={episode!r} is neither best, worst nor a seed")
        choice(self.at("format"), self.format, self.FORMATS)
        whole_number(self.at("fps"), self.fps, 1)
        whole_number(self.at("scale"), self.scale, 1)
        flag(self.at("expert_overlay"), self.expert_overlay)


@dataclass(frozen=True)
class SeedsConfig(Group):
    """``seeds`` (``conf/seeds.yaml``): every seed range, as ``{first, count}`` (the course: its list); disjoint."""

    GROUP = "seeds"
    STRICT = True  # a new range is described here too, so that its overlaps are checked
    course: list
    validation: Any
    demonstrations: Any
    expert_check: Any
    bench: Any
    benchmark: Any
    dagger: Any
    tests: Any
    selection: Any
    improve: Any
    teach: Any

    def check(self) -> None:
        spans = []  # (first, stop, name), the course's seeds one by one
        for i, seed in enumerate(_list(self.at("course"), self.course)):
            spans.append((whole_number(f"{self.at('course')}[{i}]", seed, 0), seed + 1, "course"))
        for f in fields(self):
            if f.name in ("key", "course"):
                continue
            block = _plain(getattr(self, f.name), self.at(f.name))
            first = whole_number(self.at(f"{f.name}.first"), block.get("first"), 0)
            count = whole_number(self.at(f"{f.name}.count"), block.get("count"), 1)
            spans.append((first, first + count, f.name))
        reach, holder = -1, ""  # the furthest range end so far, and whose
        for first, stop, name in sorted(spans):
            if first < reach and name != holder:
                raise ConfigError(
                    f"{self.at(holder)} and {self.at(name)} share seed {first}; the ranges must be disjoint"
                )
            if stop > reach:
                reach, holder = stop, name


# ---------------------------------------------------------------------------------------- heads and networks


GROUPS: dict[str, Any] = {
    "env": EnvConfig.from_mapping,
    "expert": ExpertConfig.from_mapping,
    "gate": GateConfig.from_mapping,
    "noise": NoiseConfig.from_mapping,
    "data": DataConfig.from_mapping,
    "protocol": ProtocolConfig.from_mapping,
    "optimizer": OptimizerConfig.from_mapping,
    "augmentation": AugmentationConfig.from_mapping,
    "train": TrainConfig.from_mapping,
    "dagger": DaggerConfig.from_mapping,
    "dagger.beta": BetaConfig.from_mapping,
    "improve": improve_config,
    "video": VideoConfig.from_mapping,
    "seeds": SeedsConfig.from_mapping,
}  # + "head" and "network", which carbc.learning registers (register_group): their classes live there


def register_group(group: str, check: Callable[[dict], Any]) -> None:
    """Let the stage that owns a group's classes check it (the head and the network: ``carbc.learning``).

    The schema stays below every stage; ``check`` takes the group as a plain dict and raises
    ``ValueError`` (one sentence) or returns what it checked.
    """
    GROUPS[group] = lambda mapping, key: check(_plain(mapping, key))


def validate_group(group: str, mapping, key: str | None = None):
    """Check one config group (a name of :data:`GROUPS`), e.g. the ``env`` of a checkpoint's config.

    Returns its dataclass (the ``head``: the built codec; the ``network``: its registered
    class); raises :class:`ConfigError` naming the first bad key, at ``key`` (default: the group's name).
    """
    if group not in GROUPS:
        raise KeyError(
            f"no schema for config group {group!r}; known: {', '.join(GROUPS)} "
            "(the head and the network: import carbc.learning first)"
        )
    return GROUPS[group](mapping, key or group)


# ---------------------------------------------------------------------------------------- the commands


def _root(cfg: Mapping, command: str) -> None:
    """The top-level keys a command's config has besides its groups."""
    if "workers" in cfg:
        workers_setting(cfg["workers"])
    text("task_name", cfg.get("task_name", command), what="a directory name")
    if command in ("train", "dagger"):
        whole_number("seed", cfg["seed"], None)
        flag("resume", cfg["resume"])


def _train(cfg: Mapping, command: str) -> dict:
    checked = {
        group: validate_group(group, cfg[group])
        for group in ("seeds", "env", "expert", "data", "train", "optimizer", "augmentation", "protocol")
    }
    checked["network"] = validate_group("network", cfg["network"])
    checked["head"] = validate_group("head", cfg["head"])  # the built codec: its own checks (head.classes, ...)
    checked["head"].check_trainable()
    if command == "dagger":
        checked["dagger"] = validate_group("dagger", cfg["dagger"])
        if cfg.get("gate") is not None:
            checked["gate"] = validate_group("gate", cfg["gate"])
    return checked


def _evaluate(cfg: Mapping, command: str) -> dict:
    checked = {group: validate_group(group, cfg[group]) for group in ("seeds", "env", "expert", "protocol", "video")}
    policy = choice("policy", cfg["policy"], ("expert", "run"))
    if policy == "run" and not cfg.get("run_dir"):
        raise ConfigError("policy=run needs run_dir=<training run directory>")
    if policy == "expert" and cfg.get("run_dir"):  # else the expert would be scored in the run's name
        raise ConfigError(f"run_dir={cfg['run_dir']} is scored with policy=run; add policy=run (or drop run_dir)")
    text("run_dir", cfg.get("run_dir"), optional=True, what="a training run directory")
    flag("compare_expert", cfg["compare_expert"])
    flag("plots", cfg["plots"])
    if cfg.get("benchmark") is not None:
        checked["benchmark"] = validate_group("protocol", cfg["benchmark"], "benchmark")
        if checked["benchmark"].name == checked["protocol"].name:
            raise ConfigError(
                f"protocol and benchmark are both named {checked['protocol'].name!r}; "
                "give benchmark=null or another benchmark"
            )
    return checked


def _collect(cfg: Mapping, command: str) -> dict:
    checked = {group: validate_group(group, cfg[group]) for group in ("seeds", "env", "expert")}
    source = choice("source", cfg["source"], ("expert", "folder", "minari"))
    if source == "folder" and not cfg.get("path"):
        raise ConfigError("source=folder needs path=<folder of observation_%05d.npy / action_%05d.npy>")
    if source == "minari" and not cfg.get("dataset"):
        raise ConfigError("source=minari needs dataset=<a local Minari dataset id, e.g. carbc/expert-v0>")
    for name in ("path", "dataset", "export_folder", "export_minari"):
        text(name, cfg.get(name), optional=True, what="a path or id")
    whole_number("episodes", cfg["episodes"], 1)
    whole_number("first_seed", cfg["first_seed"], 0)
    whole_number("max_steps", cfg["max_steps"], 1)
    checked["noise"] = validate_group("noise", cfg.get("noise") or {})
    text("name", cfg["name"], what="a store name")
    text("store", cfg["store"], what="a store's path")
    flag("overwrite", cfg["overwrite"])
    return checked


def _teach(cfg: Mapping, command: str) -> dict:
    checked = {group: validate_group(group, cfg[group]) for group in ("seeds", "env", "expert", "gate")}
    modes = {"record": "you drive", "correct": "a policy drives, you take over"}
    mode = choice("mode", cfg["mode"], modes)
    teachers = {"human": "the arrow keys", "expert": "scripted takeovers", "person": "a simulated person drives"}
    teacher = choice("teacher", cfg["teacher"], teachers)
    if mode == "record" and (cfg.get("run_dir") or teacher == "expert"):
        raise ConfigError("run_dir= and teacher=expert are for mode=correct (a policy drives); add mode=correct")
    if mode == "correct" and teacher == "person":
        raise ConfigError("teacher=person drives whole runs (mode=record); for takeovers give teacher=expert or human")
    if teacher == "person" and checked["expert"].person is None:
        raise ConfigError("teacher=person needs a person: add expert=person (or person_clumsy, person_skilled)")
    if mode == "correct" and not cfg.get("run_dir"):
        raise ConfigError("mode=correct needs run_dir=<a training run directory> (make correct RUN=...)")
    if not flag("window", cfg["window"]) and teacher == "human":
        raise ConfigError("window=false needs a scripted teacher (teacher=person, or teacher=expert in mode=correct)")
    for name, what in (("run_dir", "a training run directory"), ("name", "a store name"), ("store", "a store's path")):
        text(name, cfg.get(name), optional=True, what=what)
    text("export_folder", cfg.get("export_folder"), optional=True, what="a folder")
    if cfg.get("runs") is not None:
        whole_number("runs", cfg["runs"], 1)
    if cfg.get("seed") is not None:
        whole_number("seed", cfg["seed"], 0)
    whole_number("max_steps", cfg["max_steps"], 1)
    whole_number("fps", cfg["fps"], 1)
    return checked


def _improve(cfg: Mapping, command: str) -> dict:
    checked = {group: validate_group(group, cfg[group]) for group in ("seeds", "improve", "protocol")}
    if not cfg.get("run_dir"):
        raise ConfigError("give run_dir=<a training run directory> to improve (make improve RUN=<run dir>)")
    text("run_dir", cfg["run_dir"], what="a training run directory")
    flag("resume", cfg["resume"])
    return checked


COMMANDS = {
    "train": _train,
    "dagger": _train,
    "evaluate": _evaluate,
    "collect": _collect,
    "teach": _teach,
    "improve": _improve,
}


def validate_command(command: str, cfg) -> dict:
    """Check the whole config of ``command`` (one of :data:`COMMANDS`) before it does anything.

    Returns the checked groups by name (their dataclasses); raises :class:`ConfigError`
    (one sentence naming the first bad key) otherwise.
    """
    if command not in COMMANDS:
        raise KeyError(f"no schema for command {command!r}; known: {', '.join(COMMANDS)}")
    plain = _plain(cfg, "config")
    _root(plain, command)
    return COMMANDS[command](plain, command)
