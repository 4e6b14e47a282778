"""A person at the wheel: the keyboard and the window's label around a :class:`~carbc.demos.session.DrivingSession`.

CarRacing-v3 opens in gymnasium's own pygame window (``render_mode="human"``); in
``correct`` mode the window's title and its top-left corner say who is driving. The
keys (:data:`CONTROLS`): the arrows drive while held (LEFT + RIGHT together cancel to 0),
TAB saves the current run and starts a new track, SPACE starts a new track (the current,
unsaved run is discarded), ESC quits (an unsaved run is discarded).

Keys are read from ``pygame.event.get()`` (KEYDOWN / KEYUP), not from
``pygame.key.get_pressed()``, so :class:`Teacher` runs headless with
``SDL_VIDEODRIVER=dummy`` and events injected with ``pygame.event.post``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pygame

from carbc.demos.session import DrivingSession

__all__ = ["BRAKE", "CONTROLS", "GAS", "STEER", "Teacher"]

STEER, GAS, BRAKE = 1.0, 0.5, 0.8
CONTROLS = {
    "LEFT": f"steer -{STEER} (held)",
    "RIGHT": f"steer +{STEER} (held)",
    "UP": f"gas {GAS} (held)",
    "DOWN": f"brake {BRAKE} (held)",
    "TAB": "save the run, new track",
    "SPACE": "new track, discard the run",
    "ESC": "quit (discards an unsaved run)",
}
_DRIVE_KEYS = (pygame.K_LEFT, pygame.K_RIGHT, pygame.K_UP, pygame.K_DOWN)


class Teacher(DrivingSession):
    """A :class:`~carbc.demos.session.DrivingSession` that reads the keyboard and labels the window.

    In record mode the held keys drive every step; in correct mode any held arrow key
    takes over from the policy, unless a scripted ``takeover`` decides instead. The
    keyboard is read whenever a person may press keys: a window, or a human teacher.
    The store's manifest records :data:`CONTROLS`.

    Args: those of :class:`~carbc.demos.session.DrivingSession`; ``env`` normally has
    ``render_mode="human"`` (:func:`~carbc.demos.session.make_teach_env`).
    """

    def _open_input(self) -> None:
        self.held: set[int] = set()
        self._font = None  # the window label's font, made on first use
        # The keyboard is read whenever a person may press keys: a window, or a human teacher.
        self.keyboard = self.takeover is None or getattr(self.env, "render_mode", None) == "human"
        if self.keyboard and not pygame.display.get_init():  # the event queue needs the video subsystem
            pygame.display.init()

    # ------------------------------------------------------------------ input
    def handle(self, event) -> None:
        """Apply one pygame event: held drive keys, TAB / SPACE / ESC, window close."""
        if event.type == pygame.KEYDOWN:
            if event.key in _DRIVE_KEYS:
                self.held.add(event.key)
            elif event.key == pygame.K_ESCAPE:
                self.quit = True
            elif event.key == pygame.K_SPACE:
                self.restart()
            elif event.key == pygame.K_TAB:
                self.save_run()
        elif event.type == pygame.KEYUP:
            self.held.discard(event.key)
        elif event.type == pygame.QUIT:
            self.quit = True
        elif event.type == pygame.WINDOWFOCUSLOST:  # key releases would be lost: nothing stays held
            self.held.clear()

    def poll(self) -> None:
        """Handle every pending pygame event."""
        for event in pygame.event.get():
            self.handle(event)

    def action(self) -> np.ndarray:
        """``[steer, gas, brake]`` from the held keys."""
        steer = STEER * ((pygame.K_RIGHT in self.held) - (pygame.K_LEFT in self.held))
        gas = GAS if pygame.K_UP in self.held else 0.0
        brake = BRAKE if pygame.K_DOWN in self.held else 0.0
        return np.array([steer, gas, brake], dtype=np.float32)

    def takeover_keys(self) -> np.ndarray | None:
        """The held keys' action while any arrow key is held (a person has the wheel), else None."""
        return self.action() if self.held else None

    # ------------------------------------------------------------------ window
    def _show(self) -> None:
        """Tell the person who drove the step just shown: the window's title, and a label in its corner."""
        surface = pygame.display.get_surface() if pygame.display.get_init() else None
        if surface is None:
            return
        title = f"carbc correct: {self.driving} driving"
        if pygame.display.get_caption()[:1] != (title,):
            pygame.display.set_caption(title)
        if not pygame.font.get_init():
            return
        if self._font is None:
            self._font = pygame.font.Font(None, 28)
        colour = (255, 255, 255) if self.driving == "policy" else (255, 200, 0)
        label = self._font.render(f"{self.driving} driving", True, colour, (0, 0, 0))
        surface.blit(label, (8, 8))
        pygame.display.update(label.get_rect(topleft=(8, 8)))

    def _pace(self, fps: int) -> Callable[[], object]:
        """In a window, wait after each step to keep ``fps`` steps per second."""
        clock = pygame.time.Clock()
        window = getattr(self.env, "render_mode", None) == "human"
        return (lambda: clock.tick(fps)) if window else super()._pace(fps)

    def _store_info(self) -> dict:
        return {**super()._store_info(), "controls": CONTROLS}

    def run(self, fps: int = 50) -> int:
        """Drive until the session ends (at ``fps`` steps per second in a window); returns the runs saved."""
        if self.keyboard:
            print("teach: " + ", ".join(f"{key} {what}" for key, what in CONTROLS.items()), flush=True)
        return super().run(fps)
