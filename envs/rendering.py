"""Turning a game's pygame frame into what ``render()`` promises: an RGB array or a window.

pygame (pygame-ce, a core dependency) is imported only when something renders.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pygame


class FrameOutput:
    """``show(frame)``: an (H, W, 3) uint8 array for ``"rgb_array"``, a window updated at ``fps`` for ``"human"``.

    :param render_mode: ``"rgb_array"`` or ``"human"`` (any mode but ``"rgb_array"`` opens a window)
    :param fps: frames per second the window is held to (the game's ``render_fps``)
    """

    def __init__(self, render_mode: str, fps: float):
        self.render_mode, self.fps = render_mode, fps
        self._window: tuple[pygame.Surface, pygame.time.Clock] | None = None  # screen and clock, once shown

    def show(self, frame) -> np.ndarray | None:
        """Turn a drawn frame into the render output: an array (``rgb_array``) or a window refresh at ``fps``
        (``human``).

        :param frame: the drawn ``pygame.Surface``; the window opens at its size on the first frame
        :return: the (H, W, 3) uint8 array for ``rgb_array``, None for ``human``
        """
        import pygame  # deferred: rendering is optional, and pygame greets on import

        if self.render_mode == "rgb_array":
            return np.transpose(pygame.surfarray.array3d(frame), (1, 0, 2))
        if self._window is None:
            pygame.init()
            pygame.display.init()
            self._window = pygame.display.set_mode(frame.get_size()), pygame.time.Clock()
        screen, clock = self._window
        pygame.event.pump()
        screen.blit(frame, (0, 0))
        pygame.display.flip()
        clock.tick(self.fps)
        return None

    def close(self) -> None:
        """Close the window, if one was opened."""
        if self._window is not None:
            import pygame  # deferred: rendering is optional, and pygame greets on import

            pygame.display.quit()
            pygame.quit()
            self._window = None
