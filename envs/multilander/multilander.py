"""Competitive 2v2 multi-lander: two teams (red, blue) of a descender and an attacker.

Reproduces the environment of seed 004 ("Environment" section) in Pymunk. All
physical quantities are SI: metres, kilograms, seconds, newtons, radians.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import pymunk
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from envs.physics import COLUMNS, BodyReader
from envs.rendering import FrameOutput

# --- arena -------------------------------------------------------------------
FPS = 100  # physics steps per simulated second; one env step is one physics step
EPISODE_SECONDS = 5.0  # an episode truncates for everyone after this much simulated time
MAX_CYCLES = int(FPS * EPISODE_SECONDS)  # 500 env steps per episode
VIEWPORT_W, VIEWPORT_H = 1200, 800  # seed 004's viewport, pixels
SCALE = 30.0  # pixels per metre of that viewport (seed 004: the 800/30 ratio)
ARENA_W = VIEWPORT_W / SCALE  # 40 m wide, x in [-20, 20], the pad centre at x = 0
ARENA_H = VIEWPORT_H / SCALE  # 26.67 m high, y in [0, 26.67]
GRAVITY = 10.0  # m/s^2, downwards (LunarLander's -10)

# --- terrain -----------------------------------------------------------------
TERRAIN_CHUNKS = 21  # surface vertices across the arena (odd: one sits on the pad)
TERRAIN_MIN_Y = 1.5  # m, lowest terrain vertex
TERRAIN_MAX_Y = 11.0  # m, highest terrain vertex (well below the 23.7 m spawn height)
HELIPAD_Y = ARENA_H / 4  # m, height of the flat pad surface (LunarLander: H / 4)
HELIPAD_HALF_W = 2.5  # m, the pad spans x in [-2.5, 2.5]; flags stand at its ends
FLAG_H = 1.5  # m, flag pole height (drawn only)
GROUND_FRICTION = 0.9

# --- landers -----------------------------------------------------------------
HULL_POLY = ((-0.45, 0.55), (-0.6, -0.3), (0.6, -0.3), (0.45, 0.55))  # trapezoid, m
HULL_MASS = 5.0  # kg
LEG_HINGE = (0.45, -0.25)  # m, hinge of the right leg on the hull (left is mirrored)
LEG_FOOT = (0.85, -0.95)  # m, foot of the right leg at rest, hull frame
LEG_RADIUS = 0.06  # m, legs are capsules
LEG_MASS = 0.25  # kg
LEG_STIFFNESS = 60.0  # N m / rad, rotary spring that holds each leg at rest
LEG_DAMPING = 4.0  # N m s / rad
LEG_TRAVEL = 0.35  # rad, how far a leg may swing either way from rest
LANDED_HEIGHT = 0.95  # m, height of the hull centre above flat ground when resting on both legs
DESCENDER_MAIN_FORCE = 190.0  # N along the hull's up axis: 3.5 g for the 5.5 kg lander
ATTACKER_MAIN_FORCE = 270.0  # N: stronger than the descender's, so ramming works
SIDE_FORCE = 30.0  # N, each orientation engine, sideways at SIDE_ARM
SIDE_ARM = (0.5, 0.45)  # m, (|x|, y) of the orientation engines in the hull frame
SPAWN_X = (-17.0, -13.5)  # m, red descender / red attacker spawn x (blue mirrored)
SPAWN_Y = ARENA_H - 3.0  # m, spawn height of every lander
SPAWN_JITTER = 0.5  # m, uniform jitter of the spawn position, drawn once per team pair
SPAWN_SPEED = 1.0  # m/s, uniform jitter of the initial velocity components

# --- projectiles -------------------------------------------------------------
PROJECTILE_POLY = ((0.0, 0.25), (-0.12, -0.15), (0.12, -0.15))  # triangle, nose up, m
PROJECTILE_MASS = 0.4  # kg
PROJECTILE_SPEED = 30.0  # m/s relative to the attacker, along its nose
PROJECTILE_COOLDOWN = 20  # env steps (0.2 s) between two shots of one attacker
PROJECTILE_LIFETIME = 60  # env steps (0.6 s, about 18 m of flight) before a projectile disappears
NOSE_OFFSET = 0.9  # m from the hull centre along its up axis, where projectiles spawn
PROJECTILE_PARKING = (0.0, -1000.0)  # m, far below the arena: where projectiles wait, colliding with nothing

# --- observation and reward (seed 004) ---------------------------------------
X_SCALE = ARENA_W / 2  # x_norm = x / 20 m
Y_SCALE = ARENA_H / 2  # y_norm = (y - PAD_REF_Y) / 13.33 m
PAD_REF_Y = HELIPAD_Y + LANDED_HEIGHT  # hull centre height when landed on the pad: y_norm = 0
VX_SCALE = X_SCALE / FPS  # vx_norm = vx * 20 / FPS  (LunarLander's convention)
VY_SCALE = Y_SCALE / FPS  # vy_norm = vy * 13.33 / FPS
OMEGA_SCALE = 20.0 / FPS  # omega_norm = omega * 20 / FPS  (LunarLander's convention)
X_BOUND = 1.0  # out of bounds when |x_norm| > 1: beyond the arena's side edges
Y_BOUND = (ARENA_H - PAD_REF_Y) / Y_SCALE  # ... or y_norm > 1.43: above the arena's top
OUT_OF_BOUNDS_PENALTY = 20.0  # subtracted from an agent's own reward on every step it is out
BLOCK = 8  # floats per lander: x, y, vx, vy, angle, omega, left_contact, right_contact
OBS_LOW = np.array([-1.5, -0.5, -5.0, -5.0, -math.pi, -5.0, 0.0, 0.0], dtype=np.float32)
OBS_HIGH = np.array([1.5, 1.7, 5.0, 5.0, math.pi, 5.0, 1.0, 1.0], dtype=np.float32)
REWARD_MODES = ("net", "team", "own")
INFO_KEYS = ("reward_own", "reward_distance", "reward_speed", "reward_legs", "reward_bounds")

# --- agents ------------------------------------------------------------------
AGENTS = ("red_descender", "red_attacker", "blue_descender", "blue_attacker")
TEAMS = ("red", "blue")
NOOP, LEFT, MAIN, RIGHT, FIRE = range(5)
MIRROR_ACTION = (NOOP, RIGHT, MAIN, LEFT, FIRE)  # blue's canonical action -> physical action

_COLL_GROUND, _COLL_HULL, _COLL_LEG, _COLL_PROJECTILE = 1, 2, 3, 4
_COLORS = {  # descenders light, attackers dark (seed 004, Fig. 1)
    "red_descender": (240, 120, 120),
    "red_attacker": (150, 25, 25),
    "blue_descender": (120, 160, 240),
    "blue_attacker": (25, 45, 150),
}


class MultiLanderEnv(ParallelEnv):
    """Two teams of landers fight over a central pad; zero-sum.

    Each team has a ``descender``, rewarded for resting near the pad, and an
    ``attacker`` that can fire projectiles and ram. Red spawns at the top-left
    corner, blue at the top-right; the terrain is random each episode and
    mirror-symmetric about the pad, so the colours are equal.

    ## Action Space
    Descender ``Discrete(4)``: 0 noop, 1 left orientation engine (turns the
    lander counter-clockwise and pushes it left), 2 main engine, 3 right
    orientation engine (clockwise, pushes right): Gymnasium LunarLander's
    semantics. Attacker ``Discrete(5)``: the same plus 4 = fire a projectile
    from the nose (one every ``PROJECTILE_COOLDOWN`` steps at most; otherwise
    a noop).

    ## Observation Space
    Every agent sees ``Box(32,)`` float32: four blocks of
    ``[x, y, vx, vy, angle, omega, left_contact, right_contact]`` in the order
    own descender, own attacker, opponent descender, opponent attacker.
    ``x = x_m / 20``, ``y = (y_m - PAD_REF_Y) / 13.33`` (0 when resting on the
    pad), ``vx = vx_m * 20 / FPS``, ``vy = vy_m * 13.33 / FPS``, angle in
    radians wrapped to [-pi, pi] (0 upright, positive counter-clockwise),
    ``omega = omega_rad_s * 20 / FPS``; clipped to x in [-1.5, 1.5],
    y in [-0.5, 1.7], velocities in [-5, 5]; contacts are 0/1 (leg on ground).

    **Side-canonical**: each team sees the world as red does. For blue, x, vx,
    angle and omega are negated, the left/right contacts swapped, and its
    actions 1 and 3 swapped, so a team trained as red plays blue unchanged.

    ## Rewards
    Own reward ``r``: descender ``-10*dist - 15*speed + 0.5*left + 0.5*right``
    with ``dist = |(x, y)|`` and ``speed = |(vx, vy)|`` in normalized units;
    every agent ``-20`` on each step it is out of bounds (``|x| > 1`` or
    ``y > Y_BOUND``, i.e. outside the arena). Team reward ``R_T`` sums the
    team's own rewards. ``reward="net"`` (default) gives every agent
    ``R_T - R_other`` (red + blue = 0 each step), ``"team"`` gives ``R_T``,
    ``"own"`` gives ``r``. ``infos[agent]`` always holds the agent's own reward
    and its parts: ``reward_own``, ``reward_distance``, ``reward_speed``,
    ``reward_legs``, ``reward_bounds`` (0 or -20).

    ## Episode Termination
    None: after ``max_cycles`` steps (500 = 5 s) every agent truncates.

    ## Arguments
    ``render_mode``: ``None``, ``"rgb_array"`` (600x400 frames, headless) or
    ``"human"``. Options: ``reward`` (``"net"``, ``"team"``, ``"own"``),
    ``max_cycles`` (int > 0). ``reset(options=...)`` takes no options.

    ## Version History
    v0: initial release.
    """

    metadata = {
        "name": "multilander_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": FPS,  # one frame per physics step is real time
        "is_parallelizable": True,
    }

    def __init__(self, render_mode: str | None = None, **options: Any):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"multilander: unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}"
            )
        unknown = set(options) - {"reward", "max_cycles"}
        if unknown:
            raise ValueError(
                f"multilander: unknown option(s) {sorted(unknown)}; valid: ['max_cycles', 'reward']"
            )
        self.reward_mode = options.get("reward", "net")
        if self.reward_mode not in REWARD_MODES:
            raise ValueError(f"multilander: unknown reward {self.reward_mode!r}; valid: {list(REWARD_MODES)}")
        self.max_cycles = options.get("max_cycles", MAX_CYCLES)
        if not isinstance(self.max_cycles, int) or self.max_cycles <= 0:
            raise ValueError(f"multilander: max_cycles must be a positive int, got {self.max_cycles!r}")
        self.render_mode = render_mode
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self._n_actions = {a: 5 if a.endswith("attacker") else 4 for a in AGENTS}
        self._obs_space = spaces.Box(np.tile(OBS_LOW, 4), np.tile(OBS_HIGH, 4), dtype=np.float32)
        self.np_random, _ = seeding.np_random(None)
        self._output = FrameOutput(render_mode, self.metadata["render_fps"]) if render_mode else None
        self.space: pymunk.Space | None = None

    # PettingZoo asks for the same space object on every call (seeding relies on it).
    @functools.cache
    def observation_space(self, agent: str) -> spaces.Box:
        self._check_agent_name(agent)
        return self._obs_space

    @functools.cache
    def action_space(self, agent: str) -> spaces.Discrete:
        self._check_agent_name(agent)
        return spaces.Discrete(self._n_actions[agent])

    def _check_agent_name(self, agent: str) -> None:
        if agent not in AGENTS:
            raise ValueError(f"multilander: unknown agent {agent!r}; valid: {list(AGENTS)}")

    # --- episode -------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        self.agents = list(AGENTS)
        self.num_steps = 0
        self._build_world()
        obs, _, _ = self._observe()
        infos = {a: dict.fromkeys(INFO_KEYS, 0.0) for a in AGENTS}
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _build_world(self) -> None:
        rng = self.np_random
        space = pymunk.Space()
        space.gravity = (0.0, -GRAVITY)
        space.iterations = 10
        self.space = space

        # Terrain: random heights on the right half mirrored onto the left, pad flattened.
        half = TERRAIN_CHUNKS // 2
        xs_right = np.linspace(0.0, ARENA_W / 2, half + 1)
        ys_right = rng.uniform(TERRAIN_MIN_Y, TERRAIN_MAX_Y, size=half + 1)
        ys_right = np.convolve(np.pad(ys_right, 1, mode="edge"), np.ones(3) / 3, mode="valid")
        pad_x = [x for x in xs_right if x > HELIPAD_HALF_W]
        pad_y = ys_right[len(xs_right) - len(pad_x):]
        right = [(0.0, HELIPAD_Y), (HELIPAD_HALF_W, HELIPAD_Y), *zip(pad_x, pad_y)]
        right = [(float(x), float(y)) for x, y in right]
        self.terrain = [(-x, y) for x, y in reversed(right[1:])] + right  # polyline, left to right
        ground = []
        for a, b in zip(right[:-1], right[1:]):
            # Each left segment is the exact mirror of a right one, endpoints in the same order,
            # so contacts on both sides are computed alike.
            for seg_a, seg_b in ((a, b), ((-a[0], a[1]), (-b[0], b[1]))):
                seg = pymunk.Segment(space.static_body, seg_a, seg_b, 0.1)
                seg.friction = GROUND_FRICTION
                seg.collision_type = _COLL_GROUND
                ground.append(seg)
        space.add(*ground)

        # Landers: red on the left; blue mirrors red's spawn jitter so the start is fair.
        jitter = rng.uniform(-SPAWN_JITTER, SPAWN_JITTER, size=(2, 2))
        velocity = rng.uniform(-SPAWN_SPEED, SPAWN_SPEED, size=(2, 2))
        self.hulls: list[pymunk.Body] = []
        self.legs: list[pymunk.Body] = []
        self._leg_index: dict[pymunk.Shape, int] = {}
        for i, agent in enumerate(AGENTS):
            role, sign = i % 2, (1.0 if i < 2 else -1.0)
            pos = (sign * (SPAWN_X[role] + jitter[role, 0]), SPAWN_Y + jitter[role, 1])
            vel = (sign * velocity[role, 0], velocity[role, 1])
            self._add_lander(i, pos, vel)
        self.leg_contacts = [0] * 8  # ground contacts of each leg (left, right per lander)
        space.on_collision(_COLL_LEG, _COLL_GROUND, begin=self._leg_begin, separate=self._leg_separate)
        self.projectiles: list[tuple[pymunk.Body, int, int]] = []  # (body, expiry step, shooter)
        shots = -(-PROJECTILE_LIFETIME // PROJECTILE_COOLDOWN)  # most projectiles one attacker has in flight
        self._projectile_pool = {i: [self._add_projectile() for _ in range(shots)] for i in (1, 3)}
        self.cooldown = [0, 0, 0, 0]  # env steps until each lander may fire again
        self._hull_reader = BodyReader(space, self.hulls)

    def _add_lander(self, i: int, pos: tuple[float, float], vel: tuple[float, float]) -> None:
        group = i + 1  # shapes of one lander (and its projectiles) never collide with each other
        hull = pymunk.Body(HULL_MASS, pymunk.moment_for_poly(HULL_MASS, HULL_POLY))
        hull.position, hull.velocity = pos, vel
        shape = pymunk.Poly(hull, HULL_POLY)
        shape.friction, shape.elasticity = 0.6, 0.1
        shape.collision_type = _COLL_HULL
        shape.filter = pymunk.ShapeFilter(group=group)
        self.space.add(hull, shape)
        self.hulls.append(hull)
        for side in (-1.0, 1.0):  # left leg, then right leg
            hinge = (side * LEG_HINGE[0], LEG_HINGE[1])
            foot = (side * LEG_FOOT[0], LEG_FOOT[1])
            leg = pymunk.Body(LEG_MASS, pymunk.moment_for_segment(LEG_MASS, hinge, foot, LEG_RADIUS))
            leg.position, leg.velocity = pos, vel
            leg_shape = pymunk.Segment(leg, hinge, foot, LEG_RADIUS)
            leg_shape.friction, leg_shape.elasticity = 1.0, 0.0
            leg_shape.collision_type = _COLL_LEG
            leg_shape.filter = pymunk.ShapeFilter(group=group)
            pivot = pymunk.PivotJoint(hull, leg, hull.local_to_world(hinge))
            spring = pymunk.DampedRotarySpring(hull, leg, 0.0, LEG_STIFFNESS, LEG_DAMPING)
            limit = pymunk.RotaryLimitJoint(hull, leg, -LEG_TRAVEL, LEG_TRAVEL)
            self.space.add(leg, leg_shape, pivot, spring, limit)
            self._leg_index[leg_shape] = len(self.legs)
            self.legs.append(leg)

    def _leg_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self.leg_contacts[self._leg_index[arbiter.shapes[0]]] += 1

    def _leg_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        leg = self._leg_index.get(arbiter.shapes[0])
        if leg is not None:
            self.leg_contacts[leg] -= 1

    def step(self, actions: dict[str, Any]):
        physical = self._validate(actions)
        for i, hull in enumerate(self.hulls):
            a = physical[i]
            if a == MAIN:
                hull.apply_force_at_local_point(_MAIN_THRUST[i], (0.0, 0.0))
            elif a == LEFT:  # exhaust right of the hull's top: turns CCW, pushes left
                hull.apply_force_at_local_point((-SIDE_FORCE, 0.0), SIDE_ARM)
            elif a == RIGHT:
                hull.apply_force_at_local_point((SIDE_FORCE, 0.0), (-SIDE_ARM[0], SIDE_ARM[1]))
            elif a == FIRE and self.cooldown[i] == 0:
                self._fire(i)
        cooldown = self.cooldown
        for i in (1, 3):  # only attackers fire
            if cooldown[i]:
                cooldown[i] -= 1
        self.space.step(1.0 / FPS)
        self.num_steps += 1
        while self.projectiles and self.projectiles[0][1] <= self.num_steps:
            body, _, shooter = self.projectiles.pop(0)
            _park(body)
            self._projectile_pool[shooter].append(body)

        obs, own, infos = self._observe()
        if self.reward_mode == "own":
            r0, r1, r2, r3 = own
        else:
            r0 = r1 = own[0] + own[1]  # team rewards
            r2 = r3 = own[2] + own[3]
            if self.reward_mode == "net":
                r0 = r1 = r0 - r2
                r2 = r3 = -r0
        rewards = {AGENTS[0]: r0, AGENTS[1]: r1, AGENTS[2]: r2, AGENTS[3]: r3}
        done = self.num_steps >= self.max_cycles
        terminations = dict.fromkeys(AGENTS, False)
        truncations = dict.fromkeys(AGENTS, done)
        if done:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _validate(self, actions: dict[str, Any]) -> list[int]:
        """Physical actions in ``AGENTS`` order; ValueError for anything but a full dict of valid actions."""
        if not self.agents:
            raise ValueError("multilander: step() called after the episode ended; call reset()")
        try:  # the common case, a dict of the 4 agents with in-range integers, costs one pass
            a0, a1, a2, a3 = actions[AGENTS[0]], actions[AGENTS[1]], actions[AGENTS[2]], actions[AGENTS[3]]
            if (len(actions) == 4 and type(a0) in _INTEGERS and type(a1) in _INTEGERS and type(a2) in _INTEGERS
                    and type(a3) in _INTEGERS and 0 <= a0 < 4 and 0 <= a1 < 5 and 0 <= a2 < 4 and 0 <= a3 < 5):
                return [int(a0), int(a1), MIRROR_ACTION[a2], MIRROR_ACTION[a3]]
        except (KeyError, TypeError):
            pass
        if not isinstance(actions, dict):
            raise ValueError(f"multilander: actions must be a dict agent -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in AGENTS]
        if missing or extra:
            problem = f"missing action for {missing}" if missing else f"unknown agent(s) {extra}"
            raise ValueError(f"multilander: {problem}; expected keys {self.agents}")
        physical = []
        for i, agent in enumerate(AGENTS):
            a = actions[agent]
            n = self._n_actions[agent]
            if type(a) is not int:  # numpy scalars and 0-d arrays are fine if integral
                try:
                    value = int(a)
                    a = value if value == a else None
                except (TypeError, ValueError, OverflowError):
                    a = None
            if a is None or not 0 <= a < n:
                raise ValueError(f"multilander: action {actions[agent]!r} for {agent} is outside Discrete({n})")
            physical.append(a if i < 2 else MIRROR_ACTION[a])
        return physical

    def _add_projectile(self) -> pymunk.Body:
        """A projectile, parked in the space until an attacker fires it."""
        body = pymunk.Body(PROJECTILE_MASS, pymunk.moment_for_poly(PROJECTILE_MASS, PROJECTILE_POLY))
        shape = pymunk.Poly(body, PROJECTILE_POLY)
        shape.elasticity, shape.friction = 0.3, 0.5
        shape.collision_type = _COLL_PROJECTILE
        _park(body)
        self.space.add(body, shape)
        return body

    def _fire(self, i: int) -> None:
        """Launch one of attacker ``i``'s parked projectiles from its nose.

        A projectile that is not in flight stays in the space, parked (see
        ``_park``): adding and removing bodies every few steps cost more than
        simulating a few bodies that touch nothing.
        """
        hull = self.hulls[i]
        body = self._projectile_pool[i].pop()  # never empty: the cooldown allows at most this many in flight
        angle = hull.angle
        ux, uy = -math.sin(angle), math.cos(angle)  # the hull's up axis in the world
        (x, y), (vx, vy) = hull.position, hull.velocity
        body.position = (x + ux * NOSE_OFFSET, y + uy * NOSE_OFFSET)
        body.angle = angle
        body.velocity = (vx + ux * PROJECTILE_SPEED, vy + uy * PROJECTILE_SPEED)
        body.angular_velocity = 0.0
        for shape in body.shapes:
            shape.filter = _SHOT_FILTERS[i]
        hull.apply_impulse_at_local_point((0.0, -PROJECTILE_MASS * PROJECTILE_SPEED))  # recoil
        self.projectiles.append((body, self.num_steps + PROJECTILE_LIFETIME, i))
        self.cooldown[i] = PROJECTILE_COOLDOWN

    # --- state, observations, rewards ----------------------------------------
    # The hot path: one batched read of every body (envs.physics), then plain
    # floats in one pass and a few whole-array numpy operations; a numpy
    # version of the per-lander arithmetic was slower at this size.
    # See benchmarks/env_speed.py.
    def _observe(self) -> tuple[dict[str, np.ndarray], list[float], dict[str, dict]]:
        """Read every lander once: observations, own rewards (4,) and infos.

        Also keeps ``self._state``, the 32 unclipped normalized floats of the
        four blocks in red's frame (``lander_states``).
        """
        f, offsets = self._hull_reader.rows()
        c = self.leg_contacts
        state: list[float] = []
        own: list[float] = []
        infos: dict[str, dict] = {}
        for i, agent in enumerate(AGENTS):
            o = offsets[i]
            x = f[o + _PX] / X_SCALE
            y = (f[o + _PY] - PAD_REF_Y) / Y_SCALE
            vx, vy = f[o + _VX] * VX_SCALE, f[o + _VY] * VY_SCALE
            left = 1.0 if c[2 * i] else 0.0
            right = 1.0 if c[2 * i + 1] else 0.0
            state += (x, y, vx, vy, (f[o + _ANGLE] + math.pi) % _TAU - math.pi, f[o + _OMEGA] * OMEGA_SCALE,
                      left, right)
            bounds = -OUT_OF_BOUNDS_PENALTY if x > X_BOUND or x < -X_BOUND or y > Y_BOUND else 0.0
            if i % 2 == 0:  # descenders
                dist, speed, legs = -10.0 * math.hypot(x, y), -15.0 * math.hypot(vx, vy), 0.5 * left + 0.5 * right
            else:
                dist = speed = legs = 0.0
            r = dist + speed + legs + bounds
            own.append(r)
            infos[agent] = {"reward_own": r, "reward_distance": dist, "reward_speed": speed, "reward_legs": legs,
                            "reward_bounds": bounds}
        self._state = state
        red = np.array(state, dtype=np.float32)
        np.minimum(np.maximum(red, _OBS_LOW32, out=red), _OBS_HIGH32, out=red)
        views = red.take(_VIEWS)  # (4, 32): one row per agent, none shared
        views *= _VIEW_SIGNS
        return {AGENTS[0]: views[0], AGENTS[1]: views[1], AGENTS[2]: views[2], AGENTS[3]: views[3]}, own, infos

    @property
    def lander_states(self) -> np.ndarray:
        """(4, 8) float64: every lander's unclipped normalized block in red's frame, in ``AGENTS`` order."""
        return np.array(self._state).reshape(4, BLOCK)

    def out_of_bounds(self) -> list[bool]:
        """Which landers are outside the arena now (from the unclipped state)."""
        s = self._state
        return [abs(s[b]) > X_BOUND or s[b + 1] > Y_BOUND for b in range(0, 4 * BLOCK, BLOCK)]

    # --- rendering -----------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        from envs.multilander import drawing

        return self._output.show(drawing.draw_world(self))

    def close(self) -> None:
        if self._output is not None:
            self._output.close()


_OBS_LOW32, _OBS_HIGH32 = np.tile(OBS_LOW, 4), np.tile(OBS_HIGH, 4)
_INTEGERS = frozenset((int, np.int64, np.int32, np.intp))  # action types the fast path of _validate takes
# Every agent's view of the flat red-frame observation, one row each: red as is; blue with
# the blocks reordered (own team first), legs swapped, then x, vx, angle and omega negated.
_BLUE_VIEW = [b * BLOCK + c for b in (2, 3, 0, 1) for c in (0, 1, 2, 3, 4, 5, 7, 6)]
_BLUE_SIGN = [-1.0, 1.0, -1.0, 1.0, -1.0, -1.0, 1.0, 1.0] * 4
_VIEWS = np.array([[*range(4 * BLOCK)]] * 2 + [_BLUE_VIEW] * 2)
_VIEW_SIGNS = np.array([[1.0] * 4 * BLOCK] * 2 + [_BLUE_SIGN] * 2, dtype=np.float32)
_PX, _PY, _VX, _VY, _ANGLE, _OMEGA = COLUMNS
_MAIN_THRUST = ((0.0, DESCENDER_MAIN_FORCE), (0.0, ATTACKER_MAIN_FORCE)) * 2  # N, hull frame, in AGENTS order
_TAU = 2 * math.pi
_PARKED = pymunk.ShapeFilter(categories=0)  # collides with nothing
_SHOT_FILTERS = {i: pymunk.ShapeFilter(group=i + 1) for i in (1, 3)}  # never hits its own attacker


def _park(projectile: pymunk.Body) -> None:
    """Take a projectile out of play without removing it from the space (firing sets its whole state)."""
    projectile.position, projectile.velocity = PROJECTILE_PARKING, (0.0, 0.0)
    for shape in projectile.shapes:
        shape.filter = _PARKED
