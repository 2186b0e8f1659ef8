"""Draws a multilander world onto a pygame surface (imported only when rendering)."""

from __future__ import annotations

import pygame

from envs.multilander import multilander as ml

RENDER_SCALE = 15.0  # pixels per metre of the rendered frame: 40 m x 26.67 m -> 600 x 400
SKY = (12, 12, 28)
GROUND = (120, 120, 130)
PAD = (230, 200, 40)
PROJECTILE = (255, 240, 160)


def _to_px(point) -> tuple[float, float]:
    x, y = point
    return ((x + ml.ARENA_W / 2) * RENDER_SCALE, (ml.ARENA_H - y) * RENDER_SCALE)


def draw_world(env: ml.MultiLanderEnv) -> pygame.Surface:
    """Return a 600x400 surface showing terrain, pad, flags, landers and projectiles.

    :param env: a lander env that has been reset (its world built)
    """
    size = (int(ml.ARENA_W * RENDER_SCALE), int(ml.ARENA_H * RENDER_SCALE))
    surf = pygame.Surface(size)
    surf.fill(SKY)
    ground = [_to_px(p) for p in env.terrain]
    pygame.draw.polygon(surf, GROUND, [_to_px((-ml.ARENA_W / 2, 0.0)), *ground, _to_px((ml.ARENA_W / 2, 0.0))])
    pygame.draw.line(
        surf, PAD, _to_px((-ml.HELIPAD_HALF_W, ml.HELIPAD_Y)), _to_px((ml.HELIPAD_HALF_W, ml.HELIPAD_Y)), 3
    )
    for x in (-ml.HELIPAD_HALF_W, ml.HELIPAD_HALF_W):
        top = (x, ml.HELIPAD_Y + ml.FLAG_H)
        pygame.draw.line(surf, (255, 255, 255), _to_px((x, ml.HELIPAD_Y)), _to_px(top), 1)
        pygame.draw.polygon(surf, PAD, [_to_px(top), _to_px((x, top[1] - 0.4)), _to_px((x + 0.8, top[1] - 0.2))])
    for i, agent in enumerate(ml.AGENTS):
        color = ml._COLORS[agent]
        hull = env.hulls[i]
        for leg in env.legs[2 * i : 2 * i + 2]:
            for shape in leg.shapes:
                a, b = leg.local_to_world(shape.a), leg.local_to_world(shape.b)
                pygame.draw.line(surf, color, _to_px(a), _to_px(b), 2)
        pygame.draw.polygon(surf, color, [_to_px(hull.local_to_world(v)) for v in ml.HULL_POLY])
    for body, *_ in env.projectiles:
        pygame.draw.polygon(surf, PROJECTILE, [_to_px(body.local_to_world(v)) for v in ml.PROJECTILE_POLY])
    return surf
