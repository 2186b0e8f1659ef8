"""Reading the state of many Pymunk bodies in one call (shared by the games).

Attribute access costs about a microsecond per property per body; pymunk's
batch API reads every body of a space in one C call. Its rows follow the
space's internal order, which changes when bodies are added or removed, so
the reader maps rows by body id on its first read: the games add every body
when they build a world and remove none until the next one (the lander
parks its projectiles instead).

A reader pickles and deep-copies with its space (pymunk spaces do): the
batch buffer is C memory, so a copy gets a fresh one and maps its rows
again on its first read (the copied bodies have new ids).
"""

from __future__ import annotations

import numpy as np
import pymunk
from pymunk import batch

_FIELDS = (
    batch.BodyFields.BODY_ID
    | batch.BodyFields.POSITION
    | batch.BodyFields.VELOCITY
    | batch.BodyFields.ANGLE
    | batch.BodyFields.ANGULAR_VELOCITY
)
_LAYOUT = batch.get_body_layout(_FIELDS)
_STRIDE = _LAYOUT.float_stride
COLUMNS = (  # x, y, vx, vy, angle, omega within a row
    _LAYOUT[batch.BodyFields.POSITION][0],
    _LAYOUT[batch.BodyFields.POSITION][0] + 1,
    _LAYOUT[batch.BodyFields.VELOCITY][0],
    _LAYOUT[batch.BodyFields.VELOCITY][0] + 1,
    _LAYOUT[batch.BodyFields.ANGLE][0],
    _LAYOUT[batch.BodyFields.ANGULAR_VELOCITY][0],
)


class BodyReader:
    """``read()`` -> ``[x, y, vx, vy, angle, omega]`` of each of ``bodies`` (SI units, world frame).

    :param space: the pymunk space that holds ``bodies``; no body may be added to it or removed after the first read
    :param bodies: the bodies to read, in the order of :meth:`read`'s rows
    """

    def __init__(self, space: pymunk.Space, bodies: list[pymunk.Body]):
        self.space, self.bodies = space, bodies
        self.buffer = batch.Buffer()
        self._offsets: list[int] | None = None

    def __getstate__(self) -> dict:
        return {"space": self.space, "bodies": self.bodies}  # not the C buffer, nor offsets into it

    def __setstate__(self, state: dict) -> None:
        BodyReader.__init__(self, state["space"], state["bodies"])

    def rows(self) -> tuple[memoryview[float], list[int]]:
        """The fresh batch of every body's floats and where each of ``bodies`` starts in it.

        ``f[offset + COLUMNS[k]]`` is field k (x, y, vx, vy, angle, omega) of a
        body; the view is valid until the next call.
        """
        buf = self.buffer
        buf.clear()
        batch.get_space_bodies(self.space, _FIELDS, buf)
        if self._offsets is None:
            ids = np.frombuffer(buf.int_buf(), dtype=np.uintp).tolist()
            self._offsets = [ids.index(b.id) * _STRIDE for b in self.bodies]
        return memoryview(buf.float_buf()).cast("d"), self._offsets

    def read(self) -> list[list[float]]:
        """Every body's position, velocity, angle and angular velocity, in one batched read from pymunk."""
        f, offsets = self.rows()
        px, py, vx, vy, a, w = COLUMNS
        return [[f[o + px], f[o + py], f[o + vx], f[o + vy], f[o + a], f[o + w]] for o in offsets]
