"""Turning a game's pygame frame into what ``render()`` promises: an RGB array or a window.

pygame (pygame-ce, a core dependency) is imported only when something renders.
"""

from __future__ import annotations

import numpy as np


class FrameOutput:
    """``show(frame)``: an (H, W, 3) uint8 array for ``"rgb_array"``, a window updated at ``fps`` for ``"human"``."""

    def __init__(self, render_mode: str, fps: int):
        self.render_mode, self.fps = render_mode, fps
        self._screen = None
        self._clock = None

    def show(self, frame) -> np.ndarray | None:
        import pygame

        if self.render_mode == "rgb_array":
            return np.transpose(pygame.surfarray.array3d(frame), (1, 0, 2))
        if self._screen is None:
            pygame.init()
            pygame.display.init()
            self._screen = pygame.display.set_mode(frame.get_size())
            self._clock = pygame.time.Clock()
        pygame.event.pump()
        self._screen.blit(frame, (0, 0))
        pygame.display.flip()
        self._clock.tick(self.fps)
        return None

    def close(self) -> None:
        if self._screen is not None:
            import pygame

            pygame.display.quit()
            pygame.quit()
            self._screen = None
