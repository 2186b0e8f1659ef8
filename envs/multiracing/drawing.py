"""Pixel views of a multiracing world (imported only when pixels or frames are wanted).

The ego view draws only the tiles within reach of its 64x64 window, not the
whole track, which is what makes pixel observations cheap.
"""

from __future__ import annotations

import math

import numpy as np
import pygame

from envs.multiracing import multiracing as mr

GRASS = (102, 204, 102)
GRASS_DARK = (92, 184, 92)
ROAD = (107, 107, 107)
EGO = (204, 0, 0)
OTHER = (0, 0, 255)
BAR_H = 8  # px of indicator strip at the bottom of the ego view
EGO_AT = (mr.PIXELS / 2, (mr.PIXELS - BAR_H) * 0.72)  # px, where the ego car sits in its view
OVERVIEW_PX = 400  # side of the whole-track frame


def _car_corners() -> np.ndarray:
    hl, hw = mr.CAR_LENGTH / 2, mr.CAR_WIDTH / 2
    return np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])


CAR = _car_corners()


def ego_view(env: mr.MultiRacingEnv, i: int) -> np.ndarray:
    """(64, 64, 3) uint8: the track around car ``i``, rotated so that it heads up.

    :param env: a racing env that has been reset
    :param i: the car's index (``car_i``)
    """
    scale = mr.PIXELS / mr.VIEW_M  # px per m
    surf = pygame.Surface((mr.PIXELS, mr.PIXELS))
    surf.fill(GRASS)
    c, s = math.cos(env.angle[i]), math.sin(env.angle[i])
    origin = env.pos[i]

    def to_px(points: np.ndarray) -> np.ndarray:
        rel = points - origin
        fwd = rel[..., 0] * c + rel[..., 1] * s
        left = -rel[..., 0] * s + rel[..., 1] * c
        return np.stack([EGO_AT[0] - left * scale, EGO_AT[1] - fwd * scale], axis=-1)

    reach = mr.VIEW_M * 0.8 + mr.TILE_LENGTH
    near = np.flatnonzero(np.linalg.norm(env.track - origin, axis=1) < reach)
    if len(near):
        k1 = (near + 1) % env.num_tiles
        quads = np.stack([env.left_edge[near], env.left_edge[k1], env.right_edge[k1], env.right_edge[near]], axis=1)
        for quad in to_px(quads):
            pygame.draw.polygon(surf, ROAD, quad)
    for j in range(len(env.cars)):
        cj, sj = math.cos(env.angle[j]), math.sin(env.angle[j])
        corners = env.pos[j] + CAR @ np.array([[cj, sj], [-sj, cj]])
        pygame.draw.polygon(surf, EGO if j == i else OTHER, to_px(corners))
    _indicators(surf, env, i)
    return np.transpose(pygame.surfarray.array3d(surf), (1, 0, 2))


def _indicators(surf: pygame.Surface, env: mr.MultiRacingEnv, i: int) -> None:
    """CarRacing's bars: true speed, the axles' slip (ABS), steering, gyroscope; backwards triangle."""
    top = mr.PIXELS - BAR_H
    pygame.draw.rect(surf, (0, 0, 0), (0, top, mr.PIXELS, BAR_H))
    speed = float(np.linalg.norm(env.vel[i])) / mr.SPEED_SCALE
    _vbar(surf, 2, top, speed, (255, 255, 255))
    for n, slip in enumerate(env._slip[i]):
        _vbar(surf, 6 + 3 * n, top, abs(float(slip)) / 5.0, (0, 0, 255) if n == 0 else (153, 0, 255))
    mid = 30
    steer = float(env.last_action[i, 0])
    pygame.draw.rect(
        surf,
        (0, 255, 0),
        (mid, top + 2, max(1, int(abs(steer) * 10)), 2)
        if steer >= 0
        else (mid - max(1, int(abs(steer) * 10)), top + 2, max(1, int(abs(steer) * 10)), 2),
    )
    gyro = float(np.clip(env.omega[i] / mr.OMEGA_SCALE, -1, 1))
    w = max(1, int(abs(gyro) * 10))
    pygame.draw.rect(surf, (255, 0, 0), (mid, top + 5, w, 2) if gyro >= 0 else (mid - w, top + 5, w, 2))
    if abs(env.heading_error[i]) > math.pi / 2 and env.on_road[i]:
        x0 = mr.PIXELS - 10
        pygame.draw.polygon(surf, (0, 0, 255), [(x0, top + 7), (x0 + 8, top + 7), (x0 + 4, top + 1)])


def _vbar(surf, x: int, top: int, value: float, color) -> None:
    h = int(min(max(value, 0.0), 1.0) * (BAR_H - 2))
    if h:
        pygame.draw.rect(surf, color, (x, top + BAR_H - 1 - h, 2, h))


def overview(env: mr.MultiRacingEnv) -> pygame.Surface:
    """The whole playfield with every car (render_mode frames).

    :param env: a racing env that has been reset
    :return: a 400x400 surface framing the track
    """
    size = OVERVIEW_PX
    half = float(np.abs(env.track).max()) + mr.TRACK_WIDTH  # m: frame the track, not the whole playfield
    scale = size / (2 * half)

    def to_px(points: np.ndarray) -> np.ndarray:
        return np.stack([(points[..., 0] + half) * scale, (half - points[..., 1]) * scale], axis=-1)

    surf = pygame.Surface((size, size))
    surf.fill(GRASS_DARK)
    k1 = (np.arange(env.num_tiles) + 1) % env.num_tiles
    quads = np.stack([env.left_edge, env.left_edge[k1], env.right_edge[k1], env.right_edge], axis=1)
    for k, quad in enumerate(to_px(quads)):
        pygame.draw.polygon(surf, ROAD if k else (240, 240, 240), quad)
    colors = [(204, 0, 0), (0, 0, 255), (230, 160, 0), (160, 0, 200)]
    for j in range(env.num_cars):
        cj, sj = math.cos(env.angle[j]), math.sin(env.angle[j])
        corners = env.pos[j] + CAR @ np.array([[cj, sj], [-sj, cj]])
        pygame.draw.polygon(surf, colors[j % len(colors)], to_px(corners))
    return surf
