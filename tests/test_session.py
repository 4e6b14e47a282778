"""The headless driving session: what HG-DAgger's workers run, without carbc's keyboard window."""

from __future__ import annotations

import subprocess
import sys

from tests.tiny import train_tiny

# One HG-DAgger episode as its workers run it: the real env, a trained run driving, the expert
# taking over outside the corridor. gymnasium's CarRacing imports pygame to draw its frames, so
# what must stay out is carbc's window and keyboard (carbc.demos.keyboard) and any display.
SCRIPT = """
import sys

import carbc.dagger
from carbc.config import compose_config, group_dict

assert "pygame" not in sys.modules, "importing the headless session (through dagger) imported pygame"
cfg = compose_config("dagger")
job = (group_dict(cfg, "env"), group_dict(cfg, "expert"), group_dict(cfg, "gate"), sys.argv[1], 700950, 60)
saved = carbc.dagger.takeover_episode(job)
assert saved["lists"]["runs"][0]["steps"] == 60, saved["lists"]["runs"]
assert "carbc.demos.keyboard" not in sys.modules, "the headless episode imported carbc's keyboard window"
import pygame

assert not pygame.display.get_init(), "the headless episode opened a display"
"""


def test_an_hg_dagger_episode_runs_headless(store_path, tmp_path):
    train_tiny(store_path, tmp_path / "run")
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path / "run")], check=False, capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stderr[-3000:]
