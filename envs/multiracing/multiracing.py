"""Competitive N-car racing on a random closed track (seed 002's multi-car CarRacing), in Pymunk.

All physical quantities are SI: metres, kilograms, seconds, newtons, radians.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pymunk
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from envs.copies import CopyableGame
from envs.physics import BodyReader
from envs.rendering import FrameOutput

# --- simulation ----------------------------------------------------------------
FPS = 50  # physics steps per simulated second; one env step is one physics step (CarRacing's 50)
MAX_CYCLES = 1000  # env steps before every car truncates (20 s)
MAX_CARS = 4

# --- track -------------------------------------------------------------------
TRACK_CHECKPOINTS = 12  # random control points around the circle (CarRacing's 12)
TRACK_HARMONICS = 4  # the radius profile keeps this many harmonics: fewer = smoother tracks
TRACK_SAMPLES = 720  # points of the smoothed loop before it is cut into tiles
TRACK_RAD = 40.0  # m, control points lie at radius U(TRACK_RAD / 3, TRACK_RAD)
TRACK_WIDTH = 12.0  # m, road width (cars are 2 m wide: four fit side by side)
TILE_LENGTH = 4.0  # m, centre-line length of one tile; K = round(track length / TILE_LENGTH)
PLAYFIELD = 1.5 * TRACK_RAD + 10.0  # m, a car with |x| or |y| beyond this has left the playfield
MAX_TURN_PER_TILE = 0.35  # rad, tracks that turn sharper than this between tiles are redrawn

# --- cars ----------------------------------------------------------------------
CAR_LENGTH, CAR_WIDTH = 4.4, 2.0  # m
CAR_MASS = 1000.0  # kg
WHEELBASE = 2.8  # m, axles at +-1.4 m from the centre of mass
MAX_STEER = 0.5  # rad, front wheel angle at steering = +-1 (positive turns left)
ENGINE_FORCE = 8000.0  # N at gas = 1 (0.8 g)
BRAKE_FORCE = 12000.0  # N at brake = 1 (1.2 g), never reverses the car
DRAG = 8.0  # N / (m/s)^2, air drag: top speed sqrt(ENGINE_FORCE / DRAG) = 31.6 m/s
ROLLING = 0.015  # of the car's weight, rolling resistance on the road
GRASS_ROLLING = 0.25  # ... and on grass
GRIP = 1.3  # tyre friction coefficient on the road: up to 1.3 g of sideways force
GRASS_GRIP = 0.45  # ... on grass
GRAVITY = 9.81  # m/s^2, for the tyres' load
GRID_GAP = 7.0  # m between grid rows, behind the start line
GRID_OFFSET = 2.5  # m, grid columns sit this far left / right of the centre line

# --- actions -------------------------------------------------------------------
# Each car's action is symmetric, Box(-1, 1, (3,)), as SB3 recommends: a fresh Gaussian
# policy's mean action (about 0) must already drive, or PPO never sees a tile reward.
# steering = a[0]; gas: piecewise linear in a[1], 0 at -1, GAS_AT_ZERO at 0, 1 at +1;
# brake: 0 up to a[2] = BRAKE_FROM, then linear to 1 at a[2] = +1.
GAS_AT_ZERO = 0.5  # gas at a[1] = 0: the zero action drives at 4000 N (top speed 22 m/s)
BRAKE_FROM = 0.5  # a[2] above this brakes: uniform random actions brake a quarter of the time, not half
NOOP_ACTION = (0.0, -1.0, -1.0)  # wheels straight, both pedals released: the car coasts to a stop

# --- rewards (seed 002) --------------------------------------------------------
STEP_PENALTY = 0.1  # every step
TILE_REWARD = 1000.0  # shared over the K tiles, weighted by 1 - previous_cars / total_cars
OUT_PENALTY = 100.0  # leaving the playfield (ends the episode)
BACKWARDS_PENALTY = 0.5  # per radian beyond-pi/2 heading error per step, on the road

# --- observations --------------------------------------------------------------
RAY_ANGLES = (-1.5708, -0.7854, -0.3927, 0.0, 0.3927, 0.7854, 1.5708)  # rad from the heading
RAY_RANGE = 40.0  # m, rays longer than this read 1
LOOKAHEAD = (8.0, 16.0, 32.0)  # m along the centre line, for the curvature-ahead features
SPEED_SCALE = 30.0  # m/s
OMEGA_SCALE = 3.0  # rad/s
REL_POS_SCALE = 50.0  # m
PIXELS = 64  # side of the pixel observation
VIEW_M = 36.0  # m of track across the pixel observation
OBS_TYPES = ("vector", "pixels")
VECTOR_BASE = len(RAY_ANGLES) + 5 + len(LOOKAHEAD)  # features before the other cars' blocks
_RAY_ANGLES = np.asarray(RAY_ANGLES)[None]
ABSENT_CAR = (-5.0, 0.0, 0.0, 0.0)  # the block of a car slot nobody fills (obs_cars > num_cars)
_ABSENT_BLOCK = list(ABSENT_CAR)

AGENT_NAMES = tuple(f"car_{i}" for i in range(MAX_CARS))


class MultiRacingEnv(ParallelEnv, CopyableGame):
    """N cars race for the tiles of one random track.

    ## Action Space
    ``Box(-1, 1, (3,), float32)`` per car, mapped to the controls (see
    :func:`controls` and its inverse :func:`action_for`):

    - ``a[0]``: steering in [-1, 1], positive = left (front wheels at
      ``a[0] * 0.5 rad``);
    - ``a[1]``: gas in [0, 1], piecewise linear: 0 at ``a[1] = -1``,
      ``GAS_AT_ZERO`` (0.5) at 0, 1 at +1; with 0.5 that is ``(1 + a[1]) / 2``
      (full gas is 8000 N);
    - ``a[2]``: brake in [0, 1]: 0 up to ``a[2] = BRAKE_FROM`` (0.5), then
      linear to 1 at +1, i.e. ``max(0, 2 a[2] - 1)`` (full brake is 12000 N
      and never reverses the car).

    The zero action (an untrained policy's mean) drives ahead at half gas
    without braking; uniform random actions drive too (brake a quarter of
    the time). Doing nothing is ``NOOP_ACTION = (0, -1, -1)``: no gas, no
    brake, wheels straight. NaN or out-of-range actions raise ``ValueError``.

    ## Observation Space
    ``obs_type="vector"`` (default): float32, ``15 + 4 * (N - 1)`` values:

    - 7 range finders (at -90, -45, -22.5, 0, 22.5, 45, 90 degrees from the
      heading) to the road edge, ``/ 40 m``, in [0, 1];
    - forward speed ``/ 30 m/s`` and sideways speed ``/ 30 m/s``, in [-2, 2];
    - yaw rate ``/ 3 rad/s``, in [-2, 2];
    - heading error to the road direction ``/ pi``, in [-1, 1];
    - offset from the centre line ``/ (TRACK_WIDTH / 2)`` (positive = left),
      in [-10, 10];
    - track curvature ahead: bearing of the centre line 8, 16 and 32 m ahead
      of the car's nearest point, in the car's frame, ``/ pi``, in [-1, 1];
    - per other car (in car index order, skipping self; ``obs_cars - 1``
      blocks): its position in the
      ego frame ``/ 50 m`` and its velocity relative to the ego car in the ego
      frame ``/ 30 m/s``, in [-5, 5].

    ``obs_type="pixels"``: ``Box(0, 255, (64, 64, 3), uint8)``, seed 002's
    visual setting: a view centred on and rotated with the ego car (heading
    up), ego red, others blue, bars at the bottom for true speed, the two
    axles' sideways slip (ABS readings), steering and gyroscope, and a blue
    triangle at the bottom right while driving backwards.

    ## Rewards (seed 002)
    -0.1 per step; each tile a car reaches for the first time gives
    ``1000 / K * (1 - previous_cars / N)``; leaving the playfield gives -100
    and ends the episode; on the road, a heading more than pi/2 from the road
    direction costs ``0.5 * (error - pi/2)`` per step.

    ## Episode Termination
    Every car terminates when one car has reached every tile or one car left
    the playfield; all truncate after ``max_cycles`` (1000) steps.

    ## Arguments
    :param num_cars: cars in the race, an int in 1..4 (seats ``car_0`` ...)
    :param obs_type: ``"vector"`` or ``"pixels"`` (see Observation Space)
    :param render_mode: ``None``, ``"rgb_array"`` or ``"human"``
    :param options: ``max_cycles`` (env steps before every car truncates, int > 0, default 1000) and ``obs_cars``
        (vector blocks for this many cars, an int in ``num_cars``..4, default N: a car trained alone with
        ``obs_cars=2`` sees the 2-car layout, its missing rival parked 250 m behind); any other option raises
        ValueError

    ``reset(options={"grid": [slot per car]})`` fixes the
    start grid (slot 0 is the front row); by default slots are a random
    permutation from the env's RNG.

    ## Copies
    Pickling (SuperSuit's vector wrappers, subprocess vector envs) rebuilds
    the env from its constructor arguments (``EzPickle``, as PettingZoo's
    envs do): a copy has its own freshly seeded RNG, so copies draw their own
    tracks, and needs ``reset()``. ``copy.deepcopy`` is a snapshot of the
    running episode, RNG state included: the copy steps exactly like the
    original from there on.

    ## Version History
    v0: initial release. Early v0 actions were ``Box([-1, 0, 0], [1, 1, 1])``
    (steering, gas, brake taken directly); policies trained on that layout do
    not drive as trained in this one.
    """

    metadata: dict[str, Any] = {
        "name": "multiracing_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": FPS,
        "is_parallelizable": True,
    }

    def __init__(self, num_cars: int = 2, obs_type: str = "vector", render_mode: str | None = None, **options: Any):
        if not isinstance(num_cars, int) or not 1 <= num_cars <= MAX_CARS:
            raise ValueError(f"multiracing: num_cars must be an int in 1..{MAX_CARS}, got {num_cars!r}")
        if obs_type not in OBS_TYPES:
            raise ValueError(f"multiracing: unknown obs_type {obs_type!r}; valid: {list(OBS_TYPES)}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"multiracing: unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}"
            )
        unknown = set(options) - {"max_cycles", "obs_cars"}
        if unknown:
            raise ValueError(f"multiracing: unknown option(s) {sorted(unknown)}; valid: ['max_cycles', 'obs_cars']")
        self.obs_cars = options.get("obs_cars", num_cars)
        if not isinstance(self.obs_cars, int) or not num_cars <= self.obs_cars <= MAX_CARS:
            raise ValueError(f"multiracing: obs_cars must be an int in {num_cars}..{MAX_CARS}, got {self.obs_cars!r}")
        self.max_cycles = options.get("max_cycles", MAX_CYCLES)
        if not isinstance(self.max_cycles, int) or self.max_cycles <= 0:
            raise ValueError(f"multiracing: max_cycles must be a positive int, got {self.max_cycles!r}")
        CopyableGame.__init__(self, num_cars=num_cars, obs_type=obs_type, render_mode=render_mode, **options)
        self.num_cars, self.obs_type, self.render_mode = num_cars, obs_type, render_mode
        self.possible_agents = list(AGENT_NAMES[:num_cars])
        self.agents: list[str] = []
        self.np_random, _ = seeding.np_random(None)
        self._action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        if obs_type == "pixels":
            self._obs_space: spaces.Box = spaces.Box(0, 255, (PIXELS, PIXELS, 3), dtype=np.uint8)
        else:
            others = 4 * (self.obs_cars - 1)
            low = np.r_[
                np.zeros(len(RAY_ANGLES)), [-2, -2, -2, -1, -10], -np.ones(len(LOOKAHEAD)), -5 * np.ones(others)
            ]
            high = np.r_[np.ones(len(RAY_ANGLES)), [2, 2, 2, 1, 10], np.ones(len(LOOKAHEAD)), 5 * np.ones(others)]
            self._obs_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        # One space object per agent, the same on every call (PettingZoo's contract; seeding one seeds it).
        self.observation_spaces = {a: copy.deepcopy(self._obs_space) for a in self.possible_agents}
        self.action_spaces = {a: copy.deepcopy(self._action_space) for a in self.possible_agents}
        self._output = FrameOutput(render_mode, self.metadata["render_fps"]) if render_mode else None

    def observation_space(self, agent: str) -> spaces.Box:
        """``agent``'s observation space (vector or pixels, as the env was made).

        :param agent: one of ``possible_agents``; ValueError otherwise
        """
        self._check_agent(agent)
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """``agent``'s action space: steer, gas, brake.

        :param agent: one of ``possible_agents``; ValueError otherwise
        """
        self._check_agent(agent)
        return self.action_spaces[agent]

    def _check_agent(self, agent: str) -> None:
        if agent not in self.possible_agents:
            raise ValueError(f"multiracing: unknown agent {agent!r}; valid: {self.possible_agents}")

    # --- track -------------------------------------------------------------------
    def _make_track(self) -> None:
        """Centre line (K, 2), unit directions (K, 2), road edges; redrawn until no turn is too sharp."""
        rng = self.np_random
        theta = np.linspace(0.0, 2 * math.pi, TRACK_SAMPLES, endpoint=False)
        for _ in range(100):
            # Random radii at control angles, interpolated around the circle, then low-passed:
            # a star-shaped loop (it never crosses itself) with smooth bends.
            n = TRACK_CHECKPOINTS
            alpha = 2 * math.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
            rad = rng.uniform(TRACK_RAD / 3, TRACK_RAD, n)
            order = np.argsort(alpha % (2 * math.pi))
            r = np.interp(theta, alpha[order] % (2 * math.pi), rad[order], period=2 * math.pi)
            spectrum = np.fft.rfft(r)
            spectrum[TRACK_HARMONICS + 1 :] = 0
            r = np.fft.irfft(spectrum, n=TRACK_SAMPLES)
            dense = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
            closed = np.vstack([dense, dense[:1]])
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
            length = arc[-1]
            k = max(int(round(length / TILE_LENGTH)), 8)
            s = np.linspace(0.0, length, k, endpoint=False)
            centre = np.stack([np.interp(s, arc, closed[:, 0]), np.interp(s, arc, closed[:, 1])], axis=1)
            d = np.roll(centre, -1, axis=0) - centre
            heading = np.arctan2(d[:, 1], d[:, 0])
            turn = np.abs(_wrap(np.diff(np.r_[heading, heading[0]])))
            if r.min() > TRACK_WIDTH and turn.max() <= MAX_TURN_PER_TILE:
                break
        self.track = centre
        self.track_heading = heading
        self.track_dir = d / np.linalg.norm(d, axis=1, keepdims=True)
        normal = np.stack([-self.track_dir[:, 1], self.track_dir[:, 0]], axis=1)  # left of the direction
        # Road edges at the tile boundaries (averaged normals keep the quads closed).
        bisect = normal + np.roll(normal, 1, axis=0)
        bisect /= np.linalg.norm(bisect, axis=1, keepdims=True)
        self.left_edge = centre + bisect * (TRACK_WIDTH / 2)
        self.right_edge = centre - bisect * (TRACK_WIDTH / 2)
        self.tile_length = length / k
        self.num_tiles = k
        self._track_list, self._dir_list = centre.tolist(), self.track_dir.tolist()
        self._heading_list = heading.tolist()
        self.track_length = length
        # Road edges as segments, for the range finders.
        edges = [self.left_edge, self.right_edge]
        a = np.vstack(edges)
        e = np.vstack([np.roll(edge, -1, axis=0) for edge in edges]) - a
        self._edges = (a[:, 0], a[:, 1], e[:, 0], e[:, 1], a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0])

    # --- episode -------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """PettingZoo's ``reset``: a new race from ``seed`` (``options`` may set the grid); every car's first
        observation and info.

        :param seed: seeds the env's generator, which draws the track and the default grid; None: the generator goes
            on from its state (a fresh env's is unseeded)
        :param options: ``{"grid": [slot per car]}``, a permutation of 0..N-1 (slot 0 is the front row); None or no
            ``grid``: a random permutation from the env's generator
        """
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        options = options or {}
        self._make_track()
        grid = options.get("grid")
        if grid is None:
            grid = self.np_random.permutation(self.num_cars).tolist()
        if sorted(grid) != list(range(self.num_cars)):
            raise ValueError(f"multiracing: grid must be a permutation of 0..{self.num_cars - 1}, got {grid!r}")
        self.grid = [int(g) for g in grid]
        self.space = pymunk.Space()
        self.space.iterations = 10
        self.space.damping = 1.0
        self.cars: list[pymunk.Body] = []
        for i in range(self.num_cars):
            self.cars.append(self._add_car(self.grid[i]))
        self._reader = BodyReader(self.space, self.cars)
        self._slip = np.zeros((self.num_cars, 2))  # sideways slip at the front and rear axle, m/s
        self.agents = list(self.possible_agents)
        self.num_steps = 0
        self.visited = [[False] * self.num_tiles for _ in range(self.num_cars)]  # per car, per tile
        self.tiles_reached = [0] * self.num_cars
        self.tile_counts = [0] * self.num_tiles  # how many cars reached each tile
        self.finish_step = [-1] * self.num_cars
        self.last_action = np.zeros((self.num_cars, 3), dtype=np.float32)
        self._read_state()
        self._nearest_tiles()
        infos = {a: self._info(i, 0.0, 0.0, 0.0, 0.0) for i, a in enumerate(self.agents)}
        obs = self._observations()
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _add_car(self, slot: int) -> pymunk.Body:
        """A car on grid ``slot``: rows of two behind the start line, alternating sides."""
        row, col = divmod(slot, 2)
        back = GRID_GAP * (row + 0.5) + (GRID_GAP / 2) * col
        s = (-back) % self.track_length
        k = int(s // self.tile_length) % self.num_tiles
        frac = (s - k * self.tile_length) / self.tile_length
        point = self.track[k] + frac * (self.track[(k + 1) % self.num_tiles] - self.track[k])
        normal = np.array([-self.track_dir[k, 1], self.track_dir[k, 0]])
        pos = point + normal * (GRID_OFFSET if col == 0 else -GRID_OFFSET)
        body = pymunk.Body(CAR_MASS, pymunk.moment_for_box(CAR_MASS, (CAR_LENGTH, CAR_WIDTH)))
        body.position = float(pos[0]), float(pos[1])
        body.angle = float(self.track_heading[k])
        shape = pymunk.Poly.create_box(body, (CAR_LENGTH, CAR_WIDTH), radius=0.05)
        shape.friction, shape.elasticity = 0.5, 0.2
        self.space.add(body, shape)
        return body

    def step(self, actions: dict[str, Any]):
        """PettingZoo's ``step``: apply every live car's controls for one physics step (``1 / FPS`` s); observations,
        rewards, terminations, truncations and infos of the cars that acted.

        :param actions: car -> action for every live car, three floats in [-1, 1] (see Action Space); ValueError
            for a missing car, another shape, NaN or a value out of range
        """
        act = self._validate(actions)
        self.last_action = act
        self._apply_forces(act)
        self.space.step(1.0 / FPS)
        self.num_steps += 1
        self._read_state()
        self._nearest_tiles()
        n, half_pi = self.num_cars, math.pi / 2
        rewards, infos, out_any, lap_any = {}, {}, False, False
        for i, (agent, k, road, err, (x, y)) in enumerate(
            zip(self.agents, self.nearest, self.on_road, self.heading_error, self.pos.tolist())
        ):
            tiles = 0.0
            if road and not self.visited[i][k]:  # the nearest tile counts as reached while on the road
                self.visited[i][k] = True
                self.tiles_reached[i] += 1
                tiles = TILE_REWARD / self.num_tiles * (1.0 - self.tile_counts[k] / n)
                self.tile_counts[k] += 1
            backwards = -BACKWARDS_PENALTY * (abs(err) - half_pi) if road and abs(err) > half_pi else 0.0
            out = abs(x) > PLAYFIELD or abs(y) > PLAYFIELD
            if self.tiles_reached[i] == self.num_tiles:
                lap_any = True
                if self.finish_step[i] < 0:
                    self.finish_step[i] = self.num_steps
            out_any = out_any or out
            out_penalty = -OUT_PENALTY if out else 0.0
            rewards[agent] = -STEP_PENALTY + tiles + backwards + out_penalty
            infos[agent] = self._info(i, -STEP_PENALTY, tiles, backwards, out_penalty)
        terminated = out_any or lap_any
        truncated = not terminated and self.num_steps >= self.max_cycles
        obs = self._observations()
        terminations = dict.fromkeys(self.agents, terminated)
        truncations = dict.fromkeys(self.agents, truncated)
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _validate(self, actions: dict[str, Any]) -> np.ndarray:
        if not self.agents:
            raise ValueError("multiracing: step() called after the episode ended; call reset()")
        if not isinstance(actions, dict):
            raise ValueError(f"multiracing: actions must be a dict agent -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.agents]
        if missing or extra:
            problem = f"missing action for {missing}" if missing else f"unknown agent(s) {extra}"
            raise ValueError(f"multiracing: {problem}; expected keys {self.agents}")
        try:
            out = np.array([actions[a] for a in self.agents], dtype=np.float32)
        except (TypeError, ValueError):
            out = None
        # plain comparisons: NaN fails every one
        if out is not None and out.shape == (self.num_cars, 3) and all(-1.0 <= v <= 1.0 for v in out.ravel().tolist()):
            return out
        for agent in self.agents:  # find the culprit for the error message
            try:
                a = np.asarray(actions[agent], dtype=np.float32)
            except (TypeError, ValueError):
                raise ValueError(f"multiracing: action for {agent} is not numeric: {actions[agent]!r}") from None
            if a.shape != (3,):
                raise ValueError(f"multiracing: action for {agent} must have shape (3,), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"multiracing: action for {agent} contains NaN or inf: {a.tolist()}")
            if np.any(a < -1.0) or np.any(a > 1.0):
                raise ValueError(f"multiracing: action for {agent} {a.tolist()} is outside [-1, 1]^3")
        raise ValueError(f"multiracing: bad actions {actions!r}")  # pragma: no cover - caught above

    # --- physics -------------------------------------------------------------------
    def _apply_forces(self, act: np.ndarray) -> None:
        """Engine, brakes, drag and a grip-limited tyre force at each axle, as one force and torque per car.

        ``act`` is (N, 3) actions in the symmetric layout, mapped by :func:`controls`.
        """
        dt = 1.0 / FPS
        half_mass = CAR_MASS / 2
        arm = WHEELBASE / 2
        for i, (car, action) in enumerate(zip(self.cars, act.tolist())):
            steer, gas, brake = controls(action)
            c, s = math.cos(self.angle[i]), math.sin(self.angle[i])
            vx, vy = self.vel[i]
            omega = float(self.omega[i])
            v_fwd, v_side = vx * c + vy * s, vy * c - vx * s
            grass = not self.on_road[i]
            roll = GRASS_ROLLING if grass else ROLLING
            drive = ENGINE_FORCE * gas - DRAG * v_fwd * abs(v_fwd)
            stop = BRAKE_FORCE * brake + roll * CAR_MASS * GRAVITY
            # Brakes and rolling resistance oppose motion but never reverse it within a step.
            stop = min(stop, abs(v_fwd) * CAR_MASS / dt + max(drive * math.copysign(1.0, v_fwd), 0.0))
            fx = drive - math.copysign(stop, v_fwd) if abs(v_fwd) > 1e-6 else max(drive - stop, 0.0)
            fy = torque = 0.0
            # Tyres: each axle cancels its sideways slip for half the car's mass, up to grip * load.
            limit = (GRASS_GRIP if grass else GRIP) * half_mass * GRAVITY
            for axle, x, wheel in ((0, arm, steer * MAX_STEER), (1, -arm, 0.0)):
                lx, ly = -math.sin(wheel), math.cos(wheel)  # the axle's sideways direction, car frame
                slip = v_fwd * lx + (v_side + omega * x) * ly  # velocity there = v + omega x r
                f = max(-limit, min(limit, -slip * half_mass / dt))
                fx, fy, torque = fx + f * lx, fy + f * ly, torque + x * f * ly
                self._slip[i, axle] = slip
            car.force = (fx * c - fy * s, fx * s + fy * c)
            car.torque = torque

    def _read_state(self) -> None:
        state = np.array(self._reader.read())  # (N, 6): x, y, vx, vy, angle, omega
        self.pos, self.vel = state[:, 0:2], state[:, 2:4]
        self.angle, self.omega = state[:, 4], state[:, 5]

    def _nearest_tiles(self) -> None:
        """Nearest centre-line tile, signed lateral offset, heading error and on-road flag per car.

        The nearest tile is the closer of the two tiles that meet at the nearest
        centre-line point (one numpy pass, then plain floats: far cheaper for a
        handful of cars than projecting onto every tile).
        """
        vertex = ((self.track[None, :, :] - self.pos[:, None, :]) ** 2).sum(axis=2).argmin(axis=1).tolist()
        track, dirs, n_tiles, tile = self._track_list, self._dir_list, self.num_tiles, self.tile_length
        nearest, lateral, progress, heading_error = [], [], [], []
        for (px, py), angle, k0 in zip(self.pos.tolist(), self.angle.tolist(), vertex):
            best = None
            for k in ((k0 - 1) % n_tiles, k0):
                (tx, ty), (dx, dy) = track[k], dirs[k]
                along = min(max((px - tx) * dx + (py - ty) * dy, 0.0), tile)
                dist = (px - tx - along * dx) ** 2 + (py - ty - along * dy) ** 2
                if best is None or dist < best[0]:
                    best = (dist, k, along, dx * (py - ty) - dy * (px - tx))
            assert best is not None  # set by the first of the two tiles
            _, k, along, lat = best
            nearest.append(k)
            lateral.append(lat)  # positive = left of the centre line
            progress.append(k * tile + along)
            heading_error.append((angle - self._heading_list[k] + math.pi) % (2 * math.pi) - math.pi)
        # Plain lists per car (index i): the step loop and the observations read them as floats.
        self.nearest, self.lateral, self.heading_error, self.progress_s = nearest, lateral, heading_error, progress
        self.on_road = [abs(lat) <= TRACK_WIDTH / 2 for lat in lateral]

    # --- observations ----------------------------------------------------------------
    def _observations(self) -> dict[str, np.ndarray]:
        if self.obs_type == "pixels":
            from envs.multiracing import drawing  # deferred: pygame only for pixel observations

            return {a: drawing.ego_view(self, i) for i, a in enumerate(self.agents)}
        vectors = self._vectors()
        return {a: vectors[i] for i, a in enumerate(self.agents)}

    def _vectors(self) -> np.ndarray:
        """(N, 15 + 4 (obs_cars - 1)) float32: every car's vector observation.

        Plain floats per car (numpy's per-call overhead dominates at this size),
        range finders vectorized over all cars.
        """
        n, rays = self.num_cars, self._rays().tolist()
        pos, vel, angles, omega = self.pos.tolist(), self.vel.tolist(), self.angle.tolist(), self.omega.tolist()
        heading, lateral, progress = self.heading_error, self.lateral, self.progress_s
        track, n_tiles, tile, length = self._track_list, self.num_tiles, self.tile_length, self.track_length
        half_width = TRACK_WIDTH / 2
        rows = []
        for i in range(n):
            c, s = math.cos(angles[i]), math.sin(angles[i])
            (px, py), (vx, vy) = pos[i], vel[i]
            row = rays[i] + [
                (vx * c + vy * s) / SPEED_SCALE,
                (vy * c - vx * s) / SPEED_SCALE,
                omega[i] / OMEGA_SCALE,
                heading[i] / math.pi,
                lateral[i] / half_width,
            ]
            for ahead in LOOKAHEAD:  # the centre line ahead: its bearing in the car's frame
                dist = (progress[i] + ahead) % length
                k = int(dist // tile) % n_tiles
                frac = (dist - k * tile) / tile
                (ax, ay), (bx, by) = track[k], track[(k + 1) % n_tiles]
                dx, dy = ax + frac * (bx - ax) - px, ay + frac * (by - ay) - py
                row.append(math.atan2(dy * c - dx * s, dx * c + dy * s) / math.pi)
            for j in range(n):
                if j != i:
                    rx, ry = pos[j][0] - px, pos[j][1] - py
                    wx, wy = vel[j][0] - vx, vel[j][1] - vy
                    row += [
                        (rx * c + ry * s) / REL_POS_SCALE,
                        (ry * c - rx * s) / REL_POS_SCALE,
                        (wx * c + wy * s) / SPEED_SCALE,
                        (wy * c - wx * s) / SPEED_SCALE,
                    ]
            row += _ABSENT_BLOCK * (self.obs_cars - n)  # empty grid places: a car parked far behind
            rows.append(row)
        vec = np.array(rows, dtype=np.float32)
        return np.minimum(np.maximum(vec, self._obs_space.low), self._obs_space.high)

    def _rays(self) -> np.ndarray:
        """(N, 7): distance along each car's range finders to the first road edge, / RAY_RANGE, in [0, 1].

        Ray p + t d meets edge a + u e where t = (a - p) x e / (d x e) and
        u = (a - p) x d / (d x e); ``a x e`` is precomputed per episode.
        """
        angles = (self.angle[:, None] + _RAY_ANGLES).ravel()
        dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]  # (N R, 1)
        px = np.repeat(self.pos[:, 0], len(RAY_ANGLES))[:, None]
        py = np.repeat(self.pos[:, 1], len(RAY_ANGLES))[:, None]
        ax, ay, ex, ey, axe = self._edges  # (S,) each
        denom = dx * ey - dy * ex  # (N R, S)
        with np.errstate(divide="ignore", invalid="ignore"):  # parallel edges: inf or nan, masked below
            t = (axe - px * ey + py * ex) / denom
            u = ((ax - px) * dy - (ay - py) * dx) / denom
            t[~((t > 0) & (u >= 0) & (u <= 1))] = RAY_RANGE
        return np.minimum(t.min(axis=1), RAY_RANGE).reshape(self.num_cars, len(RAY_ANGLES)) / RAY_RANGE

    def _info(self, i: int, time: float, tiles_reward: float, backwards: float, out: float) -> dict:
        tiles = self.tiles_reached[i]
        return {
            "tiles": tiles,
            "progress": tiles / self.num_tiles,
            "finished": self.finish_step[i] >= 0,
            "finish_step": self.finish_step[i],
            "grid_slot": self.grid[i],
            "reward_time": time,
            "reward_tiles": tiles_reward,
            "reward_backwards": backwards,
            "reward_out": out,
        }

    # --- rendering -------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """The current frame (``rgb_array``: HxWx3 uint8; ``human``: shown in a window), or None without a render
        mode."""
        if self.render_mode is None:
            return None
        from envs.multiracing import drawing  # deferred: pygame only when rendering

        assert self._output is not None  # made with render_mode
        return self._output.show(drawing.overview(self))

    def close(self) -> None:
        """Close the window, if one was opened."""
        if self._output is not None:
            self._output.close()


def report_state(env, infos: dict) -> dict[str, np.ndarray]:
    """What a report records of every car after a step (world frame, SI units), in ``possible_agents`` order.

    :param env: the racing env, or a wrapper of it
    :param infos: the step's infos, car -> info (a car without one counts 0 tiles, not finished)
    :return: column -> one value per car: ``x_m``, ``y_m``, ``vx_m``, ``vy_m`` (m, m/s), ``speed`` (m/s),
        ``heading`` (rad), ``tiles``, ``finished``
    """
    env = env.unwrapped
    pos, vel = env.pos.astype(np.float32), env.vel.astype(np.float32)
    seats = env.possible_agents
    return {
        "x_m": pos[:, 0],
        "y_m": pos[:, 1],
        "vx_m": vel[:, 0],
        "vy_m": vel[:, 1],
        "speed": np.hypot(vel[:, 0], vel[:, 1]),
        "heading": env.angle.astype(np.float32),
        "tiles": np.array([infos.get(s, {}).get("tiles", 0) for s in seats], dtype=np.int32),
        "finished": np.array([infos.get(s, {}).get("finished", False) for s in seats], dtype=bool),
    }


def controls(action) -> tuple[float, float, float]:
    """(steering, gas, brake) of one action in ``Box(-1, 1, (3,))``: see the env's "Action Space".

    :param action: one car's action, three floats in [-1, 1]
    :return: steering in [-1, 1] (positive left), gas and brake in [0, 1]
    """
    steer, a_gas, a_brake = action
    gas = GAS_AT_ZERO * (1.0 + a_gas) if a_gas < 0.0 else GAS_AT_ZERO + (1.0 - GAS_AT_ZERO) * a_gas
    brake = max(0.0, (a_brake - BRAKE_FROM) / (1.0 - BRAKE_FROM))
    return float(steer), float(gas), float(brake)


def action_for(steer: float, gas: float, brake: float) -> np.ndarray:
    """The action that gives these controls (steer in [-1, 1], gas and brake in [0, 1]); inverse of :func:`controls`.

    :param steer: steering, positive left (1: front wheels at ``MAX_STEER`` rad)
    :param gas: 1 is full gas, ``ENGINE_FORCE`` N
    :param brake: 1 is full brake, ``BRAKE_FORCE`` N
    :return: float32, shape (3,); ValueError for controls out of range
    """
    if not (-1.0 <= steer <= 1.0 and 0.0 <= gas <= 1.0 and 0.0 <= brake <= 1.0):
        raise ValueError(f"multiracing: controls out of range: steer {steer}, gas {gas}, brake {brake}")
    a_gas = gas / GAS_AT_ZERO - 1.0 if gas < GAS_AT_ZERO else (gas - GAS_AT_ZERO) / (1.0 - GAS_AT_ZERO)
    a_brake = BRAKE_FROM + (1.0 - BRAKE_FROM) * brake if brake > 0.0 else 0.0  # no brake: the zero action's 0
    return np.array([steer, a_gas, a_brake], dtype=np.float32)


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


# --- the game's contract with selfplay (see envs.registry.EnvEntry) ------------
def seat_role(seat: str) -> str:
    """Every seat is a car.

    :param seat: a car, ``car_0`` to ``car_3``
    :return: ``"car"``
    """
    return "car"


def seat_side(seat: str) -> str:
    """Each car is its own player.

    :param seat: a car, ``car_0`` to ``car_3``
    :return: ``seat`` itself
    """
    return seat


def seating(env, players: int, leg: int) -> tuple[list[tuple[str, ...]], dict]:
    """Player i drives car i from grid slot (i + leg) mod n.

    :param env: the racing env, with one car per player
    :param players: cars in the race (``num_cars``)
    :param leg: which rotation of the grid slots
    :return: each player's seat, and the reset options that put it on its slot (``{"grid": [...]}``)
    """
    return [(car,) for car in env.possible_agents], {"grid": [(i + leg) % players for i in range(players)]}


def result(env, returns: list[float], infos: list[dict]) -> dict:
    """Finishers by finish step, then the rest by progress; equal keys share a place.

    :param env: the finished race; unused
    :param returns: each car's episode return; unused (places come from the race, not the rewards)
    :param infos: each car's last info, in car order (``finish_step``, -1 if it did not finish, and ``progress``)
    :return: ``places``, and the ``finish`` steps and ``progress`` (fraction of the tiles reached) it used
    """
    finish = [i.get("finish_step", -1) for i in infos]
    progress = [i.get("progress", 0.0) for i in infos]
    keys = [(0, f, 0.0) if f >= 0 else (1, 0, -p) for f, p in zip(finish, progress)]
    return {"places": [1 + sum(k2 < k for k2 in keys) for k in keys], "finish": finish, "progress": progress}
