"""Episodes scored the way the course leaderboard does, with per-episode metrics.

An episode with seed ``s`` is ``env.reset(seed=s)``; it runs for ``max_steps`` or
until it terminates (lap finished, or off the playfield with -100) and scores the
sum of its rewards. Each :class:`EpisodeScore` also records whether the lap was
finished and how many steps had all four wheels on grass (read from the simulator
by :class:`WheelsOnGrass`).

Who drives is a :class:`DriverSpec`: a small picklable description that each worker
process turns into a TorchRL actor (:meth:`DriverSpec.parts`). This stage drives any
actor it is handed and knows nothing of training: :class:`ExpertSpec` (the scripted
expert) is defined here, a trained run's spec by :mod:`carbc.learning.policy`
(``RunSpec``). Episodes run over worker processes (:func:`carbc.sim.workers.map_episodes`);
results come back in seed order and do not depend on the number of workers.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple, Protocol

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from carbc.sim.env import make_env
from carbc.sim.teacher import ExpertAction, expert_policy
from carbc.sim.workers import map_episodes

__all__ = [
    "TRACE_KEYS",
    "DriverSpec",
    "DrivingParts",
    "Episode",
    "EpisodeScore",
    "EvaluationError",
    "ExpertSpec",
    "WheelsOnGrass",
    "print_scores",
    "run_episode",
    "run_episodes",
    "score",
    "summarise",
]


TRACE_KEYS = ("action", "scores", "expert_action", "pixels", "reward")


class EvaluationError(RuntimeError):
    """A policy failed during an episode; the message names the seed and the step."""


class WheelsOnGrass(Transform):
    """Write ``on_grass`` (bool ``[1]``): all four wheels touch no road tile.

    Privileged: it reads the simulator through ``parent.base_env.unwrapped`` (TorchRL's
    wrapper hands attribute reads to the gymnasium env it wraps).
    """

    def __init__(self, out_key: str = "on_grass"):
        super().__init__(in_keys=[], out_keys=[out_key])

    def _read(self, tensordict: TensorDictBase) -> TensorDictBase:
        wheels = self.parent.base_env.unwrapped.car.wheels
        tensordict.set(self.out_keys[0], torch.tensor([all(len(w.tiles) == 0 for w in wheels)]))
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._read(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._read(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Unbounded(shape=(1,), dtype=torch.bool, device=observation_spec.device)
        return observation_spec


@dataclass
class EpisodeScore:
    """One scored episode (``expert_reward``: the expert's sum on the same seed, if known)."""

    seed: int
    reward: float
    steps: int
    terminated: bool
    lap_finished: bool = False
    grass_steps: int = 0
    expert_reward: float | None = None
    reward_at: dict[str, float] | None = None  # the reward summed over the first k steps, for the protocol's also_at


@dataclass
class Episode:
    """A scored episode and the per-step arrays it was asked to keep.

    ``trace`` maps keys of :data:`TRACE_KEYS` to numpy arrays over the visited states:
    ``action`` ``[T, 3]``, ``scores`` ``[T, K]`` (trained policies), ``expert_action``
    ``[T, 3]`` (the expert's action for the same state), ``pixels`` ``[T, 96, 96, 3]``,
    ``reward`` ``[T, 1]`` (the reward of each step).
    """

    score: EpisodeScore
    trace: dict[str, np.ndarray] | None = None


class DrivingParts(NamedTuple):
    """What a worker builds from a :class:`DriverSpec` to drive an episode."""

    actor: object  # a TensorDict module: the step's tensordict -> ``action`` (and ``scores``)
    env: dict  # the env config the actor was trained on (its observation pipeline)
    transforms: list[Transform]  # transforms the actor needs in the env (e.g. a recurrent state's primer)
    learned: bool  # a trained network: its output is checked (crash, non-finite) at every step


class DriverSpec(Protocol):
    """Who drives: picklable, so it travels to worker processes, which call :meth:`parts`."""

    kind: str  # "expert" | "run": written into reports
    run_dir: str | None  # the run a trained driver comes from (None for the expert)
    expert: dict | None  # the expert config that labels the visited states (``expert_action``), if any

    def parts(self) -> DrivingParts: ...


@dataclass(frozen=True)
class ExpertSpec:
    """The scripted expert drives, with the env config ``env`` and the expert config ``expert``."""

    env: dict = field(hash=False)
    expert: dict = field(hash=False)
    kind: ClassVar[str] = "expert"
    run_dir: ClassVar[None] = None

    def parts(self) -> DrivingParts:
        return DrivingParts(expert_policy(), self.env, [ExpertAction(self.expert)], learned=False)


class _Guarded:
    """Call a policy; a crash or a non-finite action becomes an :class:`EvaluationError`."""

    def __init__(self, policy, seed: int):
        self.policy, self.seed = policy, seed
        self.steps = 0  # actions asked for so far in this episode

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        step, self.steps = self.steps, self.steps + 1
        try:
            tensordict = self.policy(tensordict)
        except Exception as error:
            raise EvaluationError(
                f"the policy crashed at seed {self.seed}, step {step}: {type(error).__name__}: {error}"
            ) from error
        scores = tensordict.get("scores", None)
        if scores is not None and not torch.isfinite(scores).all():
            raise EvaluationError(
                f"the policy's network returned non-finite scores at seed {self.seed}, step {step}; "
                f"check the run's weights (NaN) or its input"
            )
        action = tensordict["action"]
        if not torch.isfinite(action).all():
            raise EvaluationError(
                f"the policy returned a non-finite action {action.tolist()} at seed {self.seed}, "
                f"step {step}; check the run's weights (NaN) or its input"
            )
        return tensordict


def run_episode(job: tuple) -> Episode:
    """One episode: ``job = (driver, seed, max_steps, keep[, also_at])``, ``keep`` a subset of :data:`TRACE_KEYS`.

    ``also_at``: step counts below ``max_steps`` whose partial sums are kept too
    (``reward_at``): the first k steps of a longer episode are the k-step episode itself.
    """
    driver, seed, max_steps, keep, *rest = job
    also_at = rest[0] if rest else ()
    unknown = set(keep) - set(TRACE_KEYS)
    if unknown:
        raise ValueError(f"cannot keep {sorted(unknown)}; known: {list(TRACE_KEYS)}")
    parts = driver.parts()
    policy = _Guarded(parts.actor, seed) if parts.learned else parts.actor
    extra: list[Transform] = [WheelsOnGrass(), *parts.transforms]
    if "expert_action" in keep and not any(isinstance(t, ExpertAction) for t in extra):
        if driver.expert is None:
            raise ValueError("keeping expert_action needs the driver's expert config (its spec's expert)")
        extra.append(ExpertAction(driver.expert))
    # the protocol's step count, not the trained run's env.max_steps (gymnasium's TimeLimit)
    env = make_env({**parts.env, "max_steps": max_steps}, extra_transforms=extra)
    try:
        with torch.no_grad():
            rollout = env.rollout(
                max_steps, policy, auto_reset=False, tensordict=env.reset(seed=seed), break_when_any_done=True
            )
        simulator = env.base_env.unwrapped
        lap_finished = bool(simulator.new_lap or simulator.tile_visited_count == len(simulator.track))
    finally:
        env.close()
    rewards = rollout["next", "reward"].reshape(-1).double()
    result = EpisodeScore(
        seed=seed,
        reward=float(rollout["next", "reward"].sum()),
        steps=rollout.shape[0],
        terminated=bool(rollout["next", "terminated"][-1]),
        lap_finished=lap_finished,
        grass_steps=int(rollout["next", "on_grass"].sum()),
        reward_at={str(k): float(rewards[:k].sum()) for k in also_at} or None,
    )
    kept = {k: rollout["next", "reward"] if k == "reward" else rollout.get(k, None) for k in keep}
    trace = {k: v.numpy() for k, v in kept.items() if v is not None} if keep else None
    return Episode(result, trace)


def run_episodes(
    driver: DriverSpec,
    seeds: Sequence[int],
    max_steps: int,
    workers: int,
    keep: Sequence[str] = (),
    desc: str = "episodes",
    also_at: Sequence[int] = (),
) -> list[Episode]:
    """Run ``driver`` on ``seeds`` (results in seed order, whatever ``workers`` is).

    ``also_at``: see :func:`run_episode`.
    """
    jobs = [(driver, int(seed), int(max_steps), tuple(keep), tuple(also_at)) for seed in seeds]
    return map_episodes(run_episode, jobs, workers, desc, _steps, preload=[type(driver).__module__])


def _steps(episode: Episode) -> int:
    return episode.score.steps


def score(
    driver: DriverSpec, seeds: Sequence[int], max_steps: int, workers: int, desc: str = "episodes"
) -> list[EpisodeScore]:
    """The :class:`EpisodeScore` of each seed (see :func:`run_episodes`)."""
    return [episode.score for episode in run_episodes(driver, seeds, max_steps, workers, desc=desc)]


def summarise(scores: Sequence[EpisodeScore]) -> dict:
    """Mean, std (population), min, median, max of the rewards; lap and grass shares."""
    rewards = [s.reward for s in scores]
    steps = sum(s.steps for s in scores)
    return {
        "mean": statistics.fmean(rewards),
        "std": statistics.pstdev(rewards),
        "min": min(rewards),
        "median": statistics.median(rewards),
        "max": max(rewards),
        "lap_share": sum(s.lap_finished for s in scores) / len(scores),
        "grass_share": sum(s.grass_steps for s in scores) / max(steps, 1),
        "episodes": len(scores),
        "steps": steps,
        **_summarise_at(scores),
    }


def _summarise_at(scores: Sequence[EpisodeScore]) -> dict:
    """``{"at": {k: {"mean", "std"}}}`` of the partial sums every score holds (none: ``{}``)."""
    steps = set.intersection(*(set(s.reward_at or {}) for s in scores)) if scores else set()
    at = {}
    for k in sorted(steps, key=int):
        rewards = [s.reward_at[k] for s in scores]
        at[k] = {"mean": statistics.fmean(rewards), "std": statistics.pstdev(rewards)}
    return {"at": at} if at else {}


def print_scores(scores: Sequence[EpisodeScore], label: str) -> float:
    """Print the course's output form (``episode k  reward r``, then the total); return the mean."""
    for k, s in enumerate(scores):
        print(f"episode {k}  reward {s.reward:.2f}")
    total = statistics.fmean(s.reward for s in scores)
    print(f"total score ({label}): {total:.2f}")
    return total
