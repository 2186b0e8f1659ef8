"""Gymnasium spaces as plain JSON (run.json's policy records) and back."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from selfplay.errors import UsageError


def space_signature(space: spaces.Space) -> dict[str, Any]:
    """What must match for a checkpoint to play a seat: kind, shape, size, dtype and bounds.

    :param space: a Discrete or Box space (others keep only their type and shape)
    :return: JSON-ready dict: ``type``, ``shape``; Discrete adds ``n``, ``start``; Box adds ``dtype`` and its
        flattened ``low``, ``high``
    """
    sig: dict[str, Any] = {"type": type(space).__name__, "shape": list(space.shape or ())}
    if isinstance(space, spaces.Discrete):
        sig |= {"n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Box):
        sig |= {"dtype": str(space.dtype), "low": space.low.ravel().tolist(), "high": space.high.ravel().tolist()}
    return sig


def space_from_signature(sig: dict[str, Any]) -> spaces.Space:
    """Rebuild a space from :func:`space_signature`.

    :param sig: a signature as run.json stores it (a Discrete one without ``start`` starts at 0)
    :raises UsageError: a space type other than Discrete or Box
    """
    if sig["type"] == "Discrete":
        return spaces.Discrete(sig["n"], start=sig.get("start", 0))
    if sig["type"] == "Box":
        shape = tuple(sig["shape"])
        low = np.asarray(sig["low"], dtype=sig["dtype"]).reshape(shape)
        high = np.asarray(sig["high"], dtype=sig["dtype"]).reshape(shape)
        return spaces.Box(low, high, dtype=np.dtype(sig["dtype"]))
    raise UsageError(f"unsupported space type {sig['type']!r} in run.json")
