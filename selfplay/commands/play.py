"""Play whole episodes between players and optionally record them to a GIF; a skill policy's seats are captioned
with the skill in force, in the colour the report's skill timelines give it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pettingzoo import ParallelEnv
from PIL import Image, ImageDraw

from envs.registry import EnvEntry
from selfplay.atomic import write_atomic
from selfplay.run import Player
from tournaments.matches import Game, MatchSpec, PolicyCache

GIF_FPS = 25  # frames per second of recorded replays
CAPTION_PX = 16  # height of the band that names each skill seat's skill under a frame
SKILL_COLOURS = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
"""RGB of skill z (mod 10): matplotlib's tab10, the colours of the report's skill timelines."""


@dataclass
class EpisodeResult:
    """One played episode: its seed, length, every agent's return and the frames kept."""

    seed: int
    steps: int
    returns: dict[str, float]
    """Episode return of every agent."""
    frames: list[np.ndarray] = field(default_factory=list, repr=False)


def play_episode(
    env: ParallelEnv,
    entry: EnvEntry,
    players: list[Player],
    cache: PolicyCache,
    seed: int,
    frame_every: int = 0,
) -> EpisodeResult:
    """Play one greedy episode from ``reset(seed=seed)``, ``players[i]`` on side i (lander red, blue; car i).

    It is a tournament game (same seating, frame stacks and LSTM states).

    :param env: the game, made with ``render_mode="rgb_array"`` when frames are kept; the game resets it
    :param entry: the game's registry entry (seating and scoring)
    :param players: one player per side, in side order
    :param cache: loads the players' checkpoint policies
    :param seed: the episode's reset seed
    :param frame_every: keep the first frame and every n-th step's rendered frame after it; 0: render nothing
    """
    game = Game(MatchSpec(tuple(players), seed, leg=0), env, entry, cache, stochastic=False)
    frames = [captioned(env.render(), game.skills)] if frame_every else []
    while env.agents:
        game.step(game.act())
        if frame_every and game.steps % frame_every == 0:
            frames.append(captioned(env.render(), game.skills))
    return EpisodeResult(seed=seed, steps=game.steps, returns=dict(game.returns), frames=frames)


def captioned(frame: np.ndarray, skills: dict[str, int]) -> np.ndarray:
    """``frame`` with a band below naming each seat's skill in the skill's colour (``frame`` itself: no skills).

    :param frame: an (H, W, 3) uint8 render
    :param skills: seat -> its skill in force (:attr:`tournaments.matches.Game.skills`)
    """
    if not skills:
        return frame
    image = Image.new("RGB", (frame.shape[1], frame.shape[0] + CAPTION_PX), (255, 255, 255))
    image.paste(Image.fromarray(frame), (0, 0))
    draw, x = ImageDraw.Draw(image), 4
    for seat, skill in skills.items():
        text = f"{seat}: skill {skill}"
        colour = SKILL_COLOURS[skill % len(SKILL_COLOURS)] if skill >= 0 else (0, 0, 0)
        draw.rectangle((x, frame.shape[0] + 3, x + 9, frame.shape[0] + 12), fill=colour)
        draw.text((x + 13, frame.shape[0] + 2), text, fill=colour)
        x += 22 + int(draw.textlength(text))
    return np.asarray(image)


def frame_skip_for(env_fps: int) -> int:
    """Keep every n-th physics frame so a replay plays at about real time at ``GIF_FPS``.

    :param env_fps: the env's steps per second of game time (its ``metadata["render_fps"]``)
    :return: n, at least 1
    """
    return max(1, round(env_fps / GIF_FPS))


REPLAY_FORMATS = (".gif", ".mp4")


def save_replay(frames: list[np.ndarray], path: str | Path, fps: int = GIF_FPS) -> Path:
    """Write ``frames`` as a GIF or an H.264 MP4 (by ``path``'s suffix), atomically.

    :param frames: (H, W, 3) uint8 images in play order
    :param path: the file to write: ``.mp4`` (any case) writes an MP4, anything else a GIF
    :param fps: frames per second of the replay
    :return: the written file's path
    """
    if Path(path).suffix.lower() == ".mp4":
        return save_mp4(frames, path, fps)
    return save_gif(frames, path, fps)


def save_mp4(frames: list[np.ndarray], path: str | Path, fps: int = GIF_FPS) -> Path:
    """Write ``frames`` (H, W, 3 uint8 each) as an MP4 through imageio's ffmpeg plugin, atomically.

    :param frames: the images in play order; ValueError if empty
    :param path: the MP4 file to write
    :param fps: frames per second of the video
    :return: the written file's path
    """
    import imageio.v2 as imageio  # deferred: only for MP4 replays

    if not frames:
        raise ValueError("no frames to save")

    def write(tmp: str) -> None:
        with imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)  # type: ignore[attr-defined]  # imageio types the writer as its base class

    return write_atomic(path, write)


def save_gif(frames: list[np.ndarray], path: str | Path, fps: int = GIF_FPS) -> Path:
    """Write ``frames`` (H, W, 3 uint8 each) as a looping GIF, atomically.

    :param frames: the images in play order, each reduced to 64 colours; ValueError if empty
    :param path: the GIF file to write
    :param fps: frames per second of the replay (each frame shows ``1000 // fps`` ms)
    :return: the written file's path
    """
    if not frames:
        raise ValueError("no frames to save")
    images = [Image.fromarray(f).quantize(colors=64, method=Image.Quantize.MEDIANCUT) for f in frames]

    def write(tmp: str) -> None:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=1000 // fps, loop=0)

    return write_atomic(path, write)
