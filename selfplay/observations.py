"""What a policy sees of a seat: vector observations as they are, pixels channel-first and frame-stacked.

Pixel seats (the racing car's ``obs_type="pixels"``) observe HxWxC uint8
frames. SB3's CNNs want CxHxW, which SB3 gets from ``VecTransposeImage`` and
stacks with ``VecFrameStack``; selfplay drives its games without SB3 vec envs,
so this module does both, once, for the engine (training) and the tournament
alike: a :class:`FrameHistory` per pixel seat keeps the last frames of each
stream (a game copy, a tournament game), and each policy views as many of
them as its ``frame_stack`` says, oldest first along the channel axis (the
layout ``VecFrameStack`` + ``VecTransposeImage`` give). Frames before an
episode's first are zeros, as in ``VecFrameStack``.

A LOSI policy (:mod:`selfplay.losi`) on a vector seat sees its seat's last
transitions instead: a :class:`TransitionHistory` keeps ``[o_t, a_{t-1},
r_{t-1}]`` per stream, and the policy views ``[o_t | the last n of them]``.
Either way a policy's *steps seen* (``PolicyRecord.steps_seen``) says how
many: frames of a pixel seat, transitions of a vector one.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypeGuard

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space

NATURE_CNN_MIN_SIDE = 36  # px: NatureCNN's 8/4, 4/2, 3/1 convolutions need at least this much height and width


def is_pixels(space: spaces.Space) -> TypeGuard[spaces.Box]:
    """A seat observing HxWxC uint8 images in [0, 255] (C = 1, 3 or 4).

    :param space: any gymnasium space (a seat's own observation space)
    """
    return isinstance(space, spaces.Box) and is_image_space(space, check_channels=True) and space.shape[-1] in (1, 3, 4)


def policy_observation_space(
    space: spaces.Space, frame_stack: int = 1, context: tuple[int, spaces.Space] | None = None
) -> spaces.Space:
    """The space a policy of this seat is built on: pixels as ``(C * frame_stack, H, W)`` uint8; vectors
    unchanged, or with a LOSI ``context`` as ``[o_t | window]`` float32.

    :param space: the seat's own observation space
    :param frame_stack: frames a pixel policy sees (``PPOConfig.frame_stack``); not read for vector seats
    :param context: a LOSI policy's ``(window, the seat's action space)``; None: no window
    """
    if context is not None:
        window, action_space = context
        width = transition_width(space, action_space)
        return spaces.Box(-np.inf, np.inf, (_dim(space) + window * width,), dtype=np.float32)
    if not is_pixels(space):
        return space
    h, w, c = space.shape
    return spaces.Box(0, 255, (c * frame_stack, h, w), dtype=np.uint8)


class FrameHistory:
    """The last ``depth`` frames of one pixel seat in each of ``n_streams`` streams, stored channel-first.

    ``frames[stream, -1]`` is the newest frame, shape (C, H, W) uint8.

    :param n_streams: streams (games in progress) kept
    :param depth: frames kept per stream: the most any policy views
    :param space: the seat's HxWxC uint8 observation space
    """

    def __init__(self, n_streams: int, depth: int, space: spaces.Box):
        h, w, c = space.shape
        self.depth = depth
        self.frames = np.zeros((n_streams, depth, c, h, w), dtype=np.uint8)

    def start(self, streams: Iterable[int], frames: np.ndarray) -> None:
        """New episodes in ``streams``: their first frames, zeros before them.

        :param streams: indices of the streams whose episodes start
        :param frames: their first frames, (B, H, W, C) uint8, in ``streams``' order
        """
        streams = list(streams)
        if not streams:
            return
        self.frames[streams] = 0
        self.frames[streams, -1] = np.moveaxis(np.asarray(frames), -1, 1)

    def push(self, streams: Iterable[int], frames: np.ndarray) -> None:
        """The next frames of ``streams``; the oldest ones drop out.

        :param streams: indices of the streams that stepped
        :param frames: their next frames, (B, H, W, C) uint8, in ``streams``' order
        """
        streams = list(streams)
        if not streams:
            return
        if self.depth > 1:
            self.frames[streams, :-1] = self.frames[streams, 1:]
        self.frames[streams, -1] = np.moveaxis(np.asarray(frames), -1, 1)

    def view(self, n_frames: int, streams: Iterable[int] | None = None) -> np.ndarray:
        """The last ``n_frames`` frames of ``streams`` (default all) as (B, n_frames * C, H, W) uint8.

        :param n_frames: frames to view, oldest first along the channel axis: 1 to ``depth``
        :param streams: stream indices, in the order of the rows returned; None: every stream
        """
        if not 0 < n_frames <= self.depth:
            raise ValueError(f"{n_frames} frames asked of a history of {self.depth}")
        frames = self.frames if streams is None else self.frames[list(streams)]
        recent = frames[:, self.depth - n_frames :]
        return recent.reshape(len(frames), -1, *frames.shape[-2:])


def _dim(space: spaces.Space) -> int:
    return int(np.prod(space.shape or ()))


def action_width(action_space: spaces.Space) -> int:
    """Numbers one action takes in the encoder's input: one-hot for Discrete, the vector for Box.

    :param action_space: the seat's action space; one neither Discrete nor Box is a ValueError
    """
    if isinstance(action_space, spaces.Discrete):
        return int(action_space.n)
    if isinstance(action_space, spaces.Box):
        return int(np.prod(action_space.shape))
    raise ValueError(f"LOSI encodes Discrete or Box actions, not {type(action_space).__name__}")


def encode_actions(actions, action_space: spaces.Space) -> np.ndarray:
    """A batch of actions as (B, :func:`action_width`) float32 rows.

    :param actions: B actions: Discrete indices (counted from ``action_space.start``) or Box vectors
    :param action_space: the seat's action space, Discrete or Box
    """
    if isinstance(action_space, spaces.Discrete):
        index = np.asarray(actions, dtype=np.int64).reshape(-1) - int(action_space.start)
        return np.eye(int(action_space.n), dtype=np.float32)[index]
    return np.asarray(actions, dtype=np.float32).reshape(len(actions), -1)


def transition_width(obs_space: spaces.Space, action_space: spaces.Space) -> int:
    """Numbers one transition ``[o_t, a_{t-1}, r_{t-1}]`` takes in a :class:`TransitionHistory`.

    :param obs_space: the seat's vector observation space (flattened)
    :param action_space: the seat's action space, Discrete or Box (:func:`action_width`)
    """
    return _dim(obs_space) + action_width(action_space) + 1


class TransitionHistory:
    """The last ``depth`` transitions ``[o_t, a_{t-1}, r_{t-1}]`` of one vector seat in each of ``n_streams``
    streams (zeros before an episode's first step, whose own entry has no action or reward yet).

    :param n_streams: streams (games in progress) kept
    :param depth: transitions kept per stream: the most any policy views
    :param obs_space: the seat's vector observation space, flattened to D numbers
    :param action_space: the seat's action space, Discrete or Box (:func:`encode_actions`)
    """

    def __init__(self, n_streams: int, depth: int, obs_space: spaces.Space, action_space: spaces.Space):
        self.depth, self.action_space = depth, action_space
        self.obs_dim = _dim(obs_space)
        self.steps = np.zeros((n_streams, depth, transition_width(obs_space, action_space)), dtype=np.float32)
        self.current = np.zeros((n_streams, self.obs_dim), dtype=np.float32)

    def start(self, streams: Iterable[int], obs: np.ndarray) -> None:
        """New episodes in ``streams`` with first observations ``obs``.

        :param streams: indices of the streams whose episodes start
        :param obs: their first observations, (B, ...), in ``streams``' order
        """
        streams = list(streams)
        if not streams:
            return
        flat = np.asarray(obs, dtype=np.float32).reshape(len(streams), -1)
        self.steps[streams] = 0.0
        self.steps[streams, -1, : self.obs_dim] = flat
        self.current[streams] = flat

    def push(self, streams: Iterable[int], obs: np.ndarray, actions, rewards) -> None:
        """The next observations of ``streams``, after they took ``actions`` and got ``rewards``.

        :param streams: indices of the streams that stepped
        :param obs: their next observations, (B, ...), in ``streams``' order
        :param actions: the B actions taken before them (:func:`encode_actions`)
        :param rewards: the B rewards those actions got
        """
        streams = list(streams)
        if not streams:
            return
        flat = np.asarray(obs, dtype=np.float32).reshape(len(streams), -1)
        entry = np.concatenate(
            [flat, encode_actions(actions, self.action_space), np.asarray(rewards, np.float32).reshape(-1, 1)], axis=1
        )
        if self.depth > 1:
            self.steps[streams, :-1] = self.steps[streams, 1:]
        self.steps[streams, -1] = entry
        self.current[streams] = flat

    def view(self, n_steps: int, streams: Iterable[int] | None = None) -> np.ndarray:
        """``[o_t | the last n_steps transitions]`` of ``streams`` (default all), (B, D + n_steps * width).

        :param n_steps: transitions to view, oldest first: 0 to ``depth``
        :param streams: stream indices, in the order of the rows returned; None: every stream
        """
        if not 0 <= n_steps <= self.depth:
            raise ValueError(f"{n_steps} transitions asked of a window of {self.depth}")
        index = slice(None) if streams is None else list(streams)
        recent = self.steps[index, self.depth - n_steps :]
        return np.concatenate([self.current[index], recent.reshape(len(recent), -1)], axis=1)
