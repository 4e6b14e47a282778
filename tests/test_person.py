"""Simulated persons and learning from their keys: reproducible keys, visible delay and holds, the lag, the drift."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from carbc.config import compose_config, group_dict
from carbc.config.schema import ConfigError, validate_command
from carbc.demos.store import DemoStore
from carbc.learning.keys import apply_keys, drift_weights, estimate_lag, off_road, shift_labels, smooth_labels
from carbc.learning.networks import ConvPolicyNet
from carbc.sim.expert import ScriptedExpert
from carbc.sim.person import SimulatedPerson
from carbc.sim.teacher import make_teacher

SEEDS = [1003, 1004]  # validation seeds: tests never use the course's


def person_cfg(**person) -> dict:
    """The average person (conf/expert/person.yaml) with some of its knobs changed."""
    cfg = group_dict(compose_config("collect", ["expert=person"]), "expert")
    return {**cfg, "person": {**cfg["person"], **person}}


def drive_person(cfg: dict, seeds, steps: int, expert: bool = False):
    """A person's runs as store frames, with what only the simulator knows.

    Returns ``frames`` (``action``, ``episode``, ``step``), ``pixels`` (the frame before each
    step), ``grass`` (all wheels off the road), ``lapsing`` and, with ``expert``, the
    scripted expert's own action at each state (``wanted``: the scene's call, no delay).
    """
    person = SimulatedPerson(cfg)
    watcher = ScriptedExpert(cfg) if expert else None
    env = gym.make("CarRacing-v3")
    rows = {k: [] for k in ("action", "episode", "step", "pixels", "grass", "lapsing", "wanted")}
    for index, seed in enumerate(seeds):
        frame, _ = env.reset(seed=seed)
        person.reset()
        if watcher is not None:
            watcher.reset()
        for step in range(steps):
            sim = env.unwrapped
            rows["grass"].append(all(len(w.tiles) == 0 for w in sim.car.wheels))
            if watcher is not None:
                rows["wanted"].append(watcher.act(sim))
            action = person.act(sim)
            rows["action"].append(action), rows["episode"].append(index), rows["step"].append(step)
            rows["pixels"].append(frame), rows["lapsing"].append(person.lapsing)
            frame, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    env.close()
    frames = TensorDict(
        {k: torch.as_tensor(np.asarray(rows[k])) for k in ("action", "episode", "step")}, batch_size=[len(rows["step"])]
    )
    extra = {k: np.asarray(rows[k]) for k in ("grass", "lapsing", "wanted")}
    return frames, torch.from_numpy(np.asarray(rows["pixels"])), extra


def runs_of(values: np.ndarray) -> list[int]:
    """The lengths of the runs of equal consecutive values."""
    change = np.flatnonzero(np.diff(values) != 0)
    bounds = np.concatenate([[0], change + 1, [len(values)]])
    return np.diff(bounds).tolist()


def test_a_person_presses_the_same_keys_on_the_same_track():
    cfg = person_cfg(lapse_every=50)
    first, _, _ = drive_person(cfg, SEEDS[:1], 200)
    again, _, _ = drive_person(cfg, SEEDS[:1], 200)
    assert torch.equal(first["action"], again["action"])
    other, _, _ = drive_person(person_cfg(lapse_every=50, seed=5), SEEDS[:1], 200)
    assert not torch.equal(first["action"], other["action"])  # its own lapses: another person


def test_keys_only_the_keyboards_values():
    frames, _, _ = drive_person(person_cfg(), SEEDS[:1], 200)
    steer, gas, brake = frames["action"].T
    assert set(steer.unique().tolist()) <= {-1.0, 0.0, 1.0} and set(gas.unique().tolist()) <= {0.0, 0.5}
    assert set(brake.unique().tolist()) <= {0.0, float(np.float32(0.8))}
    assert (steer != 0).any() and (gas > 0).any()


def test_the_delay_is_visible_in_the_pedals():
    """Without lapses and holds, the gas key at t is the expert's gas for the scene of t - delay."""
    delay = 6
    frames, _, extra = drive_person(person_cfg(reaction_delay=delay, min_hold=1, lapse_every=0), SEEDS[:1], 150, True)
    pressed = frames["action"][:, 1].numpy() > 0
    called = extra["wanted"][:, 1] > 0
    assert not pressed[:delay].any()  # nothing seen yet
    assert np.array_equal(pressed[delay:], called[:-delay])
    assert not np.array_equal(pressed[delay:], called[delay:])  # not the scene's own call


def test_keys_are_held_at_least_min_hold_steps():
    frames, _, _ = drive_person(person_cfg(min_hold=5, lapse_every=0), SEEDS[:1], 300)
    for column in frames["action"][:, :2].T.numpy():  # steering and gas (no brake at this person's speed)
        inner = runs_of(column)[1:-1]  # the first run starts at the episode, the last is cut by its end
        assert inner and min(inner) >= 5


def test_a_lapse_freezes_the_keys_and_the_person_recovers():
    frames, _, extra = drive_person(person_cfg(lapse_every=100, lapse_steps=20), SEEDS, 400)
    lapsing = extra["lapsing"]
    assert lapsing.any() and not lapsing.all()
    actions = frames["action"].numpy()
    during = np.flatnonzero(lapsing[1:] & lapsing[:-1]) + 1
    assert np.array_equal(actions[during], actions[during - 1])  # the hands stay as they were
    assert (np.abs(np.diff(actions[~lapsing][:, 0])) > 0).any()  # and move again afterwards


def test_the_lag_is_estimated_from_the_frames():
    """A person with a known delay: the estimate is within a step of it, and near zero without one."""
    late, late_pixels, _ = drive_person(person_cfg(reaction_delay=8, min_hold=2, lapse_every=0), SEEDS, 500)
    quick, quick_pixels, _ = drive_person(person_cfg(reaction_delay=0, min_hold=2, lapse_every=0), SEEDS, 500)
    assert 7 <= estimate_lag(late, late_pixels) <= 9
    assert estimate_lag(quick, quick_pixels) <= 1


def test_off_road_frames_and_the_drift_before_them():
    frames, pixels, extra = drive_person(person_cfg(lapse_every=80, lapse_steps=30), SEEDS, 500)
    road = off_road(pixels).numpy()
    settled = frames["step"].numpy() >= 50
    assert extra["grass"][settled].any()  # the lapses took the car off the road
    assert (road == extra["grass"])[settled].mean() > 0.9  # the frame says so, as the simulator does
    weights = drift_weights(frames, torch.from_numpy(road), 10).numpy()
    onsets = np.flatnonzero(settled[1:] & road[1:] & ~road[:-1]) + 1
    assert len(onsets)
    for t in onsets:
        assert (weights[t - 10 : t] == 0).all() and weights[t] == 1  # the drift drops, the way back stays


def test_labels_shift_and_smooth_within_each_episode():
    frames = TensorDict(
        {
            "action": torch.tensor([[1.0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0], [-1, 0, 0], [-1, 0, 0]]),
            "episode": torch.tensor([0, 0, 0, 0, 1, 1]),
            "step": torch.tensor([0, 1, 2, 3, 0, 1]),
        },
        batch_size=[6],
    )
    assert shift_labels(frames, 1)[:, 0].tolist() == [0, 1, 0, 0, -1, -1]  # never the next episode's keys
    smooth = smooth_labels(frames, frames["action"], 3)[:, 0]
    assert torch.allclose(smooth, torch.tensor([0.5, 2 / 3, 1 / 3, 0.5, -1, -1]))
    same, report = apply_keys(frames, torch.zeros(6, 96, 96, 3, dtype=torch.uint8), {})
    assert torch.equal(same["action"], frames["action"]) and report == {}


def test_channels_last_is_the_same_function():
    torch.manual_seed(0)
    plain = ConvPolicyNet(1, 9)
    fast = ConvPolicyNet(1, 9, channels_last=True)
    fast.load_state_dict(plain.state_dict())
    x = torch.rand(5, 1, 96, 96)
    assert torch.allclose(plain(x), fast(x), atol=1e-5)


def test_teacher_is_a_person_only_with_a_person_section(expert_cfg):
    assert isinstance(make_teacher(expert_cfg), ScriptedExpert)
    assert isinstance(make_teacher(person_cfg()), SimulatedPerson)
    for bad, key in (({"reaction_delay": -1}, "reaction_delay"), ({"gas_key": 2}, "gas_key"), ({"typo": 1}, "typo")):
        with pytest.raises(ConfigError, match=key):
            make_teacher({**expert_cfg, "person": bad})


def test_teach_checks_who_drives():
    with pytest.raises(ConfigError, match="expert=person"):
        validate_command("teach", compose_config("teach", ["teacher=person", "window=false"]))
    with pytest.raises(ConfigError, match="mode=record"):
        validate_command(
            "teach", compose_config("teach", ["teacher=person", "expert=person", "mode=correct", "run_dir=x"])
        )
    validate_command("teach", compose_config("teach", ["teacher=person", "expert=person", "window=false"]))


def test_make_teach_records_a_person_headless(tmp_path):
    """`teach teacher=person window=false`: a human store with seeds and rewards, and its course folder."""
    store, folder = tmp_path / "person", tmp_path / "course"
    done = subprocess.run(
        [sys.executable, "-m", "carbc.teach", "teacher=person", "expert=person", "window=false", "runs=2",
         "seed=1000000000", "max_steps=60", f"store={store}", f"export_folder={folder}",
         f"hydra.run.dir={tmp_path / 'hydra'}"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    saved = DemoStore.load(store)
    assert saved.manifest["source"] == "human" and saved.manifest["seeds"] == [1000000000, 1000000001]
    assert len(saved) == 120 and len(list(folder.glob("action_*.npy"))) == 120
    again, _, _ = drive_person(person_cfg(), [1000000000], 60)
    assert torch.equal(saved.frames["action"][:60], again["action"])  # the same person, the same keys
