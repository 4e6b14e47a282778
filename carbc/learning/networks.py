"""Pixel policies' networks (built from ``conf/network/`` through :mod:`carbc.learning.registry`).

Each network maps ``observation`` ``[B, C, 96, 96]`` (and optionally ``sensors``
``[B, 7]``) to raw scores ``[B, num_outputs]``; what the scores mean is the head's
business (:mod:`carbc.learning.codecs`). ``in_channels`` and ``num_outputs`` are filled in
by the training code from the env and head configs, so a user never repeats them.

:class:`RecurrentPolicyNet` adds memory: the conv features of each frame go through
TorchRL's ``GRUModule``, whose hidden state ``recurrent_state`` is carried across the
steps of an episode and reset where ``is_init`` is set (the env's ``InitTracker``).
It trains on ``[B, T]`` sequences (recurrent mode) and drives one step at a time.
With ``window`` it drives as it trained (:class:`WindowedMemory`): each step's state is
rebuilt from zero over the episode's last ``window`` frames. With ``memory_dashboard=False``
the memory sees the road only (every frame's dashboard strip zeroed) and the current
frame's sensors join at the head, so no past steering or gyroscope reading is remembered.

:class:`ResidualMemoryNet` puts the memory on a trained single frame instead: the frame's
scores plus a GRU's correction that is zero before training, so the policy starts as the
single frame and training adds only what the past frames explain.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Unbounded
from torchrl.envs import InitTracker, TensorDictPrimer
from torchrl.envs.transforms import Transform
from torchrl.modules import GRUModule

from carbc.config.schema import whole_number
from carbc.learning import registry
from carbc.sim.transforms import STRIP_TOP

__all__ = [
    "RECURRENT_STATE",
    "RECURRENT_WINDOW",
    "ConvPolicyNet",
    "RecurrentPolicyNet",
    "ResidualMemoryNet",
    "WindowedMemory",
]

RECURRENT_STATE = "recurrent_state"  # the GRU's hidden state in rollouts: [num_layers, hidden_size]
RECURRENT_WINDOW = "recurrent_window"  # WindowedMemory's state: [window, embedding + 1]


@registry.register("network")
class ConvPolicyNet(nn.Module):
    """Conv stack + fully connected layers, LeakyReLU, optional batch norm and dropout.

    Args:
        in_channels: observation channels (colour x frame stack).
        num_outputs: scores per sample (the head's size).
        channels: output channels of each conv layer.
        kernels, strides: per conv layer (same length as ``channels``).
        hidden: sizes of the hidden fully connected layers.
        batch_norm: BatchNorm2d after each conv.
        dropout: dropout probability before each hidden fully connected layer.
        use_sensors: concatenate the 7 dashboard ``sensors`` to the conv features.
        image_size: observation height = width.
        channels_last: run the conv stack in the channels-last memory layout, which oneDNN's CPU
            kernels handle much faster for few channels and wide kernels (``network=small``:
            experiments/LOG.md); the same function, the same weights' shapes.
    """

    recurrent = False  # no state across steps: any batch of frames, in any order

    def __init__(
        self,
        in_channels: int,
        num_outputs: int,
        channels: Sequence[int] = (16, 32, 32),
        kernels: Sequence[int] = (5, 5, 3),
        strides: Sequence[int] = (2, 2, 2),
        hidden: Sequence[int] = (256, 64),
        batch_norm: bool = False,
        dropout: float = 0.0,
        use_sensors: bool = False,
        image_size: int = 96,
        num_sensors: int = 7,
        channels_last: bool = False,
    ):
        super().__init__()
        self.channels_last = bool(channels_last)
        if not len(channels) == len(kernels) == len(strides):
            raise ValueError(
                f"network channels {list(channels)}, kernels {list(kernels)} and strides "
                f"{list(strides)} must have the same length"
            )
        layers: list[nn.Module] = []
        previous = in_channels
        for out, kernel, stride in zip(channels, kernels, strides, strict=True):
            layers.append(nn.Conv2d(previous, out, kernel, stride=stride, padding=kernel // 2))
            if batch_norm:
                layers.append(nn.BatchNorm2d(out))
            layers.append(nn.LeakyReLU())
            previous = out
        self.features = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            flat = self.features(torch.zeros(1, in_channels, image_size, image_size)).shape[1]
        self.use_sensors = use_sensors
        fc: list[nn.Module] = []
        width = flat + (num_sensors if use_sensors else 0)
        for size in hidden:
            if dropout > 0:
                fc.append(nn.Dropout(dropout))
            fc += [nn.Linear(width, size), nn.LeakyReLU()]
            width = size
        fc.append(nn.Linear(width, num_outputs))
        self.head = nn.Sequential(*fc)
        if self.channels_last:
            self.features.to(memory_format=torch.channels_last)

    def forward(self, observation: torch.Tensor, sensors: torch.Tensor | None = None) -> torch.Tensor:
        return self.hidden_and_scores(observation, sensors)[1]

    def hidden_and_scores(
        self, observation: torch.Tensor, sensors: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The last hidden layer's activations and the scores, each with the observation's batch shape."""
        batch_shape = observation.shape[:-3]
        images = observation.reshape(-1, *observation.shape[-3:])
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        features = self.features(images)
        if self.use_sensors:
            if sensors is None:
                raise ValueError("this network was built with use_sensors=true but got no sensors")
            features = torch.cat([features, sensors.reshape(-1, sensors.shape[-1])], dim=-1)
        hidden = self.head[:-1](features)
        scores = self.head[-1](hidden)
        return hidden.reshape(*batch_shape, -1), scores.reshape(*batch_shape, -1)

    def tensordict_module(self, in_keys: list[str]) -> TensorDictModule:
        """The scores module: ``in_keys`` -> ``scores``."""
        return TensorDictModule(self, in_keys=in_keys, out_keys=["scores"])

    def env_transforms(self) -> list[Transform]:
        """Transforms a driving env needs for this network: none."""
        return []


def _concatenate(*features: torch.Tensor) -> torch.Tensor:
    """The features side by side on their last dimension."""
    return torch.cat(features, dim=-1)


def _rectified_with(features: torch.Tensor, sensors: torch.Tensor) -> torch.Tensor:
    """``features`` through a leaky ReLU, with ``sensors`` beside them as they are (their signs matter)."""
    return torch.cat([nn.functional.leaky_relu(features), sensors], dim=-1)


def _without_dashboard(observation: torch.Tensor) -> torch.Tensor:
    """A copy of ``observation`` ``[..., C, 96, 96]`` with every channel's dashboard strip zeroed."""
    road = observation.clone()
    road[..., STRIP_TOP:, :] = 0
    return road


def _check_window(window) -> None:
    """Refuse a ``network.window`` that is neither null nor a number of frames >= 1."""
    if window is not None:
        whole_number("network.window", window, 1, requirement="a number of frames >= 1, or null to carry the state")


def _check_pedals(pedals_from_frame: bool, pedal_outputs) -> None:
    """Refuse ``network.pedals_from_frame=true`` for a head without gas and brake scores of their own."""
    if pedals_from_frame and not pedal_outputs:
        raise ValueError(
            "network.pedals_from_frame=true needs a head whose gas and brake have scores of their own "
            "(regression, multilabel, or a mixture over the steering); this head mixes them"
        )


class _GRUMemory:
    """A GRU memory (``self.gru``, ``self.window``) and what it gives drivers: its state and env transforms."""

    recurrent = True

    def _build_memory(self, embedding: int, hidden_size: int, num_layers: int, window: int | None) -> None:
        """The GRU over ``embedding``-sized frame features (key ``embedding`` -> ``memory``) and how it drives."""
        _check_window(window)
        self.gru = GRUModule(
            gru=nn.GRU(input_size=embedding, hidden_size=hidden_size, num_layers=num_layers, batch_first=True),
            in_keys=["embedding", RECURRENT_STATE, "is_init"],
            out_keys=["memory", ("next", RECURRENT_STATE)],
        )
        self.window = window

    @property
    def state_key(self) -> str:
        """The key of the state that a driver carries from step to step."""
        return RECURRENT_STATE if self.window is None else RECURRENT_WINDOW

    def env_transforms(self) -> list[Transform]:
        """Fresh transforms a driving env needs: ``InitTracker`` and the state's primer."""
        return [InitTracker(), self._memory().make_tensordict_primer()]

    def _memory(self) -> GRUModule | WindowedMemory:
        """The GRU's module in a policy (built on demand: as an attribute it would repeat the GRU in the state dict)."""
        return self.gru if self.window is None else WindowedMemory(self.gru, self.window)


@registry.register("network")
class RecurrentPolicyNet(_GRUMemory, nn.Module):
    """Conv features -> GRU -> linear scores: a policy that remembers past frames.

    Args:
        in_channels, num_outputs: as :class:`ConvPolicyNet`.
        hidden_size: the GRU's state size.
        num_layers: stacked GRU layers.
        embedding: size of the per-frame features fed to the GRU (the conv stack's
            output, a :class:`ConvPolicyNet` with ``num_outputs=embedding``, layer-normalised).
        skip: the scores see the current frame's features beside the GRU's output, so
            they can follow the frame directly and memory adds to it (a skip connection).
        window: drive with the state rebuilt at every step from zero over the episode's
            last ``window`` frames (:class:`WindowedMemory`), instead of carried over the
            whole episode; training is the same either way.
        memory_dashboard: ``False``: the encoder (and so the GRU) sees every frame with its
            dashboard strip (rows 84-95) zeroed, and the current frame's ``sensors`` (speed,
            ABS, steering, gyroscope) join the memory at the head, through one hidden layer of
            ``hidden_size``. The strip shows the last actions, and a memory of it lets the net
            copy them (copycat, de Haan et al. 2019); the road alone does not show them.
        pedals_from_frame: the gas and brake scores (``pedal_outputs``) come from the current
            frame's features alone, through a layer of their own, as a single-frame policy's
            do; the memory gives the steering. A GRU that remembers its approach braked harder
            into bends than the single frame and lost time (experiments/LOG.md).
        pedal_outputs: the indices of the head's gas and brake scores (the codec's
            ``pedal_outputs``, given by :func:`carbc.learning.policy.build_policy`).
        **encoder: the conv stack's options (channels, kernels, strides, hidden,
            batch_norm, dropout, use_sensors), as :class:`ConvPolicyNet`.

    It is used through :meth:`tensordict_module` (keys ``observation`` [, ``sensors``],
    ``is_init``, ``recurrent_state`` -> ``scores``, ``("next", "recurrent_state")``;
    ``recurrent_window`` with ``window``: :attr:`state_key`); driving envs need
    :meth:`env_transforms` so the state is primed and carried.
    """

    def __init__(
        self,
        in_channels: int,
        num_outputs: int,
        hidden_size: int = 128,
        num_layers: int = 1,
        embedding: int = 128,
        skip: bool = False,
        window: int | None = None,
        memory_dashboard: bool = True,
        pedals_from_frame: bool = False,
        pedal_outputs: Sequence[int] | None = None,
        **encoder,
    ):
        super().__init__()
        _check_pedals(pedals_from_frame, pedal_outputs)
        if pedals_from_frame and not memory_dashboard:
            raise ValueError(
                "network.pedals_from_frame=true reads the pedals off the current frame, dashboard included: "
                "it needs network.memory_dashboard=true"
            )
        self.encoder = ConvPolicyNet(in_channels, embedding, **encoder)
        # The GRU's gates saturate on large inputs: unnormalised, the conv features grow
        # until every output is the same constant (experiments/LOG.md).
        # A layer norm keeps each frame's features at scale 1.
        self.encoder.head.append(nn.LayerNorm(embedding))
        self.memory_dashboard = bool(memory_dashboard)
        self.use_sensors = self.encoder.use_sensors or not self.memory_dashboard
        self._build_memory(embedding, hidden_size, num_layers, window)
        self.skip = skip
        width = hidden_size + (embedding if skip else 0)
        self.pedal_outputs = list(pedal_outputs) if pedals_from_frame else []
        if self.pedal_outputs:  # memory -> the other scores; frame -> the pedals'; then the head's order again
            self.frame_output = nn.Sequential(nn.LeakyReLU(), nn.Linear(embedding, len(self.pedal_outputs)))
            others = [i for i in range(num_outputs) if i not in self.pedal_outputs]
            order = torch.tensor(others + self.pedal_outputs)
            self.register_buffer("_score_order", torch.argsort(order), persistent=False)
            num_outputs = len(others)
        if self.memory_dashboard:
            self.output = nn.Sequential(nn.LeakyReLU(), nn.Linear(width, num_outputs))
        else:  # [rectified memory, sensors] -> hidden -> scores (sensors keep their sign)
            num_sensors = encoder.get("num_sensors", 7)
            self.output = nn.Sequential(
                nn.Linear(width + num_sensors, hidden_size), nn.LeakyReLU(), nn.Linear(hidden_size, num_outputs)
            )

    def tensordict_module(self, in_keys: list[str]) -> TensorDictSequential:
        """The scores module: ``in_keys`` (+ ``is_init``, ``recurrent_state``) -> ``scores``.

        One step per call by default; under ``torchrl.modules.set_recurrent_mode(True)``
        it runs ``[B, T]`` sequences, resetting the state where ``is_init`` is set.
        """
        modules = []
        if not self.memory_dashboard:
            modules.append(TensorDictModule(_without_dashboard, in_keys=["observation"], out_keys=["road"]))
            in_keys = ["road", *(["sensors"] if self.encoder.use_sensors else [])]
        modules += [TensorDictModule(self.encoder, in_keys=in_keys, out_keys=["embedding"]), self._memory()]
        head_input = "memory"
        if self.skip:
            modules.append(TensorDictModule(_concatenate, in_keys=["memory", "embedding"], out_keys=["head_input"]))
            head_input = "head_input"
        if not self.memory_dashboard:
            modules.append(TensorDictModule(_rectified_with, in_keys=[head_input, "sensors"], out_keys=["head_input"]))
            head_input = "head_input"
        if not self.pedal_outputs:
            return TensorDictSequential(
                *modules, TensorDictModule(self.output, in_keys=[head_input], out_keys=["scores"])
            )
        return TensorDictSequential(
            *modules,
            TensorDictModule(self.output, in_keys=[head_input], out_keys=["memory_scores"]),
            TensorDictModule(self.frame_output, in_keys=["embedding"], out_keys=["pedal_scores"]),
            TensorDictModule(self._in_head_order, in_keys=["memory_scores", "pedal_scores"], out_keys=["scores"]),
        )

    def _in_head_order(self, memory_scores: torch.Tensor, pedal_scores: torch.Tensor) -> torch.Tensor:
        """The memory's scores and the frame's pedal scores, side by side in the head's order."""
        return torch.cat([memory_scores, pedal_scores], dim=-1)[..., self._score_order]


@registry.register("network")
class ResidualMemoryNet(_GRUMemory, nn.Module):
    """A trained single frame's scores plus a GRU's correction: memory that starts as no memory.

    The single-frame policy (``frame``, a :class:`ConvPolicyNet`, its weights given by
    ``train.frame_from``) scores each frame as it did alone; a GRU reads that network's
    last hidden layer (layer-normalised) over the episode's frames, and a linear layer,
    zero at the start, turns its output into a correction added to the frame's scores.
    Before training, the policy is the single frame; training can only add what memory
    explains beyond the current frame. With ``frozen_frame`` (the default) the frame's
    weights, batch norm statistics included, stay as given and only the GRU and the
    correction train.

    Args:
        in_channels, num_outputs: as :class:`ConvPolicyNet`.
        frozen_frame: keep the single frame's weights fixed.
        pedals_from_frame: the memory corrects the steering's scores only; gas and brake
            (``pedal_outputs``, as :class:`RecurrentPolicyNet`'s) stay the single frame's.
        pedal_outputs: the indices of the head's gas and brake scores.
        hidden_size, num_layers: the GRU's.
        window: as :class:`RecurrentPolicyNet` (drive with the state rebuilt over the last
            ``window`` frames), or null to carry it over the episode.
        **frame: the single frame's options (channels, kernels, strides, hidden,
            batch_norm, dropout, use_sensors), as :class:`ConvPolicyNet`; they must be the
            given run's.
    """

    def __init__(
        self,
        in_channels: int,
        num_outputs: int,
        frozen_frame: bool = True,
        pedals_from_frame: bool = False,
        pedal_outputs: Sequence[int] | None = None,
        hidden_size: int = 128,
        num_layers: int = 1,
        window: int | None = None,
        **frame,
    ):
        super().__init__()
        _check_pedals(pedals_from_frame, pedal_outputs)
        self.frame = ConvPolicyNet(in_channels, num_outputs, **frame)
        self.frozen_frame = bool(frozen_frame)
        self.frame.requires_grad_(not self.frozen_frame)
        embedding = self.frame.head[-1].in_features
        self.normalise = nn.LayerNorm(embedding)  # the GRU's gates saturate on large inputs (RecurrentPolicyNet)
        self.use_sensors = self.frame.use_sensors
        self._build_memory(embedding, hidden_size, num_layers, window)
        kept = set(pedal_outputs) if pedals_from_frame else set()
        corrected = [i for i in range(num_outputs) if i not in kept]
        self.register_buffer("_corrected_outputs", torch.tensor(corrected), persistent=False)
        self.correction = nn.Sequential(nn.LeakyReLU(), nn.Linear(hidden_size, len(corrected)))
        nn.init.zeros_(self.correction[-1].weight)
        nn.init.zeros_(self.correction[-1].bias)
        self.train()  # a frozen frame starts in eval mode

    def train(self, mode: bool = True) -> ResidualMemoryNet:
        """As ``nn.Module.train``; a frozen frame stays in eval mode (its batch norm statistics fixed)."""
        super().train(mode)
        if self.frozen_frame:
            self.frame.eval()
        return self

    def tensordict_module(self, in_keys: list[str]) -> TensorDictSequential:
        """The scores module: ``in_keys`` (+ ``is_init``, the state) -> ``scores``, as :class:`RecurrentPolicyNet`'s."""
        return TensorDictSequential(
            TensorDictModule(self._frame, in_keys=in_keys, out_keys=["frame_scores", "embedding"]),
            self._memory(),
            TensorDictModule(self._corrected, in_keys=["frame_scores", "memory"], out_keys=["scores"]),
        )

    def _frame(self, observation: torch.Tensor, sensors: torch.Tensor | None = None):
        """The single frame's scores and its normalised last hidden layer (the GRU's input)."""
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen_frame):
            hidden, scores = self.frame.hidden_and_scores(observation, sensors)
        return scores, self.normalise(hidden)

    def _corrected(self, frame_scores: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """The frame's scores plus the memory's correction (of the scores it corrects)."""
        return frame_scores.index_add(-1, self._corrected_outputs, self.correction(memory))


class WindowedMemory(TensorDictModuleBase):
    """A GRU driven as it trains: at every step its state starts from zero ``window`` frames back.

    Training runs the GRU from a zero state over sequences of ``train.sequence_length``
    steps, so it never meets a state older than that. Carried over a 1000-step episode,
    the state can go where training never took it (experiments/LOG.md: a GRU that
    braked into a corner stayed at a standstill, braking, for the rest of the episode).
    Here each step's memory is the GRU's output over the episode's last ``window``
    frames from a zero state (fewer near the episode's start): with ``window`` ≤
    ``train.sequence_length``, exactly what a training sequence's ``window``-th step sees.
    The state carried from step to step is those frames' embeddings, ``recurrent_window``
    ``[window, embedding + 1]``, oldest first; the last column is 1 where a slot holds a
    frame of the current episode.

    In recurrent mode (training, validation) it is the wrapped ``GRUModule`` itself.
    """

    def __init__(self, gru: GRUModule, window: int):
        super().__init__()
        self.gru = gru
        self.window = int(window)
        self.in_keys = ["embedding", RECURRENT_WINDOW, "is_init"]
        self.out_keys = ["memory", ("next", RECURRENT_WINDOW)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.gru.recurrent_mode:
            return self.gru(tensordict)
        embedding = tensordict["embedding"]
        batch = embedding.shape[:-1]
        slots = tensordict.get(RECURRENT_WINDOW, None)
        if slots is None:  # a driver's first step
            slots = embedding.new_zeros(*batch, self.window, embedding.shape[-1] + 1)
        slots = slots.masked_fill(tensordict["is_init"].reshape(*batch, 1, 1), 0)  # a new episode forgets
        newest = torch.cat([embedding, embedding.new_ones(*batch, 1)], dim=-1)
        slots = torch.cat([slots[..., 1:, :], newest[..., None, :]], dim=-2)
        flat = slots.reshape(-1, *slots.shape[-2:])
        filled = flat[..., -1].sum(-1).long().tolist()  # frames of this episode in each window
        if len(set(filled)) == 1:
            memory = self._run(flat[:, self.window - filled[0] :, :-1])
        else:
            rows = zip(flat, filled, strict=True)
            memory = torch.cat([self._run(row[None, self.window - n :, :-1]) for row, n in rows])
        tensordict.set("memory", memory.reshape(*batch, -1))
        tensordict.set(("next", RECURRENT_WINDOW), slots)
        return tensordict

    def _run(self, frames: torch.Tensor) -> torch.Tensor:
        """The GRU's last output over ``frames`` ``[B, T, embedding]`` from a zero state: ``[B, hidden]``."""
        # GRUModule's public ``gru`` (the nn.GRU given to it; TorchRL's BurnInTransform example reads it too),
        # called directly: GRUModule's recurrent forward gives the same values in 0.69 ms against 0.23 a step
        # (window 1; 1.72 against 1.08 ms for 16 frames), one thread, on this 2-core machine
        return self.gru.gru(frames)[0][:, -1]

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The env's primer of an empty window (zeros) at every reset."""
        shape = (self.window, self.gru.gru.input_size + 1)
        return TensorDictPrimer({RECURRENT_WINDOW: Unbounded(shape=shape)}, expand_specs=True)
