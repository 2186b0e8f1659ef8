"""How the games copy: pickling rebuilds a fresh env, deep-copying snapshots the running one.

PettingZoo's way (``gymnasium.utils.EzPickle``): a pickled game unpickles as
a new env built from the same constructor arguments, with its own random
generator, so SuperSuit's vector copies (``concat_vec_envs_v1`` pickles the
env it is given) draw their own terrains and tracks. ``copy.deepcopy`` is a
snapshot instead: same world, bookkeeping and generator state, so the copy
steps like the original (racing: bit for bit; the lander's joints lose
pymunk's solver warm-start impulses in the copy, so its trajectory agrees to
rounding error, ~1e-14, and may drift apart later). The render window is
never copied.
"""

from __future__ import annotations

import copy
from typing import Any

from gymnasium.utils import EzPickle

from envs.rendering import FrameOutput


class CopyableGame(EzPickle):
    """Mixin for a game with ``render_mode``, ``metadata`` and an ``_output`` window (or None)."""

    render_mode: str | None
    metadata: dict[str, Any]
    _output: FrameOutput | None

    def __deepcopy__(self, memo: dict):
        clone = object.__new__(type(self))
        memo[id(self)] = clone
        for name, value in self.__dict__.items():
            if name != "_output":  # the copy opens its own window when it renders
                clone.__dict__[name] = copy.deepcopy(value, memo)
        clone._output = FrameOutput(self.render_mode, self.metadata["render_fps"]) if self.render_mode else None
        return clone
