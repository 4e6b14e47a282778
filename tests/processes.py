"""Real processes for the fault and concurrency tests: start them, pause them at a chosen point, wait for them.

The pause points are Hydra's own extension points, so the commands run unmodified:
:class:`PauseMidEpisode` is a Hydra callback (``+hydra.callbacks.pause._target_=...``)
that pauses the scripted expert inside a child ``python -m carbc.<command>``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from hydra.experimental.callback import Callback

from carbc.sim.expert import ScriptedExpert

REPO = Path(__file__).resolve().parents[1]
WAIT_S = 600  # generous: a stuck process fails the test, a slow machine does not


def pause(marker: Path, release: Path | None) -> None:
    """Say where we are (``marker``), then wait for ``release`` (forever without one: for the kill)."""
    marker.write_text(str(os.getpid()))
    while release is None or not release.exists():
        time.sleep(0.05)


class PauseMidEpisode(Callback):
    """A Hydra callback: the expert pauses (:func:`pause`) ``steps`` steps into collection.

    With ``after``, steps count only once that file exists (e.g. an episode's saved file:
    the pause is then inside the next episode). No pause when ``marker`` already exists:
    a re-run, or a process started after the paused one, goes straight through.
    """

    def __init__(self, marker: str, steps: int = 20, after: str | None = None, release: str | None = None):
        self.marker, self.steps = Path(marker), steps
        self.after = Path(after) if after else None
        self.release = Path(release) if release else None

    def on_job_start(self, config, **kwargs) -> None:
        if self.marker.exists():
            return
        act, calls = ScriptedExpert.act, 0

        def act_then_pause(expert, env):
            nonlocal calls
            calls += self.after is None or self.after.exists()
            if calls == self.steps:
                pause(self.marker, self.release)
            return act(expert, env)

        ScriptedExpert.act = act_then_pause


def start(module: str, args: list[str], log: Path) -> subprocess.Popen:
    """``python -m <module> <args>`` in the repository (so ``tests.*`` targets import), output to ``log``."""
    with open(log, "w") as out:
        return subprocess.Popen([sys.executable, "-m", module, *args], cwd=REPO, stdout=out, stderr=subprocess.STDOUT)


def wait_until(
    condition, processes: subprocess.Popen | list[subprocess.Popen], log: Path, timeout: float = WAIT_S
) -> None:
    """Poll ``condition()`` until true; fail if a process ends first or nothing happens for ``timeout``."""
    processes = processes if isinstance(processes, list) else [processes]
    deadline = time.monotonic() + timeout
    while not condition():
        for process in processes:
            assert process.poll() is None, f"exited {process.returncode} early:\n{log.read_text()[-3000:]}"
        assert time.monotonic() < deadline, f"still waiting:\n{log.read_text()[-3000:]}"
        time.sleep(0.05)
