"""The teacher inside the env: the scripted expert or a simulated person, as TorchRL parts.

* :func:`make_teacher` -- the driver an expert config describes: a
  :class:`~carbc.sim.person.SimulatedPerson` when it has a ``person`` section, else the
  :class:`~carbc.sim.expert.ScriptedExpert`;
* :class:`ExpertAction` -- a TorchRL transform that writes that teacher's action for the
  current state into ``expert_action`` at every reset and step. It runs inside the env (so
  it works in worker processes), labels every state whoever drives (DAgger), and
  :func:`expert_policy` turns it into a policy for ``env.rollout`` or a collector;
* :func:`expert_rollout` -- one recorded episode driven by it.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from carbc.config.schema import ExpertConfig
from carbc.sim.env import make_env
from carbc.sim.expert import ScriptedExpert, recording_drive
from carbc.sim.person import SimulatedPerson

__all__ = ["ExpertAction", "expert_policy", "expert_rollout", "make_teacher"]


def make_teacher(config: ExpertConfig | Mapping | None) -> ScriptedExpert | SimulatedPerson:
    """The driver an expert config describes: a :class:`SimulatedPerson` with a ``person`` section, else the expert."""
    config = config if isinstance(config, ExpertConfig) else ExpertConfig.from_mapping(config)
    return SimulatedPerson(config) if config.person is not None else ScriptedExpert(config)


class ExpertAction(Transform):
    """Write the scripted expert's action for the current state into ``expert_action``.

    Append it to a :class:`~torchrl.envs.TransformedEnv` over a ``GymEnv("CarRacing-v3")``
    (``make_env(cfg, extra_transforms=[ExpertAction(cfg.expert)])``). It reads the
    simulator through ``parent.base_env.unwrapped``, so it runs wherever the env
    does, worker processes included.
    """

    def __init__(self, config: ExpertConfig | Mapping | None = None, out_key: str = "expert_action"):
        super().__init__(in_keys=[], out_keys=[out_key])
        self.expert = make_teacher(config)

    def _label(self, tensordict: TensorDictBase) -> TensorDictBase:
        simulator = self.parent.base_env.unwrapped
        action = torch.from_numpy(self.expert.act(simulator))
        tensordict.set(self.out_keys[0], action)
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._label(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self.expert.reset()
        return self._label(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Bounded(
            low=torch.tensor([-1.0, 0.0, 0.0]),
            high=torch.tensor([1.0, 1.0, 1.0]),
            shape=(3,),
            dtype=torch.float32,
            device=observation_spec.device,
        )
        return observation_spec


def expert_policy(in_key: str = "expert_action", noise: Mapping | None = None, seed: int = 0) -> TensorDictModule:
    """A TorchRL policy that drives with the label :class:`ExpertAction` wrote, through :func:`recording_drive`."""
    return TensorDictModule(recording_drive(noise, seed), in_keys=[in_key], out_keys=["action"])


def expert_rollout(
    env_cfg: Mapping, expert_cfg: Mapping | None, seed: int, max_steps: int, noise: Mapping | None = None
) -> TensorDictBase:
    """One episode (``env.reset(seed=seed)``) driven by the expert, as a TorchRL rollout.

    It stops after ``max_steps`` or when the episode ends (lap done, off the playfield).
    With ``noise`` (``{"steer": std, "correlation": rho}``, and ``stop_every``, ``stop_steps``)
    the executed action carries :func:`recording_drive`'s noise and stops; ``expert_action``
    stays the expert's clean label.
    """
    env = make_env(env_cfg, extra_transforms=[ExpertAction(expert_cfg)])
    try:
        return env.rollout(
            max_steps,
            expert_policy(noise=noise, seed=seed),
            auto_reset=False,
            tensordict=env.reset(seed=seed),
            break_when_any_done=True,
        )
    finally:
        env.close()
