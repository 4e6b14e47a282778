"""``make improve``: the reward filter, the exploration noise, and whole short improvement runs on the real env."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from carbc.config import compose_config
from carbc.config.schema import validate_group
from carbc.demos.store import DemoStore
from carbc.evaluation.episodes import ExpertSpec, run_episode
from carbc.improve import explore_round, exploring_drives, kept_windows, noise_seed, round_config
from carbc.improvement.exploration import ExplorationNoise, NoisyRunSpec, noisy_step, noisy_window
from carbc.improvement.ppo import make_collector, make_ppo, ppo_batches
from carbc.improvement.segments import faster_segments, road_progress, stalls, steady_windows, steps_to_cover
from carbc.learning.buffers import make_training_data
from carbc.learning.checkpoints import CHECKPOINT, read_checkpoint
from carbc.learning.policy import RunSpec, load_driver, make_policy
from carbc.sim.env import make_env
from tests.tiny import train_tiny

TILE = 1000 / 300  # a tile's reward on a 300-tile track


def _drive(tiles_per_step: list[float], tile: float = TILE) -> np.ndarray:
    """Rewards of a drive that touches ``tiles_per_step[t]`` new tiles at step t (each frame costs 0.1)."""
    return np.array([tile * n - 0.1 for n in tiles_per_step])


# ---------------------------------------------------------------------------------------------- the filter
def test_road_progress_is_the_tile_reward_earned_so_far():
    rewards = _drive([0, 1, 0, 2])
    assert road_progress(rewards) == pytest.approx([0, 0, TILE, TILE, 3 * TILE])
    off = np.append(rewards, -100.0)  # leaving the playfield earns nothing
    assert road_progress(off)[-1] == pytest.approx(3 * TILE)


def test_steps_to_cover_counts_the_frames_between_two_progress_values():
    progress = road_progress(_drive([1, 0, 0, 1, 0, 1]))  # tiles at steps 0, 3, 5
    assert steps_to_cover(progress, TILE, 3 * TILE) == 5  # from after step 0 to after step 5
    assert steps_to_cover(progress, 0.0, TILE) == 1
    assert math.isinf(steps_to_cover(progress, TILE, 4 * TILE))  # never got that far


def test_a_window_is_kept_when_it_covers_the_road_in_fewer_frames():
    clean = _drive([1, 0] * 60)  # a tile every other step
    fast = _drive([1] * 20 + [1, 0] * 20 + [0, 0, 0, 1] * 10)  # twice as fast, then as fast, then half
    kept = faster_segments(fast, clean, length=10, margin=0.05)
    assert kept == [(0, 20)]  # the two fast windows, merged; the equal and the slow ones dropped
    ahead = _drive([1] * 30)  # beyond the clean drive's last tile: how fast it would have been is unknown
    assert faster_segments(ahead, _drive([1, 0] * 10), length=10, margin=0.0) == [(0, 10)]


def test_a_drive_is_never_kept_against_itself_and_slower_stretches_never():
    clean = _drive([1, 0] * 40)
    assert faster_segments(clean, clean, length=10, margin=0.01) == []
    stalled = _drive([1, 0] * 20 + [0] * 30 + [1, 0] * 20)  # stands from step 40 to 70
    assert faster_segments(stalled, stalled, length=10, margin=0.01) == []  # nor after standing still
    slow = _drive([1, 0, 0, 0] * 20)
    assert faster_segments(slow, clean, length=10, margin=0.0) == []


def test_windows_that_earn_nothing_or_leave_the_playfield_are_dropped():
    clean = _drive([0, 0, 0, 1] * 20)
    stands = _drive([0] * 80)
    assert faster_segments(stands, clean, length=10, margin=0.0) == []
    leaves = _drive([1] * 15 + [0] * 5)
    leaves[14] = -100.0  # the step that leaves the playfield (its tile not earned)
    assert faster_segments(leaves, clean, length=10, margin=0.0) == [(0, 10)]


def test_a_fast_window_before_leaving_the_road_is_dropped_with_a_horizon():
    clean = _drive([1, 0] * 60)
    reckless = _drive([1] * 20 + [0] * 30)  # fast, then stuck on the grass
    assert faster_segments(reckless, clean, length=10, margin=0.0) == [(0, 20)]
    assert faster_segments(reckless, clean, length=10, margin=0.0, horizon=20) == [(0, 10)]  # 0-30 still faster
    assert faster_segments(reckless, clean, length=10, margin=0.0, horizon=40) == []
    reckless[25] = -100.0  # leaves the playfield within the horizon
    assert faster_segments(reckless, clean, length=10, margin=0.0, horizon=10) == [(0, 10)]


def test_the_filter_keeps_the_faster_of_two_real_drives_of_one_track(env_cfg, expert_cfg):
    """The expert against itself held to a low speed on the same seed: its stretches beat the slow drive's."""
    seed, steps = 700100, 200
    slow_cfg = {**expert_cfg, "max_speed": 35.0, "lateral_accel": 80.0}
    fast = run_episode((ExpertSpec(env_cfg, expert_cfg), seed, steps, ("reward",))).trace["reward"]
    slow = run_episode((ExpertSpec(env_cfg, slow_cfg), seed, 3 * steps, ("reward",))).trace["reward"]
    assert road_progress(slow)[-1] > road_progress(fast)[-1]  # the slow drive covers the fast one's road
    kept = faster_segments(fast, slow, length=50, margin=0.05)
    assert sum(stop - start for start, stop in kept) >= 150  # most of the fast drive is faster
    assert faster_segments(slow[:steps], fast, length=50, margin=0.05) == []


# ---------------------------------------------------------------------------------------------- the noise
def _constant(action):
    def policy(td):
        td.set("action", torch.tensor(action, dtype=torch.float32))
        return td

    return policy


def _actions(noise: dict, seed: int, action=(0.0, 0.5, 0.2), steps: int = 200) -> np.ndarray:
    policy = ExplorationNoise(_constant(action), noise, seed)
    return np.stack([policy(TensorDict())["action"].numpy() for _ in range(steps)])


def test_exploration_noise_is_seeded_bounded_and_moves_the_pedals_against_each_other():
    noise = {"steer": 0.3, "pedal": 0.4, "correlation": 0.9}
    a, b, c = _actions(noise, 1), _actions(noise, 1), _actions(noise, 2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert (a[:, 0] >= -1).all() and (a[:, 0] <= 1).all() and (a[:, 1:] >= 0).all() and (a[:, 1:] <= 1).all()
    inside = (a[:, 1] > 0) & (a[:, 1] < 1) & (a[:, 2] > 0) & (a[:, 2] < 1)  # neither pedal clipped
    assert inside.sum() > 20
    np.testing.assert_allclose((a[:, 1] - 0.5)[inside], -(a[:, 2] - 0.2)[inside], atol=1e-6)
    assert np.corrcoef(a[:-1, 0], a[1:, 0])[0, 1] > 0.6  # slow drifts, not jitter


def test_pressing_on_never_brakes_harder_nor_gives_less_gas_than_the_policy():
    policy = (0.0, 0.5, 0.4)
    a = _actions({"steer": 0.0, "pedal": 0.3, "correlation": 0.9, "press_on": True}, 4, policy)
    assert (a[:, 0] == 0).all() and (a[:, 1] >= 0.5).all() and (a[:, 2] <= np.float32(0.4)).all()
    assert (a[:, 1] > 0.55).mean() > 0.3  # and it does press on


def test_exploration_noise_of_zero_is_the_policy_itself():
    quiet = _actions({"steer": 0.0, "pedal": 0.0, "correlation": 0.5}, 3)
    assert np.array_equal(quiet, np.tile(np.float32([0.0, 0.5, 0.2]), (200, 1)))


def test_pulsed_noise_leaves_the_policy_alone_between_pulses():
    noise = {"steer": 0.3, "pedal": 0.3, "correlation": 0.9, "pulse": 3, "pause": 4}
    assert [noisy_step(noise, 0, t) for t in range(9)] == [False] * 4 + [True] * 3 + [False] * 2
    assert not noisy_step(noise, 10, 6) and noisy_step(noise, 10, 14)  # the pulses count from the start
    assert noisy_window(noise, 0, 2, 5) and not noisy_window(noise, 0, 7, 11)
    a = _actions(noise, 1)
    pulsed = np.array([noisy_step(noise, 0, t) for t in range(len(a))])
    assert np.array_equal(a[~pulsed], np.tile(np.float32([0.0, 0.5, 0.2]), ((~pulsed).sum(), 1)))
    assert (a[pulsed] != np.float32([0.0, 0.5, 0.2])).any(axis=1).all()
    always = _actions({**noise, "pulse": None}, 1)
    assert np.array_equal(always, _actions({"steer": 0.3, "pedal": 0.3, "correlation": 0.9}, 1))


# ---------------------------------------------------------------------------------------------- whole runs
TINY_IMPROVE = [
    "improve.rounds=2",
    "improve.episodes=1",
    "improve.max_steps=80",
    "improve.segment=10",
    "improve.margin=0.0",
    "improve.steps_per_round=4",
    "improve.noise.pedal=0.5",
    "improve.noise.steer=0.1",
    "improve.noise.press_on=false",  # a barely trained policy: noise both ways finds faster stretches
    "improve.horizon=0",
    "improve.segment_weight=2",
]
TINY_WEIGHT = 2.0
TINY_PROTOCOL = ["protocol.name=tiny", "protocol.seeds=[1000]", "protocol.max_steps=10", "workers=1"]


@pytest.fixture(scope="module")
def learner_run(store_path, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("learner")
    train_tiny(store_path, run)
    return run


def _improve(learner: Path, run_dir: Path, *extra: str, wait: bool = True, method: list[str] = TINY_IMPROVE):
    command = [
        sys.executable,
        "-m",
        "carbc.improve",
        f"run_dir={learner}",
        f"hydra.run.dir={run_dir}",
        f"paths.root_dir='{run_dir.parent}'",
        *method,
        *TINY_PROTOCOL,
        *extra,
    ]
    if not wait:
        return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    return subprocess.run(command, check=False, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def improved(learner_run, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("improve") / "run"
    done = _improve(learner_run, run_dir)
    assert done.returncode == 0, done.stderr[-3000:]
    return run_dir


def test_an_improvement_run_logs_its_returns_and_rebuilds_its_policy_alone(improved, learner_run):
    record = json.loads((improved / "improve.json").read_text())
    assert [r["round"] for r in record["rounds"]] == [0, 1, 2]
    assert record["parent"] == str(learner_run.resolve())
    for r in record["rounds"][1:]:
        assert math.isfinite(r["policy_return"]) and math.isfinite(r["noisy_return"])
        # the tiny protocol's one seed: the gain over round 0 is the scores' difference
        assert r["gain"]["mean"] == pytest.approx(r["score"] - record["rounds"][0]["score"], abs=1e-6)
        assert r["gain"]["episodes"] == 1 and r["gain"]["stderr"] is None
        assert r["env_steps"] >= 2 * 1 + 1  # its own drive, the exploring one, the validation episode
    final = record["rounds"][record["final_round"]]
    summary = json.loads((improved / "summary.json").read_text())
    assert summary["score"] == final["score"] and summary["parent"] == record["parent"]
    # the run directory drives alone, and scores what the record says
    episode = run_episode((RunSpec(str(improved)), 1000, 10, ()))
    assert episode.score.reward == pytest.approx(final["score"], abs=1e-4)
    assert load_driver(improved).act(np.zeros((96, 96, 3), np.uint8)).shape == (3,)
    assert (improved / "plots" / "improve.png").stat().st_size > 0
    assert json.loads((improved / "eval" / "tiny.json").read_text())["summary"]["mean"] == final["score"]


def test_each_round_fine_tunes_the_previous_one_on_its_kept_segments(improved, learner_run):
    record = json.loads((improved / "improve.json").read_text())
    for index in (1, 2):
        cfg = read_checkpoint(improved / f"round_{index}")["config"]
        previous = learner_run if index == 1 else improved / f"round_{index - 1}"
        assert cfg["train"]["init_from"] == str(previous / CHECKPOINT)
        assert cfg["train"]["steps"] == 4 and cfg["data"]["own_weight"] == TINY_WEIGHT
        stores = [Path(s) for s in cfg["data"]["own_stores"]]
        assert stores == sorted((improved / "data").glob("segments_*"))[: len(stores)]
        kept = sum(len(DemoStore.load(s)) for s in stores if s.name == f"segments_{index}")
        assert kept == record["rounds"][index]["segment_steps"]
    assert sum(r["segment_steps"] for r in record["rounds"]) > 0  # the tiny run kept something to learn from


def test_each_exploring_try_of_a_track_is_its_own_drive_judged_against_the_one_noise_free_drive(learner_run):
    """``improve.tries``: more exploring drives of one track, each with its own noise; the first as with one try."""

    def explore(tries: int) -> dict:
        overrides = [*TINY_IMPROVE, "improve.max_steps=100", f"improve.tries={tries}"]
        improve = validate_group("improve", compose_config("improve", overrides).improve)
        return explore_round(learner_run, improve, [700200], 1, 1)

    one, three = explore(1), explore(3)
    assert three["env_steps"] == one["env_steps"] + 2 * 100  # two more exploring drives of 100 steps
    assert three["policy_return"] == one["policy_return"]  # one noise-free drive for the three tries
    others = 3 * three["noisy_return"] - one["noisy_return"]  # the second and third tries' returns together
    assert others != pytest.approx(2 * one["noisy_return"], abs=1e-3)  # other noise, other drives
    # the first try's kept stretches are the one try's, the others' come after them
    first = one["segments"]
    assert first, "the tiny learner kept nothing to compare"
    assert len(three["segments"]) >= len(first) and three["kept_steps"] >= one["kept_steps"]
    for a, b in zip(first, three["segments"][: len(first)], strict=True):
        assert torch.equal(a["action"], b["action"])


def test_stalls_are_where_a_drive_falls_below_its_usual_pace():
    pace = np.full(400, 0.9)  # a tile's 1.0 a step, less the frame's 0.1
    pace[160:230] = -0.1  # off the road from step 160 to 230
    pace[330:] = -0.1  # and from 330 on
    assert stalls(pace, 50, 0.5, 3) == [150, 350]  # 150-200 earns 10, 350-400 nothing: the mean 32.5
    assert stalls(pace, 50, 0.5, 1) == [150]
    pace[:50] = -0.1  # the standing start is not a stall
    assert stalls(pace, 50, 0.5, 3) == [150, 350]
    assert stalls(np.full(400, 0.9), 50, 0.5, 3) == []
    assert stalls(pace[:90], 50, 0.5, 3) == []  # one whole window: no pace to fall below


def test_steady_windows_are_the_drives_usual_pace_with_no_stall_soon_after():
    pace = np.full(400, 0.9)
    pace[160:230] = -0.1  # off the road from step 160 to 230 (windows 150-200 and 200-250 earn 10 and 20)
    pace[330:] = -0.1  # and from 330 on
    assert steady_windows(pace, 50, 0.5, 0) == [(0, 150), (200, 350)]  # the mean 30.6: 20 is steady, 10 not
    assert steady_windows(pace, 50, 0.5, 1) == [(0, 100), (200, 300)]  # nor the window before each stall
    assert steady_windows(np.full(400, 0.9), 50, 0.5, 1) == [(0, 350)]  # the last: what came after is unknown
    crash = np.full(400, 0.9)
    crash[-1] = -100.0  # off the playfield at the end
    assert steady_windows(crash, 50, 0.5, 1) == [(0, 300)]
    assert steady_windows(pace[:40], 50, 0.5, 0) == []  # no whole window


def test_an_anchored_round_trains_on_the_learners_own_steady_driving_as_driven(learner_run, tmp_path):
    """``improve.anchor``: the noise-free drive's steady stretches, its own frames and actions, of their own weight."""
    anchor = "improve.anchor={weight:0.5,slow:0.5,lead:1}"
    improve = validate_group("improve", compose_config("improve", [*TINY_IMPROVE, anchor]).improve)
    seed = 700200
    own = run_episode((RunSpec(str(learner_run)), seed, 80, ("pixels", "action", "reward")))
    windows = steady_windows(own.trace["reward"], 10, 0.5, 1)
    assert windows and sum(b - a for a, b in windows) < 80, "the tiny learner's drive has no stall to leave out"
    explored = explore_round(learner_run, improve, [seed], 1, 1)
    assert [len(e) for e in explored["anchor"]] == [b - a for a, b in windows]
    for (a, b), episode in zip(windows, explored["anchor"], strict=True):
        assert torch.equal(episode["action"], torch.as_tensor(own.trace["action"][a:b]))
        assert torch.equal(episode["pixels"], torch.as_tensor(own.trace["pixels"][a:b]))
    assert explored["segments"], "the tiny learner kept no faster stretch"
    kept = DemoStore.write(tmp_path / "segments_1", explored["segments"]).path
    steady = DemoStore.write(tmp_path / "anchor_1", explored["anchor"]).path
    base = read_checkpoint(learner_run)["config"]
    cfg = round_config(base, improve, {"name": "tiny"}, 1, learner_run / CHECKPOINT, [kept], steady)
    assert list(cfg.data.own_stores) == [str(kept), str(steady)]
    assert list(cfg.data.own_weight) == [TINY_WEIGHT, 0.5]
    assert round_config(base, improve, {}, 1, learner_run / CHECKPOINT, [kept]).data.own_weight == TINY_WEIGHT
    stores = [DemoStore.load(base["data"]["store"]), DemoStore.load(kept), DemoStore.load(steady)]
    data = make_training_data(cfg, stores, make_policy(cfg), torch.Generator().manual_seed(0))
    rows = data.buffer.storage[:]  # each row's frame: the demonstrations', then the kept ones', then the anchor's
    taught, first_anchor = len(stores[0]), len(stores[0]) + len(stores[1])
    own = rows["source"] >= taught
    assert torch.all(rows["sample_weight"][own & (rows["source"] < first_anchor)] == TINY_WEIGHT)
    assert torch.all(rows["sample_weight"][rows["source"] >= first_anchor] == 0.5)
    assert int((rows["source"] >= first_anchor).sum()) >= len(stores[2])  # every anchor frame trains


def test_a_branch_drives_as_the_noise_free_drive_until_shortly_before_its_stall(learner_run):
    """``improve.branch``: each exploring drive is the noise-free one up to its branching point, then explores."""
    overrides = [*TINY_IMPROVE, "improve.tries=2", "improve.branch={lead:5,length:30,stalls:2,slow:1.0}"]
    improve = validate_group("improve", compose_config("improve", overrides).improve)
    seed = 700200
    own = run_episode((RunSpec(str(learner_run)), seed, 80, ("action", "reward")))
    drives = exploring_drives(improve, {seed: own.trace["reward"]})
    branching = [max(0, stall - 5) for stall in stalls(own.trace["reward"], 10, 1.0, 2)]
    assert branching, "the tiny learner's drive has no window below its mean"
    assert drives == [(seed, k, start, min(80, start + 30)) for start in branching for k in range(2)]
    _, k, start, steps = drives[-1]
    assert start > 0
    spec = NoisyRunSpec(str(learner_run), improve.noise.values(), noise_seed(seed, 1, k, start), start)
    branch = run_episode((spec, seed, steps, ("action", "reward")))
    assert branch.score.steps == steps
    assert np.array_equal(branch.trace["action"][:start], own.trace["action"][:start])  # the same drive ...
    assert not np.allclose(branch.trace["action"][start:], own.trace["action"][start:steps])  # ... then its own
    explored = explore_round(learner_run, improve, [seed], 1, 1)
    assert explored["drives"] == len(drives)
    assert explored["env_steps"] == own.score.steps + sum(s for *_, s in drives)


def test_pulsed_exploring_drives_keep_only_the_windows_a_pulse_drove():
    """``improve.noise.pulse/pause``: the stretches between pulses are the policy's own actions, never kept."""

    def settings(*extra: str):
        overrides = [*TINY_IMPROVE, "improve.max_steps=80", *extra]
        return validate_group("improve", compose_config("improve", overrides).improve)

    fast, clean = _drive([1] * 80), _drive([1, 0] * 80)  # every window twice as fast
    pulsed = settings("improve.noise.pulse=10", "improve.noise.pause=10")
    assert kept_windows(settings(), (7, 0, 0, 80), fast, clean) == [(0, 80)]
    assert kept_windows(pulsed, (7, 0, 0, 80), fast, clean) == [(10, 20), (30, 40), (50, 60), (70, 80)]
    # a branch from step 20, cut at 60: its pulses 30-39 and 50-59; the last one's horizon not driven
    branch = settings("improve.noise.pulse=10", "improve.noise.pause=10", "improve.horizon=10")
    assert kept_windows(branch, (7, 0, 20, 60), fast[:60], clean) == [(30, 40)]
    assert kept_windows(settings("improve.horizon=10"), (7, 0, 20, 60), fast[:60], clean) == [(20, 50)]


def test_a_parent_from_before_a_seed_range_existed_improves(learner_run, tmp_path):
    """A run trained before ``seeds.improve`` existed: its rounds train with today's range."""
    import shutil

    from carbc.learning.checkpoints import save_checkpoint

    older = tmp_path / "older"
    shutil.copytree(learner_run, older)
    state = torch.load(older / CHECKPOINT, weights_only=True)
    del state["config"]["seeds"]["improve"]
    save_checkpoint(older / CHECKPOINT, state)
    done = _improve(older, tmp_path / "improved", "improve.rounds=1")
    assert done.returncode == 0, done.stderr[-2000:]
    cfg = read_checkpoint(tmp_path / "improved" / "round_1")["config"]
    assert cfg["seeds"]["improve"] == {"first": 900000, "count": 100000}


@pytest.mark.slow
def test_resume_after_a_kill_gives_the_uninterrupted_run(improved, learner_run, tmp_path):
    run_dir = tmp_path / "run"
    process = _improve(learner_run, run_dir, wait=False)
    deadline = time.monotonic() + 300
    while not (run_dir / "round_1" / "summary.json").is_file():  # round 1 is done: kill during round 2
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert not (run_dir / CHECKPOINT).exists()
    done = _improve(learner_run, run_dir, "resume=true")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "resuming" in done.stdout
    ours = read_checkpoint(run_dir)["network"]
    theirs = read_checkpoint(improved)["network"]
    assert all(torch.equal(ours[k], theirs[k]) for k in theirs)
    strip = ("seconds",)
    rounds = [
        {k: v for k, v in r.items() if k not in strip}
        for r in json.loads((run_dir / "improve.json").read_text())["rounds"]
    ]
    expected = [
        {k: v for k, v in r.items() if k not in strip}
        for r in json.loads((improved / "improve.json").read_text())["rounds"]
    ]
    assert rounds == expected


def test_bad_improve_settings_are_one_error_line(tmp_path, learner_run):
    done = _improve(learner_run, tmp_path / "run", "improve.margin=1.5")
    assert done.returncode == 2 and done.stderr.strip().splitlines()[-1].startswith("error: improve.margin=1.5")
    done = _improve(tmp_path / "nothing", tmp_path / "run2")
    assert done.returncode == 2 and "nothing does not exist; give run_dir=" in done.stderr
    assert not (tmp_path / "run2" / "improve.json").exists()
    moved = tmp_path / "moved"  # a parent whose demonstrations are gone: refused before round 0 drives
    moved.mkdir()
    checkpoint = read_checkpoint(learner_run)
    checkpoint["config"]["data"]["store"] = str(tmp_path / "gone")
    torch.save(checkpoint, moved / CHECKPOINT)
    done = _improve(moved, tmp_path / "run3")
    assert done.returncode == 2 and "gone is not a demonstration store" in done.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "run3" / "improve.json").exists() and not (tmp_path / "run3" / "round_0").exists()
    assert compose_config("improve").improve.method == "self_imitation"


# ---------------------------------------------------------------------------------------------- PPO
TINY_PPO = [
    "improve=ppo",
    "improve.envs_per_worker=2",
    "improve.frames_per_round=120",
    "improve.frames_per_batch=60",
    "improve.minibatch=30",
    "improve.epochs=2",
    "improve.critic_warmup=0",
]


@pytest.fixture(scope="module")
def short_learner(store_path, tmp_path_factory) -> Path:
    """A tiny run whose episodes end after 25 steps, so that a short collection finishes some."""
    run = tmp_path_factory.mktemp("short")
    train_tiny(store_path, run, "env.max_steps=25")
    return run


class _Recording:
    """A collector that keeps a copy of every batch it hands out (as collected, before any training)."""

    def __init__(self, collector):
        self.collector, self.batches = collector, []

    def __iter__(self):
        for batch in self.collector:
            self.batches.append(batch.clone())
            yield batch

    def update_policy_weights_(self):
        self.collector.update_policy_weights_()

    def shutdown(self):
        self.collector.shutdown()


def _ppo_training(learner: Path, bc_coeff: float, batches: int = 2) -> tuple[float, float]:
    """The cloning loss on a fixed batch of the run's demonstrations before and after PPO on the real env."""
    base = read_checkpoint(learner)["config"]
    overrides = [*TINY_PPO, f"improve.bc_coeff={bc_coeff}", "improve.bc_decay=1.0", "improve.lr=3e-3"]
    improve = validate_group("improve", compose_config("improve", overrides).improve)
    train_cfg = OmegaConf.create(base)
    train_cfg.train.init_from = str(learner)
    torch.manual_seed(0)
    policy = make_policy(train_cfg)
    policy.network.eval()
    parts = make_ppo(policy, base, improve)
    generator = torch.Generator().manual_seed(0)
    demonstrations = make_training_data(train_cfg, [DemoStore.load(base["data"]["store"])], policy, generator).buffer
    fixed = demonstrations.sample()
    with torch.no_grad():
        before = float(parts.cloning(fixed)[parts.cloning.loss_key])
    optimizer = torch.optim.Adam(list(parts.parameters()), lr=improve.lr)
    collector = _Recording(make_collector(parts, base["env"], improve, 1, batches * improve.frames_per_batch))
    try:
        infos = list(ppo_batches(parts, collector, improve, optimizer, demonstrations.sample, 0, generator))
    finally:
        collector.shutdown()
    assert len(infos) == batches and all(i["frames"] == improve.frames_per_batch for i in infos)
    # 25-step episodes end within the first 30 steps of each of the 2 envs: the return logged is the env's own sum
    first = collector.batches[0].reshape(-1)
    assert infos[0]["returns"][0] == pytest.approx(float(first["next", "reward"][:25].sum()), abs=1e-4)
    assert all(math.isfinite(i["loss_objective"]) and math.isfinite(i["loss_critic"]) for i in infos)
    with torch.no_grad():
        return before, float(parts.cloning(fixed)[parts.cloning.loss_key])


def test_the_cloning_term_keeps_the_policy_near_its_demonstrations(short_learner):
    start, with_term = _ppo_training(short_learner, bc_coeff=10.0)
    same_start, without = _ppo_training(short_learner, bc_coeff=0.0)
    assert start == same_start
    assert with_term < start and with_term < without


def test_the_collectors_sampler_is_the_actors_distribution(short_learner):
    """The collectors' one-call sampler: the actor's mean, its density, and the codec's squashing."""
    base = read_checkpoint(short_learner)["config"]
    improve = validate_group("improve", compose_config("improve", [*TINY_PPO, "improve.init_std=0.3"]).improve)
    policy = make_policy(OmegaConf.create(base))
    policy.network.eval()
    parts = make_ppo(policy, base, improve)
    env = make_env(base["env"])
    state = env.reset(seed=1000).expand(4096).clone()  # one real observation, drawn 4096 times
    env.close()
    with torch.no_grad():
        drawn = parts.collect_policy(state.clone())
        actor = parts.actor(state.clone())
        density = parts.actor.get_dist(state.clone())
    torch.testing.assert_close(drawn["raw_action_log_prob"], density.log_prob(drawn["raw_action"]))
    torch.testing.assert_close(drawn["action"], policy.codec.scores_to_action(drawn["raw_action"]))
    deviation = drawn["raw_action"] - actor["loc"]
    torch.testing.assert_close(deviation.mean(0), torch.zeros(3), atol=0.03, rtol=0)
    torch.testing.assert_close(deviation.std(0), torch.full((3,), 0.3), atol=0.03, rtol=0)


def test_ppo_refuses_a_head_it_has_no_gaussian_for(store_path, tmp_path):
    run = tmp_path / "classes"
    train_tiny(store_path, run, "head=classification")
    base = read_checkpoint(run)["config"]
    improve = validate_group("improve", compose_config("improve", TINY_PPO).improve)
    policy = make_policy(OmegaConf.create(base))
    with pytest.raises(ValueError, match="improve=ppo fine-tunes a regression head's policy"):
        make_ppo(policy, base, improve)


def test_a_ppo_run_logs_its_returns_rebuilds_alone_and_resumes_on_fresh_tracks(short_learner, tmp_path):
    run_dir = tmp_path / "ppo"
    done = _improve(short_learner, run_dir, "improve.rounds=1", "improve.final=last", method=TINY_PPO)
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads((run_dir / "improve.json").read_text())
    last = record["rounds"][-1]
    assert record["method"] == "ppo" and last["round"] == 1 and record["final_round"] == 1
    assert last["episodes"] >= 2 and math.isfinite(last["policy_return"])
    assert last["env_steps"] == 120 + 10  # the round's frames (2 batches, 2 envs x 30 steps) and its validation
    weights, parent = read_checkpoint(run_dir)["network"], read_checkpoint(short_learner)["network"]
    assert any(not torch.equal(weights[k], parent[k]) for k in parent)  # it trained
    assert all(torch.equal(weights[k], parent[k]) for k in parent if "running" in k)  # batch norm frozen
    assert run_episode((RunSpec(str(run_dir)), 1000, 10, ())).score.reward == pytest.approx(last["score"], abs=1e-4)
    # one more round, resumed from round 1's whole state, on episodes its first collector never drove
    done = _improve(short_learner, run_dir, "improve.rounds=2", "improve.final=last", "resume=true", method=TINY_PPO)
    assert done.returncode == 0, done.stderr[-3000:]
    rounds = json.loads((run_dir / "improve.json").read_text())["rounds"]
    assert [r["round"] for r in rounds] == [0, 1, 2]
    assert rounds[1]["collector_seed"] == record["improve"]["first_seed"]
    assert rounds[2]["collector_seed"] == rounds[1]["collector_seed"] + 2 * 2  # past 2 batches of 2 envs' seeds
    state = torch.load(run_dir / "round_1" / "ppo_state.pt", weights_only=True)
    resumed = torch.load(run_dir / "round_2" / "ppo_state.pt", weights_only=True)
    assert state["batches"] == 2 and resumed["batches"] == 4
    assert any(not torch.equal(resumed["critic"][k], state["critic"][k]) for k in state["critic"])
    assert any(not torch.equal(resumed["network"][k], state["network"][k]) for k in state["network"])


@pytest.mark.slow
def test_the_ray_collector_is_one_config_switch(short_learner, tmp_path):
    """``improve.collector=ray``: TorchRL's RayCollector on a local Ray cluster, the same run otherwise."""
    pytest.importorskip("ray", reason="improve.collector=ray needs ray: pip install -e '.[cluster]'")
    run_dir = tmp_path / "ray"
    done = _improve(
        short_learner, run_dir, "improve.rounds=1", "improve.final=last", "improve.collector=ray", method=TINY_PPO
    )
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads((run_dir / "improve.json").read_text())
    assert record["improve"]["collector"] == "ray" and record["rounds"][-1]["env_steps"] == 120 + 10
    weights, parent = read_checkpoint(run_dir)["network"], read_checkpoint(short_learner)["network"]
    assert any(not torch.equal(weights[k], parent[k]) for k in parent)  # it trained on what Ray collected


def test_a_resumed_run_may_change_how_long_it_goes_not_how_it_improves(improved, tmp_path):
    import shutil

    run_dir = tmp_path / "copy"
    shutil.copytree(improved, run_dir)
    other = _improve(
        Path(json.loads((improved / "improve.json").read_text())["parent"]),
        run_dir,
        "resume=true",
        "improve.margin=0.5",
    )
    assert other.returncode == 2 and "was started with other improve settings" in other.stderr
    # a run recorded before some settings existed resumes: it had their defaults
    file = run_dir / "improve.json"
    record = json.loads(file.read_text())
    for key in ("interpolate", "branch", "anchor"):
        del record["improve"][key]
    del record["improve"]["noise"]["pulse"], record["improve"]["noise"]["pause"]
    file.write_text(json.dumps(record))
    changed = _improve(Path(record["parent"]), run_dir, "resume=true", "improve.noise.pause=5")
    assert changed.returncode == 2 and "was started with other improve settings" in changed.stderr
    del record["improve"]["tries"]  # a setting with no default: the record cannot be read
    file.write_text(json.dumps(record))
    unreadable = _improve(Path(record["parent"]), run_dir, "resume=true")
    assert unreadable.returncode == 2 and "has no tries" in unreadable.stderr
    assert "cannot be resumed" in unreadable.stderr
    record["improve"]["tries"] = 1
    file.write_text(json.dumps(record))
    shorter = _improve(
        Path(json.loads((improved / "improve.json").read_text())["parent"]),
        run_dir,
        "resume=true",
        "improve.rounds=1",
        "improve.final=last",
    )
    assert shorter.returncode == 0, shorter.stderr[-2000:]
    record = json.loads((run_dir / "improve.json").read_text())
    assert len(record["rounds"]) == 3 and record["final_round"] == 2  # its rounds stay; the last is kept
    assert record["improve"]["final"] == "last"


def test_round_0_reuses_the_parents_score_on_the_same_checkpoint_and_only_then(improved, learner_run):
    """A second run from the same parent takes round 0 from the score cache, as does a run from a scored round."""
    first = json.loads((improved / "round_0" / "eval" / "tiny.json").read_text())
    again = _improve(learner_run, improved.parent / "again", "improve.budget_steps=1")  # round 0 alone
    assert again.returncode == 0, again.stderr[-2000:]
    assert "from the cache" in again.stdout
    second = json.loads((improved.parent / "again" / "round_0" / "eval" / "tiny.json").read_text())
    assert second["episodes"] == first["episodes"]
    (cache,) = [
        f
        for f in (improved.parent / "experiments" / "run_scores").glob("tiny-*.json")
        if f.read_text() and json.loads(f.read_text())["run_dir"] == str(learner_run)
    ]
    cache.write_text("{not json")  # a broken cache entry is scored again, and rewritten
    broken = _improve(learner_run, improved.parent / "broken", "improve.budget_steps=1")
    assert broken.returncode == 0 and "ignoring the" in broken.stderr and "from the cache" not in broken.stdout
    assert json.loads(cache.read_text())["episodes"] == first["episodes"]
    # a round's own score is kept too: a run from that round starts from it, not from the parent's
    other = _improve(improved / "round_1", improved.parent / "from_round_1", "improve.budget_steps=1")  # fine-tuned
    assert other.returncode == 0 and "from the cache" in other.stdout
    round_1 = json.loads((improved / "round_1" / "eval" / "tiny.json").read_text())["episodes"]
    from_round_1 = json.loads((improved.parent / "from_round_1" / "round_0" / "eval" / "tiny.json").read_text())
    assert from_round_1["episodes"] == round_1
    kept = {
        json.loads(f.read_text())["run_dir"] for f in (improved.parent / "experiments" / "run_scores").glob("tiny-*")
    }
    assert {str(improved / "round_1"), str(improved / "round_2")} <= kept  # each round's own entry
    empty = f"paths.score_cache={improved.parent / 'no_scores'}"  # none kept: round 0 drives
    fresh = _improve(improved / "round_1", improved.parent / "fresh_round_1", "improve.budget_steps=1", empty)
    assert fresh.returncode == 0 and "from the cache" not in fresh.stdout
    assert (
        json.loads((improved.parent / "fresh_round_1" / "round_0" / "eval" / "tiny.json").read_text())["episodes"]
        == round_1
    )
