"""Competitive 2v2 multi-lander: two teams (red, blue) of a descender and an attacker.

Reproduces the environment of seed 004 ("Environment" section) in Pymunk. All
physical quantities are SI: metres, kilograms, seconds, newtons, radians.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pymunk
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from envs.copies import CopyableGame
from envs.physics import COLUMNS, BodyReader
from envs.rendering import FrameOutput

# --- arena -------------------------------------------------------------------
FPS = 100  # physics steps per simulated second (seed 004)
EPISODE_SECONDS = 5.0  # an episode truncates for everyone after this much simulated time
FRAME_SKIP = 4  # physics steps per env step by default: agents decide at 25 Hz, each action held 40 ms
MAX_CYCLES = int(FPS * EPISODE_SECONDS) // FRAME_SKIP  # 125 env steps per episode at the default frame skip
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
PROJECTILE_COOLDOWN = 20  # physics steps (0.2 s) between two shots of one attacker
PROJECTILE_LIFETIME = 60  # physics steps (0.6 s, about 18 m of flight) before a projectile disappears
NOSE_OFFSET = 0.9  # m from the hull centre along its up axis, where projectiles spawn
PROJECTILE_PARKING = (0.0, -1000.0)  # m, far below the arena: where projectiles wait, colliding with nothing

# --- observation (seed 004) -------------------------------------------------
X_SCALE = ARENA_W / 2  # x_norm = x / 20 m
Y_SCALE = ARENA_H / 2  # y_norm = (y - PAD_REF_Y) / 13.33 m
PAD_REF_Y = HELIPAD_Y + LANDED_HEIGHT  # hull centre height when landed on the pad: y_norm = 0
VX_SCALE = X_SCALE / FPS  # vx_norm = vx * 20 / FPS  (LunarLander's convention)
VY_SCALE = Y_SCALE / FPS  # vy_norm = vy * 13.33 / FPS
OMEGA_SCALE = 20.0 / FPS  # omega_norm = omega * 20 / FPS  (LunarLander's convention)
X_BOUND = 1.0  # out of bounds when |x_norm| > 1: beyond the arena's side edges
Y_BOUND = (ARENA_H - PAD_REF_Y) / Y_SCALE  # ... or y_norm > 1.43: above the arena's top
BLOCK = 8  # floats per lander: x, y, vx, vy, angle, omega, left_contact, right_contact
SEEN_FLAGS = 2  # with view_radius: floats appended, 1 while the opponent descender / attacker is in view
OBS_LOW = np.array([-1.5, -0.5, -5.0, -5.0, -math.pi, -5.0, 0.0, 0.0], dtype=np.float32)
OBS_HIGH = np.array([1.5, 1.7, 5.0, 5.0, math.pi, 5.0, 1.0, 1.0], dtype=np.float32)
REWARD_MODES = ("net", "team", "own")
REWARD_SHAPES = ("task", "paper")

# --- reward "task" (the default): potential-based shaping, Ng et al. 1999 ----------
# A lander's potential; each env step pays its change, so a whole episode pays
# potential(end) - potential(start) whatever the path, plus the events below.
DISTANCE_WEIGHT = 100.0  # per normalized unit of hull distance to the pad's landed point
SPEED_WEIGHT = 100.0  # per normalized unit of speed |(vx, vy)|
ANGLE_WEIGHT = 50.0  # per radian of tilt
LEG_WEIGHT = 10.0  # per leg touching the ground
OUT_OF_BOUNDS_COST = 100.0  # potential while out of bounds: leaving costs it once, coming back refunds it
APPROACH_WEIGHT = 50.0  # attacker: per normalized unit of distance to the opposing descender
HOLD_REWARD = 50.0  # per second with both legs on the pad (|x| < HELIPAD_HALF_W), descenders only
CRASH_PENALTY = 150.0  # once per episode, at the lander's first crash (below)
CRASH_SPEED = 5.0  # m/s: a crash is the hull touching the ground, or a leg touching it faster than this
DRAW_BAND = 100.0  # |net episode reward| within this is a draw: 90% of mirror games fall inside (see Rewards)

# --- reward "paper": seed 004's literal formula, per physics step ---------------
PAPER_DISTANCE_WEIGHT = 10.0  # -10 * dist
PAPER_SPEED_WEIGHT = 15.0  # -15 * speed
PAPER_LEG_REWARD = 0.5  # per leg in contact with any ground
OUT_OF_BOUNDS_PENALTY = 20.0  # subtracted from an agent's own reward on every physics step it is out
PAPER_DRAW_BAND = 150.0  # the same under the paper's shape

INFO_KEYS = (
    "reward_own",
    "reward_distance",
    "reward_speed",
    "reward_angle",
    "reward_legs",
    "reward_hold",
    "reward_approach",
    "reward_disruption",
    "reward_crash",
    "reward_bounds",
)
# Which of the four landers, in AGENTS order, are descenders.
_DESCENDER = (True, False, True, False)

# --- agents ------------------------------------------------------------------
AGENTS = ("red_descender", "red_attacker", "blue_descender", "blue_attacker")
TEAMS = ("red", "blue")
NOOP, LEFT, MAIN, RIGHT, FIRE = range(5)
MIRROR_ACTION = (NOOP, RIGHT, MAIN, LEFT, FIRE)  # the right-hand team's canonical action -> physical action

_COLL_GROUND, _COLL_HULL, _COLL_LEG, _COLL_PROJECTILE = 1, 2, 3, 4
_COLORS = {  # descenders light, attackers dark (seed 004, Fig. 1)
    "red_descender": (240, 120, 120),
    "red_attacker": (150, 25, 25),
    "blue_descender": (120, 160, 240),
    "blue_attacker": (25, 45, 150),
}


class MultiLanderEnv(ParallelEnv, CopyableGame):
    """Two teams of landers fight over a central pad; zero-sum.

    Each team has a ``descender``, rewarded for resting near the pad, and an
    ``attacker`` that can fire projectiles and ram. The teams spawn in the two
    top corners, which team on which side drawn each episode (``red_right``;
    seed 004 always put red on the left: see ``_build_world`` for why it is
    drawn); the terrain is random each episode and mirror-symmetric about the
    pad, so the colours are equal.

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

    With ``view_radius`` set (metres), each agent sees an opponent only while
    its hull is within that distance of the agent's own: a hidden opponent's
    block reads 0, and the observation grows to ``Box(34,)``, its last two
    floats 1 while the opposing descender and attacker are in view (seed 000's
    partial observability: where the opponents fly must then be remembered,
    not read). Teammates are always in view.

    **Side-canonical**: each team sees the world as if it had spawned on the
    left. For the team on the right, x, vx, angle and omega are negated, the
    left/right contacts swapped, and its actions 1 and 3 swapped, so a team
    plays either colour on either side unchanged.

    ## Rewards
    ``reward_shape="task"`` (default) pays for the task, holding the pad, by
    potential-based shaping (Ng et al. 1999, as Gymnasium's LunarLander):
    every env step pays the change of each lander's potential, so an episode
    pays ``potential(end) - potential(start)`` whatever the path, plus events.
    A descender's potential is ``-100 dist - 100 speed - 50 |angle| + 10 per
    leg on the ground`` (normalized units of the clipped observation,
    radians) and ``-100`` while out of bounds, so leaving costs 100 once and
    coming back refunds it: no per-step stream. It also earns ``+50`` per
    second with both legs on the pad and ``-150`` once, at its first crash
    (the hull touching the ground, or a leg touching it faster than
    ``CRASH_SPEED``, 5 m/s). An attacker's own reward is its own crash and
    bounds terms, an approach potential ``-50 * distance`` to the opposing
    descender, and *disruption*: minus the opposing descender's own reward.
    That is its signal where it trains alone (``single``, the curriculum's
    isolation phase: reach the opposing descender, knock it off its course);
    in the team games its signal is the net reward, which its shots and rams
    move through the opposing descender's reward. The team reward ``R_T`` is
    its descender's own reward plus its attacker's crash and bounds terms
    (seed 004: team rewards come from the descenders).

    Measured on seeds 0-19, a descender alone (others noop, ``reward="own"``,
    either colour): the scripted pad-lander earns a median 207 (min 25; on
    the pad at the end in 20 of 20), hovering at the spawn point 4 (-5 to
    14), random -144 and noop -174 (it crashes; -810 when it slides off the
    arena and falls). Every seed ranks pad-lander > hover > noop, by at least
    15 and 59. The scripted team beats a noop or random team by more than
    the draw band in 20 of 20 games in each colour (net at least 122).
    A descender's episode returns stay within about [-850, 250], and one env
    step pays at most about 250 either way (net, scripted and random teams,
    a crash included): LunarLander's scale, where SB3's PPO defaults with
    return-std reward scaling (``ppo.normalize_reward``) work.

    ``reward_shape="paper"`` is seed 004's literal formula, for reproduction:
    per physics step, a descender gets ``-10 dist - 15 speed + 0.5`` per leg
    in contact with any ground, and every agent ``-20`` on each physics step
    it is out of bounds; ``R_T`` sums the team's own rewards. Its measured
    pathology (20 seeds, descender alone): hovering at the spawn point
    (-7.7k) earns more than landing on the pad (-10.3k), because the speed
    term adds up to a cost proportional to path length; the leg bonus pays
    any ground contact, so noop collects more of it than a lander; and the
    out-of-bounds stream dominates net rewards (a lander that slides out
    hands the other team +20 per physics step for the rest of the episode).

    ``reward="net"`` (default) gives every agent ``R_T - R_other`` (red +
    blue = 0 each step), ``"team"`` gives ``R_T``, ``"own"`` the agent's own
    reward. ``infos[agent]`` holds the agent's own reward, ``reward_own``, and
    its parts (``INFO_KEYS``; parts a shape lacks are 0).

    A game whose ``|net|`` ends within ``DRAW_BAND`` (100; ``PAPER_DRAW_BAND``,
    150, under the paper's shape) is a draw; tournaments and reports score
    games so. Mirror games, the scripted team against itself on seeds
    100-199, measure the noise: ``|net|`` median 15, 90th percentile 91,
    maximum 292 ("task"); median 17, 90th percentile 145, maximum 358
    ("paper"). Two identical teams contest one pad, and bang-bang control
    turns the solver's floating-point asymmetries (1e-13 m) into different
    actions within about 30 env steps, so one side keeps the pad; the band
    makes 90% of mirror games draws, and a scripted team still beats noop and
    random teams by more than it in every game of 20 seeds, both colours.

    ## Episode Termination
    None: after 5 simulated seconds (``max_cycles`` env steps, 125 at the
    default frame skip) every agent truncates.

    ## Arguments
    :param render_mode: ``None``, ``"rgb_array"`` (600x400 frames, headless) or ``"human"``
    :param options: ``reward`` (``"net"``, ``"team"``, ``"own"``), ``reward_shape`` (``"task"``, ``"paper"``),
        ``frame_skip`` (physics steps per env step, int > 0, default 4: each action is held for them, as in Atari;
        seed 004 decided every physics step, ``frame_skip=1``), ``max_cycles`` (env steps, int > 0; default 5 s of
        physics), ``out_of_bounds_cost`` (the task shape's cost of being out of bounds, a number >= 0, default
        ``OUT_OF_BOUNDS_COST``) and ``view_radius`` (m, a positive number, default None: every lander in view; see
        Observation Space); any other option raises ValueError

    ``reset(options=...)`` takes no options. A pickled env unpickles as a
    fresh one built from the same options, with its own generator (PettingZoo's
    ``EzPickle``; SuperSuit's vector copies); ``copy.deepcopy`` is a snapshot of
    the running episode, equal to rounding error (``envs.copies``).

    ## Version History
    v0: initial release; the task reward, the frame skip and the drawn sides became the defaults.
    """

    metadata: dict[str, Any] = {
        "name": "multilander_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": FPS / FRAME_SKIP,  # one frame per env step is real time (the instance's follows frame_skip)
        "is_parallelizable": True,
    }

    def __init__(self, render_mode: str | None = None, **options: Any):
        CopyableGame.__init__(self, render_mode=render_mode, **options)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"multilander: unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}"
            )
        valid = ["frame_skip", "max_cycles", "out_of_bounds_cost", "reward", "reward_shape", "view_radius"]
        unknown = set(options) - set(valid)
        if unknown:
            raise ValueError(f"multilander: unknown option(s) {sorted(unknown)}; valid: {valid}")
        self.reward_mode = options.get("reward", "net")
        if self.reward_mode not in REWARD_MODES:
            raise ValueError(f"multilander: unknown reward {self.reward_mode!r}; valid: {list(REWARD_MODES)}")
        self.reward_shape = options.get("reward_shape", "task")
        if self.reward_shape not in REWARD_SHAPES:
            raise ValueError(f"multilander: unknown reward_shape {self.reward_shape!r}; valid: {list(REWARD_SHAPES)}")
        self.frame_skip = options.get("frame_skip", FRAME_SKIP)
        if not isinstance(self.frame_skip, int) or isinstance(self.frame_skip, bool) or self.frame_skip <= 0:
            raise ValueError(f"multilander: frame_skip must be a positive int, got {self.frame_skip!r}")
        self.max_cycles = options.get("max_cycles", max(1, int(FPS * EPISODE_SECONDS) // self.frame_skip))
        if not isinstance(self.max_cycles, int) or self.max_cycles <= 0:
            raise ValueError(f"multilander: max_cycles must be a positive int, got {self.max_cycles!r}")
        self.out_of_bounds_cost = options.get("out_of_bounds_cost", OUT_OF_BOUNDS_COST)
        if (
            isinstance(self.out_of_bounds_cost, bool)
            or not isinstance(self.out_of_bounds_cost, (int, float))
            or not (self.out_of_bounds_cost >= 0)
        ):
            raise ValueError(f"multilander: out_of_bounds_cost must be a number >= 0, got {self.out_of_bounds_cost!r}")
        self.view_radius = options.get("view_radius")
        if self.view_radius is not None and (
            isinstance(self.view_radius, bool)
            or not isinstance(self.view_radius, (int, float))
            or not (0 < self.view_radius < math.inf)
        ):
            raise ValueError(f"multilander: view_radius must be a positive number of metres, got {self.view_radius!r}")
        self.draw_band = DRAW_BAND if self.reward_shape == "task" else PAPER_DRAW_BAND
        self.metadata = {**self.metadata, "render_fps": FPS / self.frame_skip}  # one frame per env step is real time
        self.render_mode = render_mode
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        low, high = np.tile(OBS_LOW, 4), np.tile(OBS_HIGH, 4)
        if self.view_radius is not None:
            low, high = (
                np.append(low, np.zeros(SEEN_FLAGS, np.float32)),
                np.append(high, np.ones(SEEN_FLAGS, np.float32)),
            )
        obs_space = spaces.Box(low, high, dtype=np.float32)
        # PettingZoo asks for the same space object on every call (seeding relies on it).
        self._observation_spaces = {a: obs_space for a in AGENTS}
        self._action_spaces = {a: spaces.Discrete(5 if a.endswith("attacker") else 4) for a in AGENTS}
        self.np_random, _ = seeding.np_random(None)
        self._output = FrameOutput(render_mode, self.metadata["render_fps"]) if render_mode else None
        self.space: pymunk.Space | None = None

    def observation_space(self, agent: str) -> spaces.Box:
        """``agent``'s observation space (every seat's is the same).

        :param agent: one of ``possible_agents``; ValueError otherwise
        """
        self._check_agent_name(agent)
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``agent``'s action space: ``Discrete(4)`` for a descender, ``Discrete(5)`` for an attacker (its 5th: fire).

        :param agent: one of ``possible_agents``; ValueError otherwise
        """
        self._check_agent_name(agent)
        return self._action_spaces[agent]

    def _check_agent_name(self, agent: str) -> None:
        if agent not in AGENTS:
            raise ValueError(f"multilander: unknown agent {agent!r}; valid: {list(AGENTS)}")

    # --- episode -------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """PettingZoo's ``reset``: a new episode from ``seed``; every seat's first observation and info.

        :param seed: seeds the env's generator, which draws the terrain, the sides and the spawn jitter; None: the
            generator goes on from its state (a fresh env's is unseeded)
        :param options: ignored: the lander takes no reset options
        """
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        self.agents = list(AGENTS)
        self.num_steps = 0
        self.physics_steps = 0
        self._build_world()
        obs = self._observe()
        self._potentials = self._potential()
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
        pad_y = ys_right[len(xs_right) - len(pad_x) :]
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
        self._hull_index: dict[pymunk.Shape, int] = {}
        # Which team spawns on the right is drawn per episode. Chipmunk's contacts between landers are
        # not mirror-exact, and the team on the right wins more shoves: in scripted mirror games (seeds
        # 1000-1599, decided beyond the draw band) it won 33 of 41 as blue and 30 of 40 as red. With red
        # always on the left, blue won 33 of 41 on seeds 1000-1299; with the side drawn, 22 of 45.
        self.red_right = bool(rng.integers(2))
        for i in range(len(AGENTS)):
            role, sign = i % 2, (1.0 if (i < 2) != self.red_right else -1.0)
            pos = (sign * (SPAWN_X[role] + jitter[role, 0]), SPAWN_Y + jitter[role, 1])
            vel = (sign * velocity[role, 0], velocity[role, 1])
            self._add_lander(space, i, pos, vel)
        self._views, self._view_signs, self._action_maps = _SIDE_TABLES[self.red_right]
        self.leg_contacts = [0] * 8  # ground contacts of each leg (left, right per lander)
        space.on_collision(_COLL_LEG, _COLL_GROUND, begin=self._leg_begin, separate=self._leg_separate)
        self.crashed = [False] * 4  # whose hull has touched the ground this episode
        self._crashes: list[int] = []  # landers whose hull first touched the ground during this env step
        space.on_collision(_COLL_HULL, _COLL_GROUND, begin=self._hull_begin)
        self.projectiles: list[tuple[pymunk.Body, int, int]] = []  # (body, expiry step, shooter)
        shots = -(-PROJECTILE_LIFETIME // PROJECTILE_COOLDOWN)  # most projectiles one attacker has in flight
        self._projectile_pool = {i: [self._add_projectile(space) for _ in range(shots)] for i in (1, 3)}
        self.cooldown = [0, 0, 0, 0]  # env steps until each lander may fire again
        self._hull_reader = BodyReader(space, self.hulls)

    def _add_lander(self, space: pymunk.Space, i: int, pos: tuple[float, float], vel: tuple[float, float]) -> None:
        group = i + 1  # shapes of one lander (and its projectiles) never collide with each other
        hull = pymunk.Body(HULL_MASS, pymunk.moment_for_poly(HULL_MASS, HULL_POLY))
        hull.position, hull.velocity = pos, vel
        shape = pymunk.Poly(hull, HULL_POLY)
        shape.friction, shape.elasticity = 0.6, 0.1
        shape.collision_type = _COLL_HULL
        shape.filter = pymunk.ShapeFilter(group=group)
        space.add(hull, shape)
        self._hull_index[shape] = i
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
            space.add(leg, leg_shape, pivot, spring, limit)
            self._leg_index[leg_shape] = len(self.legs)
            self.legs.append(leg)

    def _leg_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        leg = self._leg_index[arbiter.shapes[0]]
        self.leg_contacts[leg] += 1
        if self.hulls[leg // 2].velocity.length > CRASH_SPEED:  # touchdown too hard for the legs to take
            self._crash(leg // 2)

    def _hull_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self._crash(self._hull_index[arbiter.shapes[0]])

    def _crash(self, i: int) -> None:
        if not self.crashed[i]:
            self.crashed[i] = True
            self._crashes.append(i)

    def _leg_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        leg = self._leg_index.get(arbiter.shapes[0])
        if leg is not None:
            self.leg_contacts[leg] -= 1

    def step(self, actions: dict[str, Any]):
        """PettingZoo's ``step``: apply every live seat's action for ``frame_skip`` physics frames; observations,
        rewards, terminations, truncations and infos of the seats that acted.

        :param actions: seat -> action for all four seats, an integer in the seat's ``Discrete`` space, side-canonical
            (the right-hand team's 1 and 3 are swapped back here); ValueError for anything else
        """
        physical = self._validate(actions)
        paper = self.reward_shape == "paper"
        paper_parts = [[0.0, 0.0, 0.0, 0.0] for _ in range(4)]
        self._crashes = []
        space = self.space
        assert space is not None  # _validate raised unless reset() built the world
        engines = self._engines(physical)
        for sub in range(self.frame_skip):  # each action is held for frame_skip physics steps
            for push, force, point in engines:  # pymunk clears forces after every physics step
                push(force, point)
            self._count_down(physical, fire=sub == 0)
            space.step(1.0 / FPS)
            self.physics_steps += 1
            while self.projectiles and self.projectiles[0][1] <= self.physics_steps:
                body, _, shooter = self.projectiles.pop(0)
                _park(body)
                self._projectile_pool[shooter].append(body)
            if paper:  # seed 004's formula is per physics step
                self._read_state()
                for i, parts in enumerate(self._paper_reward()):
                    paper_parts[i] = [p + q for p, q in zip(paper_parts[i], parts)]
        self.num_steps += 1
        obs = self._observe(read=not paper)  # the paper's loop has just read the last physics step
        if paper:
            own = [sum(parts) for parts in paper_parts]
            team, infos = own, self._paper_infos(own, paper_parts)
        else:
            own, team, infos = self._task_reward()
        if self.reward_mode == "own":
            r0, r1, r2, r3 = own
        else:
            r0 = r1 = team[0] + team[1]  # team rewards
            r2 = r3 = team[2] + team[3]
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

    def _engines(self, physical: list[int]) -> list[tuple[Any, tuple[float, float], tuple[float, float]]]:
        """The engine forces of this env step's actions: ``(apply_force_at_local_point, force, point)`` per firing
        engine, applied again at every physics step (one lookup per env step, not per physics step)."""
        engines = []
        for i, hull in enumerate(self.hulls):
            a = physical[i]
            if a == MAIN:
                engines.append((hull.apply_force_at_local_point, _MAIN_THRUST[i], (0.0, 0.0)))
            elif a == LEFT:  # exhaust right of the hull's top: turns CCW, pushes left
                engines.append((hull.apply_force_at_local_point, (-SIDE_FORCE, 0.0), SIDE_ARM))
            elif a == RIGHT:
                engines.append((hull.apply_force_at_local_point, (SIDE_FORCE, 0.0), (-SIDE_ARM[0], SIDE_ARM[1])))
        return engines

    def _count_down(self, physical: list[int], fire: bool) -> None:
        """One physics step of the attackers' guns: shots only if ``fire`` (an env step's first physics step)."""
        cooldown = self.cooldown
        if fire:
            for i in (1, 3):  # only attackers fire
                if physical[i] == FIRE and cooldown[i] == 0:
                    self._fire(i)
        for i in (1, 3):
            if cooldown[i]:
                cooldown[i] -= 1

    def _validate(self, actions: dict[str, Any]) -> list[int]:
        """Physical actions in ``AGENTS`` order; ValueError for anything but a full dict of valid actions."""
        if not self.agents:
            raise ValueError("multilander: step() called after the episode ended; call reset()")
        try:  # the common case, a dict of the 4 agents with in-range integers, costs one pass
            a0, a1, a2, a3 = actions[AGENTS[0]], actions[AGENTS[1]], actions[AGENTS[2]], actions[AGENTS[3]]
            if (
                len(actions) == 4
                and type(a0) in _INTEGERS
                and type(a1) in _INTEGERS
                and type(a2) in _INTEGERS
                and type(a3) in _INTEGERS
                and 0 <= a0 < 4
                and 0 <= a1 < 5
                and 0 <= a2 < 4
                and 0 <= a3 < 5
            ):
                m = self._action_maps
                return [m[0][a0], m[1][a1], m[2][a2], m[3][a3]]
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
            n = self._action_spaces[agent].n
            if type(a) is not int:  # numpy scalars and 0-d arrays are fine if integral
                try:
                    value = int(a)
                    a = value if value == a else None
                except (TypeError, ValueError, OverflowError):
                    a = None
            if a is None or not 0 <= a < n:
                raise ValueError(f"multilander: action {actions[agent]!r} for {agent} is outside Discrete({n})")
            physical.append(self._action_maps[i][a])
        return physical

    def _add_projectile(self, space: pymunk.Space) -> pymunk.Body:
        """A projectile, parked in the space until an attacker fires it."""
        body = pymunk.Body(PROJECTILE_MASS, pymunk.moment_for_poly(PROJECTILE_MASS, PROJECTILE_POLY))
        shape = pymunk.Poly(body, PROJECTILE_POLY)
        shape.elasticity, shape.friction = 0.3, 0.5
        shape.collision_type = _COLL_PROJECTILE
        _park(body)
        space.add(body, shape)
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
        self.projectiles.append((body, self.physics_steps + PROJECTILE_LIFETIME, i))
        self.cooldown[i] = PROJECTILE_COOLDOWN

    # --- state, observations, rewards ----------------------------------------
    # The hot path: one batched read of every body (envs.physics), then plain
    # floats in one pass and a few whole-array numpy operations; a numpy
    # version of the per-lander arithmetic was slower at this size.
    # See benchmarks/env_speed.py.
    def _read_state(self) -> list[float]:
        """Read every lander once into ``self._state``: the 32 unclipped normalized floats of the
        four blocks in the world frame (``lander_states``)."""
        f, offsets = self._hull_reader.rows()
        c = self.leg_contacts
        state: list[float] = []
        for i in range(4):
            o = offsets[i]
            state += (
                f[o + _PX] / X_SCALE,
                (f[o + _PY] - PAD_REF_Y) / Y_SCALE,
                f[o + _VX] * VX_SCALE,
                f[o + _VY] * VY_SCALE,
                (f[o + _ANGLE] + math.pi) % _TAU - math.pi,
                f[o + _OMEGA] * OMEGA_SCALE,
                1.0 if c[2 * i] else 0.0,
                1.0 if c[2 * i + 1] else 0.0,
            )
        self._state = state
        return state

    def _observe(self, read: bool = True) -> dict[str, np.ndarray]:
        """Every agent's observation of the current state (read afresh unless ``read`` is False)."""
        red = np.array(self._read_state() if read else self._state, dtype=np.float32)
        np.minimum(np.maximum(red, _OBS_LOW32, out=red), _OBS_HIGH32, out=red)
        self._clipped = red.tolist()
        views = red.take(self._views)  # (4, 32): one row per agent, none shared
        views *= self._view_signs
        if self.view_radius is not None:
            views = self._hide_far_opponents(views)
        return {AGENTS[0]: views[0], AGENTS[1]: views[1], AGENTS[2]: views[2], AGENTS[3]: views[3]}

    def _hide_far_opponents(self, views: np.ndarray) -> np.ndarray:
        """``views`` (4, 32) with each agent's opponents beyond ``view_radius`` blanked, and the seen flags
        appended: (4, 34)."""
        xy = np.asarray(self._state).reshape(4, BLOCK)[:, :2] * (X_SCALE, Y_SCALE)  # m, offsets cancel below
        d = xy[:, None, :] - xy[None, :, :]
        apart = np.hypot(d[..., 0], d[..., 1])  # (4, 4) hull distances, m
        seen = np.zeros((4, SEEN_FLAGS), dtype=np.float32)
        for i in range(4):
            for k, j in enumerate((2, 3) if i < 2 else (0, 1)):  # opposing descender, attacker
                if apart[i, j] <= self.view_radius:
                    seen[i, k] = 1.0
                else:
                    views[i, (2 + k) * BLOCK : (3 + k) * BLOCK] = 0.0
        return np.concatenate([views, seen], axis=1)

    def _potential(self) -> list[tuple[float, float, float, float, float, float]]:
        """Each lander's task potential in parts: (distance, speed, angle, legs, approach, bounds).

        Read from the state clipped to the observation box (``OBS_LOW``..``OBS_HIGH``), so a lander
        falling away out of bounds costs a bounded amount.
        """
        s = self._clipped
        out = []
        for i in range(4):
            b = i * BLOCK
            x, y, vx, vy, angle = s[b], s[b + 1], s[b + 2], s[b + 3], s[b + 4]
            bounds = -self.out_of_bounds_cost if x > X_BOUND or x < -X_BOUND or y > Y_BOUND else 0.0
            if _DESCENDER[i]:
                out.append(
                    (
                        -DISTANCE_WEIGHT * math.hypot(x, y),
                        -SPEED_WEIGHT * math.hypot(vx, vy),
                        -ANGLE_WEIGHT * abs(angle),
                        LEG_WEIGHT * (s[b + 6] + s[b + 7]),
                        0.0,
                        bounds,
                    )
                )
            else:
                t = (i + 1) % 4 * BLOCK  # the opposing descender's block
                out.append((0.0, 0.0, 0.0, 0.0, -APPROACH_WEIGHT * math.hypot(s[t] - x, s[t + 1] - y), bounds))
        return out

    def _task_reward(self) -> tuple[list[float], list[float], dict[str, dict]]:
        """Own rewards, team shares (what each agent adds to its team's reward) and infos, for this env step.

        Plain tuples in a fixed order (distance, speed, angle, legs, hold, approach, crash, bounds) on the
        hot path; every info dict is built once, in ``INFO_KEYS``'s order.
        """
        now = self._potential()
        before, self._potentials = self._potentials, now
        s, crashes = self._state, self._crashes
        hold_step = HOLD_REWARD * self.frame_skip / FPS
        parts = []
        for i in range(4):
            n, p, b = now[i], before[i], i * BLOCK
            on_pad = _DESCENDER[i] and s[b + 6] and s[b + 7] and abs(s[b]) * X_SCALE < HELIPAD_HALF_W
            crash = -CRASH_PENALTY if i in crashes else 0.0
            hold = hold_step if on_pad else 0.0
            parts.append((n[0] - p[0], n[1] - p[1], n[2] - p[2], n[3] - p[3], hold, n[4] - p[4], crash, n[5] - p[5]))
        own, team, disruption = [0.0] * 4, [0.0] * 4, [0.0] * 4
        for i in (0, 2):  # descenders first: an attacker's disruption is the opposing descender's loss
            own[i] = team[i] = sum(parts[i])
        for i in (1, 3):
            attacker = parts[i]
            team[i] = attacker[6] + attacker[7]
            disruption[i] = -own[(i + 1) % 4]
            own[i] = team[i] + attacker[5] + disruption[i]
        infos = {}
        for i, agent in enumerate(AGENTS):
            distance, speed, angle, legs, hold, approach, crash, bounds = parts[i]
            infos[agent] = {
                "reward_own": own[i],
                "reward_disruption": disruption[i],
                "reward_distance": distance,
                "reward_speed": speed,
                "reward_angle": angle,
                "reward_legs": legs,
                "reward_hold": hold,
                "reward_approach": approach,
                "reward_crash": crash,
                "reward_bounds": bounds,
            }
        return own, team, infos

    def _paper_reward(self) -> list[tuple[float, float, float, float]]:
        """Seed 004's per-physics-step reward of each lander, in parts: (distance, speed, legs, bounds)."""
        s = self._state
        out = []
        for i in range(4):
            b = i * BLOCK
            x, y = s[b], s[b + 1]
            bounds = -OUT_OF_BOUNDS_PENALTY if x > X_BOUND or x < -X_BOUND or y > Y_BOUND else 0.0
            if _DESCENDER[i]:
                out.append(
                    (
                        -PAPER_DISTANCE_WEIGHT * math.hypot(x, y),
                        -PAPER_SPEED_WEIGHT * math.hypot(s[b + 2], s[b + 3]),
                        PAPER_LEG_REWARD * (s[b + 6] + s[b + 7]),
                        bounds,
                    )
                )
            else:
                out.append((0.0, 0.0, 0.0, bounds))
        return out

    @staticmethod
    def _paper_infos(own: list[float], parts: list[list[float]]) -> dict[str, dict]:
        infos = {}
        for i, agent in enumerate(AGENTS):
            info = dict.fromkeys(INFO_KEYS, 0.0)
            info["reward_own"] = own[i]
            info["reward_distance"], info["reward_speed"], info["reward_legs"], info["reward_bounds"] = parts[i]
            infos[agent] = info
        return infos

    @property
    def lander_states(self) -> np.ndarray:
        """(4, 8) float64: every lander's unclipped normalized block in the world frame (x to the right), in
        ``AGENTS`` order."""
        return np.array(self._state).reshape(4, BLOCK)

    def landed(self) -> list[bool]:
        """Which landers are descenders resting on the pad now: both legs down and the hull over the pad
        (attackers never land)."""
        s = self._state
        return [
            _DESCENDER[i] and bool(s[b + 6] and s[b + 7]) and abs(s[b]) * X_SCALE < HELIPAD_HALF_W
            for i, b in enumerate(range(0, 4 * BLOCK, BLOCK))
        ]

    def out_of_bounds(self) -> list[bool]:
        """Which landers are outside the arena now (from the unclipped state)."""
        s = self._state
        return [abs(s[b]) > X_BOUND or s[b + 1] > Y_BOUND for b in range(0, 4 * BLOCK, BLOCK)]

    # --- rendering -----------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """The current frame (``rgb_array``: HxWx3 uint8; ``human``: shown in a window), or None without a render
        mode."""
        if self.render_mode is None:
            return None
        from envs.multilander import drawing  # deferred: pygame only when rendering

        assert self._output is not None  # made with render_mode
        return self._output.show(drawing.draw_world(self))

    def close(self) -> None:
        """Close the window, if one was opened."""
        if self._output is not None:
            self._output.close()


_OBS_LOW32, _OBS_HIGH32 = np.tile(OBS_LOW, 4), np.tile(OBS_HIGH, 4)
_INTEGERS = frozenset((int, np.int64, np.int32, np.intp))  # action types the fast path of _validate takes


def _side_tables(red_right: bool):
    """Every agent's view of the flat world-frame state and its physical actions, for one side assignment.

    A view puts the agent's own team's blocks first; the team on the right sees the world mirrored
    (legs swapped, then x, vx, angle and omega negated) and has its actions 1 and 3 swapped.
    """
    views, signs, actions = [], [], []
    for agent in range(4):
        team = agent // 2
        mirrored = (team == 0) == red_right
        order = (0, 1, 2, 3) if team == 0 else (2, 3, 0, 1)
        legs = (0, 1, 2, 3, 4, 5, 7, 6) if mirrored else tuple(range(BLOCK))
        views.append([b * BLOCK + c for b in order for c in legs])
        signs.append(([-1.0, 1.0, -1.0, 1.0, -1.0, -1.0, 1.0, 1.0] if mirrored else [1.0] * BLOCK) * 4)
        actions.append(MIRROR_ACTION if mirrored else (NOOP, LEFT, MAIN, RIGHT, FIRE))
    return np.array(views), np.array(signs, dtype=np.float32), actions


_SIDE_TABLES = {red_right: _side_tables(red_right) for red_right in (False, True)}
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


# --- the game's contract with selfplay (see envs.registry.EnvEntry) ------------
SIDES = ("red", "blue")
ACTION_NAMES = {"descender": ("noop", "left", "main", "right"), "attacker": ("noop", "left", "main", "right", "fire")}
OBS_BLOCKS = ("own_descender", "own_attacker", "opponent_descender", "opponent_attacker")
"""The four BLOCK-float blocks of every observation, in order (side-canonical: the agent's team first)."""
BLOCK_FIELDS = ("x", "y", "vx", "vy", "angle", "omega", "left", "right")


def seat_role(seat: str) -> str:
    """``red_descender`` -> ``descender``.

    :param seat: one of ``AGENTS``
    """
    return seat.split("_", 1)[1]


def seat_side(seat: str) -> str:
    """``red_descender`` -> ``red``.

    :param seat: one of ``AGENTS``
    """
    return seat.split("_", 1)[0]


def seating(env, players: int, leg: int) -> tuple[list[tuple[str, ...]], dict | None]:
    """The seats of each of the two players (leg 0: the first plays red), and no reset options.

    :param env: the lander env
    :param players: 2, one player per team
    :param leg: 0: the first player plays red, 1: blue
    """
    sides = [tuple(a for a in env.possible_agents if seat_side(a) == side) for side in SIDES]
    return [sides[(i + leg) % players] for i in range(players)], None


def result(env, returns: list[float], infos: list[dict]) -> dict:
    """Places from the first player's net episode reward: a draw within +-``draw_band``.

    :param env: the finished game (or a wrapper of it), whose ``draw_band`` decides draws
    :param returns: each player's episode return (its first seat's), first player first; only the first is read,
        and it must be the net reward: a game with another ``reward`` is a ValueError
    :param infos: each player's first seat's last info; unused
    :return: ``{"places": [...]}``: ``[1, 2]``, ``[2, 1]`` or ``[1, 1]``
    """
    game = env.unwrapped
    if game.reward_mode != "net":
        raise ValueError(f"multilander: places come from the net reward; this game's reward is {game.reward_mode!r}")
    net, band = returns[0], game.draw_band
    return {"places": [1, 2] if net > band else [2, 1] if net < -band else [1, 1]}
