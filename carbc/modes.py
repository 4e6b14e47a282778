"""``python -m carbc.modes``: where the stochastic expert's styles disagree, what each head makes of it.

The stochastic expert (``conf/expert/stochastic.yaml``) drives one episode with its
styles drawn at random; every visited state is also labelled by each style on its
own (the left and the right line, :class:`~carbc.sim.teacher.ExpertAction` with
``style=0`` / ``style=1``), as DAgger labels states. The frames where the two labels'
steering differ most are drawn (:func:`carbc.reports.plots.style_disagreement`) with what a
regression run and a mixture run output there: the regression head's one answer,
and the mixture's steering components (weight, mean, standard deviation).

    python -m carbc.modes --regression <run> --mixture <run> [--seed 1003] [--out modes.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from carbc.config import user_errors
from carbc.learning.checkpoints import CheckpointError
from carbc.learning.policy import Policy, load_policy
from carbc.reports.plots import style_disagreement
from carbc.sim.env import make_env, observation_transforms
from carbc.sim.history import hide_older_dashboards, history_rows, masks_older_dashboards, observe_history
from carbc.sim.teacher import ExpertAction, expert_policy

__all__ = ["label_styles", "main", "pick_frames", "policy_outputs"]

STYLES = {"left line": 0, "right line": 1}


def label_styles(env_cfg: dict, expert_cfg: dict, seed: int, max_steps: int) -> TensorDict:
    """One episode of the stochastic expert; ``pixels`` and each style's label (``style_<k>``) per step."""
    labellers = [ExpertAction({**expert_cfg, "style": k}, out_key=f"style_{k}") for k in STYLES.values()]
    env = make_env(env_cfg, extra_transforms=[ExpertAction(expert_cfg), *labellers])
    try:
        with torch.no_grad():
            return env.rollout(
                max_steps, expert_policy(), auto_reset=False, tensordict=env.reset(seed=seed), break_when_any_done=True
            )
    finally:
        env.close()


def pick_frames(rollout: TensorDict, count: int, skip: int = 60, apart: int = 30) -> list[int]:
    """The ``count`` steps (after ``skip``, ``apart`` steps from each other) where the styles' steering differs most."""
    gap = (rollout["style_0"][:, 0] - rollout["style_1"][:, 0]).abs()
    gap[:skip] = -1.0
    chosen: list[int] = []
    for step in gap.argsort(descending=True).tolist():
        if gap[step] <= 0 or len(chosen) == count:
            break
        if all(abs(step - other) >= apart for other in chosen):
            chosen.append(step)
    return sorted(chosen)


@torch.no_grad()
def policy_outputs(policy: Policy, env_cfg: dict, pixels: torch.Tensor, steps: list[int]) -> torch.Tensor:
    """The policy's raw scores at ``steps`` of an episode's ``pixels`` (feed-forward policies: frame stacks rebuilt)."""
    if policy.recurrent:
        raise ValueError(
            "carbc.modes compares feed-forward runs; a recurrent run's output depends on the whole episode"
        )
    steps = torch.as_tensor(steps)
    rows = history_rows(steps, steps, int(env_cfg["frame_stack"]))  # the episode's own rows are its steps
    observation, sensors = observe_history(observation_transforms(env_cfg, stack=False), pixels[rows])
    if masks_older_dashboards(env_cfg):
        hide_older_dashboards(observation, int(env_cfg["frame_stack"]))
    batch = TensorDict(observation=observation, sensors=sensors, batch_size=[len(steps)])
    return policy.scores_module(batch)["scores"]


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="python -m carbc.modes", description=__doc__.split("\n\n")[0])
    parser.add_argument("--regression", required=True, help="a regression run directory")
    parser.add_argument("--mixture", required=True, help="a mixture-head run directory")
    parser.add_argument("--seed", type=int, default=1003, help="the episode (a validation seed by default)")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--out", type=Path, default=None, help="PNG path (default: <mixture run>/plots/modes.png)")
    args = parser.parse_args(argv)
    with user_errors(CheckpointError, ValueError):
        regression, regression_cfg = load_policy(args.regression)
        mixture, mixture_cfg = load_policy(args.mixture)
        for run, policy, kind in ((args.regression, regression, "regression"), (args.mixture, mixture, "mixture")):
            if policy.codec.kind != kind:
                raise ValueError(f"{run} has a {policy.codec.kind} head; give a {kind} run")
        expert_cfg = mixture_cfg["expert"]
        if not expert_cfg.get("lane_offset"):
            raise ValueError(
                f"{args.mixture} was trained on a deterministic expert; give a run of "
                f"expert=stochastic, e.g. experiment=stochastic_mixture (its expert has styles to disagree)"
            )
        rollout = label_styles(mixture_cfg["env"], expert_cfg, args.seed, args.steps)
        steps = pick_frames(rollout, args.frames)
        if not steps:
            raise ValueError(f"the styles never disagree on seed {args.seed}; try another --seed")
        reg_steer = regression.codec.scores_to_action(
            policy_outputs(regression, regression_cfg["env"], rollout["pixels"], steps)
        )[:, 0]
        weights, means, stds = mixture.codec.parameters(
            policy_outputs(mixture, mixture_cfg["env"], rollout["pixels"], steps)
        )
        frames = [
            {
                "pixels": rollout["pixels"][t].numpy(),
                "step": t,
                "styles": {name: float(rollout[f"style_{k}"][t, 0]) for name, k in STYLES.items()},
                "regression": float(reg_steer[i]),
                "mixture": {
                    "weights": weights[i].softmax(-1).numpy(),
                    "means": means[i, :, 0].numpy(),
                    "stds": stds[i, :, 0].numpy(),
                },
            }
            for i, t in enumerate(steps)
        ]
        out = args.out or Path(args.mixture) / "plots" / "modes.png"
        style_disagreement(frames, out)
    print(
        f"wrote {out} (seed {args.seed}, steps {steps}; styles' steer gap "
        f"{np.round([abs(f['styles']['left line'] - f['styles']['right line']) for f in frames], 2).tolist()})"
    )
    return out


if __name__ == "__main__":
    main()
