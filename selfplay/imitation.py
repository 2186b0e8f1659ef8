"""Imitation foundations: behaviour cloning plus DAgger of a game's scripted players into PPO's own policies.

``--paradigm imitate`` trains one policy per role (the same SB3 ``MlpPolicy``
PPO trains) to act as its teacher, a scripted player of the game
(``imitate_teacher``, default ``heuristic``). The budget is split into
``imitate_rounds`` rounds of env steps over K game copies:

- round 0, behaviour cloning: the teachers drive the learning side;
- every later round, DAgger (Ross et al. 2011): the clones drive and the
  teachers label every state the clones visit, so the clone learns to recover
  from its own mistakes. A copy's episodes alternate between sampled actions
  (as PPO will act from the clone) and greedy ones (as tournaments judge it).

In every round each copy's opposing side is drawn per episode from
``imitate_opponents`` (``clone``: the clones themselves, whose seats are
labelled too; or any scripted player of the game, noop and random included),
and the learning side alternates colours. A clone whose data held only
clone-driven opponents reads opponents it never saw behave otherwise: tried
on the lander, its descender landed in 5% of games against a noop team where
the heuristic lands in 75%.

After each round the policies are fitted to the aggregated dataset: the
teacher's action's negative log-likelihood through SB3's own
``evaluate_actions`` (cross-entropy for discrete seats, Gaussian
log-likelihood for Box seats). The value head is fitted too, to the
discounted returns the seats drew in that round (bootstrapped with the value
of the last state where an episode was truncated), scaled as the PPO run that
starts from the clone will scale them (:class:`~selfplay.learners.RewardScaler`'s
statistics, saved with the checkpoint and restored by an ``--init`` run), so
PPO's first updates do not start from a random critic. In games with a block
layout (the lander), each fit also trains on made-up states labelled by the
teacher (``imitate_mixed_states``, :meth:`Imitation._mixed_states`): DAgger's
teacher can label any state, and states that recombine the landers teach the
clone which blocks its teacher does not read.

A checkpoint after every round holds the plain SB3 zips, the reward scalers'
statistics and the aggregated dataset (``dataset.npz``), so a killed run
resumes at its last round boundary and ends as an uninterrupted one does.

Written by hand: the maintained ``imitation`` package (1.0.1) pins
stable-baselines3 ~=2.2.1 and gymnasium ~=0.29, so it cannot be installed
beside this project's SB3 2.9 and Gymnasium 1.x; the loop is small, on SB3's
policy API.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.utils import explained_variance

from selfplay.acting import Actors, Cell, by_seat
from selfplay.atomic import read_arrays, write_arrays
from selfplay.errors import UsageError
from selfplay.games import GameFactory, make_games
from selfplay.learners import unchecked_distributions
from selfplay.paradigms import Paradigm, check_scripted, teacher_of
from selfplay.run import CheckpointState, EngineState

CLONE = "clone"
"""The opponent that is the clones themselves (and the learning side's driver in DAgger rounds)."""
TEACHER = "teacher"
"""The learning side's driver in the behaviour-cloning round."""
DATASET_FILE = "dataset.npz"
RETURNS_KEPT = 100  # episodes behind the progress bar's mean return per role


def opponents_of(cfg, entry) -> tuple[str, ...]:
    """The opponents drawn per episode: ``imitate_opponents``, or the clones and every scripted player.

    :param cfg: the run's :class:`~selfplay.config.TrainConfig`
    :param entry: the game's :class:`~envs.registry.EnvEntry`, whose ``scripted`` players are the default opponents
    """
    return tuple(cfg.imitate_opponents) or (CLONE, *entry.scripted)


def check_imitation(cfg, entry, env, policies: dict[str, Any]) -> None:
    """UsageError in one line unless every role has a teacher that can drive it, every opponent is the clone or a
    scripted player of the game, and every policy is an MlpPolicy.

    :param cfg: the run's :class:`~selfplay.config.TrainConfig` (``imitate_teacher``, ``imitate_opponents``; it
        may not set ``checkpoints`` or ``checkpoint_every``)
    :param entry: the game's :class:`~envs.registry.EnvEntry`: its roles and scripted players
    :param env: a probe of the game, built with the run's ``env_options``, whose seats the players are checked on
    :param policies: policy name -> its :class:`~selfplay.config.PPOConfig` (``TrainConfig.ppo_for``)
    """
    roles = list(dict.fromkeys(entry.role(s) for s in env.possible_agents))  # in seat order: the message is stable
    for item in cfg.imitate_teacher:
        role, sep, name = item.rpartition("=")
        if sep and role not in roles:
            raise UsageError(f"imitate_teacher {item!r}: {entry.name} has no role {role!r}; roles: {', '.join(roles)}")
        if name not in entry.scripted:
            raise UsageError(
                f"imitate_teacher {item!r}: {name!r} is not a scripted player of {entry.name}; "
                f"valid: {', '.join(entry.scripted)}"
            )
    for role in sorted(roles):
        check_scripted(entry, env, teacher_of(cfg, role))
    for name in cfg.imitate_opponents:
        if name != CLONE:
            if name not in entry.scripted:
                raise UsageError(
                    f"imitate_opponents: {name!r} is neither clone nor a scripted player of {entry.name}; "
                    f"valid: clone, {', '.join(entry.scripted)}"
                )
            check_scripted(entry, env, name)
    for name, ppo in policies.items():
        if ppo.policy != "MlpPolicy":
            raise UsageError(f"imitate clones into MlpPolicy; policy {name} is {ppo.policy}")
    if cfg.checkpoints or cfg.checkpoint_every:
        raise UsageError("imitate checkpoints after every round (imitate_rounds); drop checkpoints/checkpoint_every")


@dataclass
class Samples:
    """One role's states with the teacher's actions (and, for one round, the value targets)."""

    obs: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The states and the teacher's actions as two stacked arrays."""
        return np.stack(self.obs), np.stack(self.actions)


@dataclass
class _Stream:
    """One labelled seat of one copy in its current episode: where its samples went and what it earned."""

    rows: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)


@dataclass
class _RoundData:
    """What one round added for one role: where its states start in the dataset, and its finished episodes
    (each with the value of its last state when truncated)."""

    first: int
    episodes: list[tuple[_Stream, float]] = field(default_factory=list)


@dataclass
class RoleReturns:
    """A role's recent episode returns, for the progress bar (the engine's learners show the same)."""

    returns: deque = field(default_factory=lambda: deque(maxlen=RETURNS_KEPT))

    def mean_reward(self) -> float | None:
        """The mean of the recent episodes' returns, None before the first."""
        return float(np.mean(self.returns)) if self.returns else None


class Imitation:
    """Runs an ``imitate`` paradigm's rounds: collect with teachers or clones, label, fit, checkpoint.

    It offers what :func:`selfplay.commands.train.train` and the progress bar use of an
    :class:`~selfplay.engine.Engine`: ``models``, ``state``, ``paradigm``,
    ``learners`` (recent returns), ``on_step`` hooks and ``run()``.

    :param plan: the run's checked :class:`~selfplay.commands.train.Plan`: its ``cfg``, game ``entry`` and
        ``paradigm`` (one phase per round)
    :param models: role -> its PPO model (MlpPolicy), fitted in place
    :param state: the progress to start from: ``env_steps``, and ``phase``, the next round; past step 0, the
        dataset is loaded from the checkpoint at ``state.env_steps``
    :param run_dir: the run's folder, whose ``checkpoints/STEP/dataset.npz`` a resumed run reads
    :param save_checkpoint: writes a checkpoint of the Imitation it is given (its ``models``,
        :meth:`checkpoint_files` and :meth:`snapshot_state`): at step 0 and after every round
    :param scalers: role -> the reward scaler statistics (``mean``, ``var``, ``count``) a resumed run's value heads
        were fitted under; None: none yet
    """

    def __init__(
        self,
        plan,
        models: dict,
        state: EngineState,
        run_dir: Path,
        save_checkpoint: Callable[[Any], None],
        scalers: dict[str, dict[str, float]] | None = None,
    ):
        self.cfg, self.entry = plan.cfg, plan.entry
        self.paradigm: Paradigm = plan.paradigm
        self.models, self.state, self.run_dir = models, state, run_dir
        self.save_checkpoint = save_checkpoint
        self.on_step: list[Callable[[Imitation], None]] = []
        self.learners = {role: RoleReturns() for role in models}
        probe = self.entry.make(**self.cfg.env_options)
        self.seats = list(probe.possible_agents)
        self.sides = [list(seats) for seats in self.entry.teams(probe).values()]
        self.role = {seat: self.entry.role(seat) for seat in self.seats}
        self.spaces = {seat: (probe.observation_space(seat), probe.action_space(seat)) for seat in self.seats}
        self.opponents = opponents_of(self.cfg, self.entry) if len(self.sides) > 1 else ()
        self.dataset = {role: Samples() for role in models}
        self.scalers: dict[str, dict[str, float]] = dict(scalers or {})
        """role -> the reward scaler statistics its value head was fitted under (state.json's reward_scalers)."""
        if state.env_steps:
            self._load_dataset(run_dir / "checkpoints" / str(state.env_steps) / DATASET_FILE)

    # --- what a checkpoint holds --------------------------------------------------------
    def snapshot_state(self) -> CheckpointState:
        """What a checkpoint stores besides the models (``state.json``)."""
        return CheckpointState(progress=self.state, reward_scalers=self.scalers)

    def checkpoint_files(self) -> dict[str, Callable[[Path], None]]:
        """A checkpoint's files besides the models: the dataset so far."""
        return {DATASET_FILE: self._save_dataset}

    def _save_dataset(self, path: Path) -> None:
        arrays = {}
        for role, samples in self.dataset.items():
            if samples.obs:
                arrays[f"{role}/obs"], arrays[f"{role}/actions"] = samples.arrays()
        write_arrays(path, arrays)

    def _load_dataset(self, path: Path) -> None:
        data = read_arrays(path)
        for role, samples in self.dataset.items():
            if f"{role}/obs" in data:
                samples.obs = list(data[f"{role}/obs"])
                samples.actions = list(data[f"{role}/actions"])

    # --- the rounds ---------------------------------------------------------------------
    def run(self) -> None:
        """Play the DAgger rounds from where the state is, fitting the clones after each and saving a checkpoint."""
        if self.state.env_steps == 0:
            self.save_checkpoint(self)  # the untrained policies, as every run's step 0
        with unchecked_distributions():
            while self.state.phase < len(self.paradigm.phases):
                r = self.state.phase
                torch.manual_seed(int(np.random.SeedSequence([self.cfg.seed, r, 0x494D]).generate_state(1)[0]))
                data = self._collect(r, self.paradigm.phases[r].steps)
                for role, model in self.models.items():
                    self._fit(role, model.policy, data[role])
                    model.logger.record("time/env_steps", self.state.env_steps)
                    model.logger.record("imitate/round", r)
                    model.logger.dump(step=self.state.env_steps)
                self.state.phase += 1
                self.state.phase_steps = 0
                self.save_checkpoint(self)

    def _collect(self, r: int, steps: int) -> dict[str, _RoundData]:
        """Play ``steps`` env steps of round ``r`` and add the labelled states to the dataset. Returns, per role,
        how many states the round added and their value targets (finished episodes only)."""
        cfg, n = self.cfg, self.cfg.n_envs
        base = int(np.random.SeedSequence([cfg.seed, r, 0x4441]).generate_state(1)[0])
        games = make_games(GameFactory(cfg.env, cfg.env_options), n, base, cfg.vec)
        rng = np.random.default_rng([cfg.seed, r, 0x4F50])
        teachers = {s: self._scripted(teacher_of(cfg, self.role[s]), s, rng) for s in self.seats}
        scripted = {(o, s): self._scripted(o, s, rng) for o in self.opponents if o != CLONE for s in self.seats}
        learner = CLONE if r > 0 else TEACHER
        data = {role: _RoundData(len(self.dataset[role].obs)) for role in self.models}
        streams: dict[tuple[int, str], _Stream] = {}
        episodes = [0] * n
        drawn = [self._draw(r, k, 0) for k in range(n)]
        obs = games.reset()
        acting = Actors({s: o for s, (o, _) in self.spaces.items()}, {s: a for s, (_, a) in self.spaces.items()}, n)
        acting.start(range(n), by_seat(obs, self.seats))
        try:
            for _ in range(0, steps, n):
                driver = {  # (copy, seat) -> TEACHER, CLONE or an opponent's name
                    (k, s): learner if s in self.sides[side] else opponent
                    for k, (side, opponent) in enumerate(drawn)
                    for s in self.seats
                }
                actions = self._label(obs, driver, teachers, streams)
                clones, opponents = self._bind(acting, driver, episodes, scripted)
                chosen = acting.act(clones)
                for cell in opponents:  # one at a time: the scripted players share one generator, drawn in this order
                    chosen |= acting.act([cell])
                for (k, s), action in chosen.items():
                    actions[k][s] = action
                obs, rewards, ended, truncated, infos = games.step(actions)
                acting.push(range(n), by_seat(obs, self.seats))
                self.state.env_steps += n
                self.state.phase_steps += n
                for (k, s), stream in streams.items():
                    stream.rewards.append(float(rewards[k].get(s, 0.0)))
                for k in np.flatnonzero(ended).tolist():
                    for s in self.seats:
                        if (k, s) in streams:
                            stream = streams.pop((k, s))
                            tail = self._value(s, infos[k]["terminal_observation"][s]) if truncated[k] else 0.0
                            data[self.role[s]].episodes.append((stream, tail))
                            self.learners[self.role[s]].returns.append(sum(stream.rewards))
                    episodes[k] += 1
                    drawn[k] = self._draw(r, k, episodes[k])
                for hook in self.on_step:
                    hook(self)
        finally:
            games.close()
        return data

    def _label(self, obs, driver, teachers, streams) -> list[dict[str, Any]]:
        """Add every clone- or teacher-driven seat's state with its teacher's action to the dataset; returns the
        copies' actions so far: the teacher's, where it drives."""
        actions: list[dict[str, Any]] = [{} for _ in obs]
        for s in self.seats:
            rows = [k for k in range(len(obs)) if driver[k, s] in (CLONE, TEACHER)]
            if not rows:
                continue
            labels = teachers[s].predict(np.stack([obs[k][s] for k in rows]))[0]
            samples = self.dataset[self.role[s]]
            for k, label in zip(rows, labels):
                streams.setdefault((k, s), _Stream()).rows.append(len(samples.obs))
                samples.obs.append(np.asarray(obs[k][s], dtype=np.float32))
                samples.actions.append(np.asarray(label))
                if driver[k, s] == TEACHER:
                    actions[k][s] = label
        return actions

    def _bind(
        self, acting: Actors, driver: dict[Cell, str], episodes: list[int], scripted: dict
    ) -> tuple[list[Cell], list[Cell]]:
        """Bind the cells the clones and the scripted opponents drive; returns both in acting order, the clones'
        by role, sampled in a copy's even episodes (as PPO will act), greedy in its odd ones (as tournaments
        judge)."""
        cells: list[Cell] = []
        for role, model in self.models.items():
            for greedy in (False, True):
                mine = [c for c, d in driver.items() if d == CLONE and self.role[c[1]] == role]
                mine = [(k, s) for k, s in mine if episodes[k] % 2 == greedy]
                for k, s in mine:
                    acting.bind(s, model.policy, 1, deterministic=greedy, streams=[k])
                cells += mine
        opponents = [c for c, d in driver.items() if d not in (CLONE, TEACHER)]
        for k, s in opponents:
            acting.bind(s, scripted[driver[k, s], s], 0, streams=[k])
        return cells, opponents

    def _draw(self, r: int, k: int, episode: int) -> tuple[int, str]:
        """Copy ``k``'s episode: which side learns (alternating) and who plays the others (drawn)."""
        side = (k + episode) % len(self.sides)
        if not self.opponents:
            return side, CLONE
        rng = np.random.default_rng([self.cfg.seed, r, k, episode, 0x4452])
        return side, self.opponents[int(rng.integers(len(self.opponents)))]

    def _scripted(self, name: str, seat: str, rng: np.random.Generator):
        return self.entry.scripted[name](seat, *self.spaces[seat], rng)

    def _value(self, seat: str, obs: np.ndarray) -> float:
        """The clone's value of one state (scaled units): what a truncated episode's returns are bootstrapped by."""
        policy = self.models[self.role[seat]].policy
        with torch.no_grad():
            return float(policy.predict_values(policy.obs_to_tensor(obs)[0])[0, 0])

    def _value_targets(self, role: str, data: _RoundData) -> tuple[np.ndarray, np.ndarray] | None:
        """The round's states of ``role`` with their discounted returns, scaled as a
        :class:`~selfplay.learners.RewardScaler` with the round's statistics scales them (kept in
        ``self.scalers``), plus gamma^(steps left) times the value of a truncated episode's last state."""
        if not data.episodes:
            return None
        gamma = self.cfg.ppo_for(role).gamma
        rms = RunningMeanStd(shape=())
        rms.update(np.concatenate([_running(stream.rewards, gamma) for stream, _ in data.episodes]))
        self.scalers[role] = {"mean": float(rms.mean), "var": float(rms.var), "count": float(rms.count)}
        scale = float(np.sqrt(rms.var + 1e-8))
        rows, targets = [], []
        for stream, tail in data.episodes:
            left = len(stream.rows) - np.arange(len(stream.rows))
            rows.extend(stream.rows)
            targets.append(np.asarray(_discounted(stream.rewards, gamma)) / scale + tail * gamma**left)
        obs = np.stack([self.dataset[role].obs[i] for i in rows])
        return obs, np.concatenate(targets).astype(np.float32)

    def _mixed_states(self, role: str, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``imitate_mixed_states`` times ``len(obs)`` made-up states of ``role`` with its teacher's actions: a
        dataset state whose every other block (the game's ``obs_layout``) comes from another dataset state, each
        drawn at random. The teacher, a function of the observation, labels any state; where it ignores the
        others (a lander's descender ignores every lander but itself), the clone learns to, and where it reads
        them (an attacker reads its target), it learns how. None made for games without a layout, or whose
        observation holds more than its blocks (the lander's ``view_radius`` flags)."""
        layout, n = self.entry.obs_layout, int(round(self.cfg.imitate_mixed_states * len(obs)))
        if layout is None or n == 0 or obs.shape[1] != layout.width:
            return obs[:0], actions[:0]
        rng = np.random.default_rng([self.cfg.seed, self.state.phase, *role.encode(), 0x4D58])
        mixed = obs[rng.integers(len(obs), size=n)]
        for block in layout.others(role):
            mixed[:, block] = obs[rng.integers(len(obs), size=n), block]
        seat = next(s for s in self.seats if self.role[s] == role)
        teacher = self._scripted(teacher_of(self.cfg, role), seat, rng)
        return mixed, np.asarray(teacher.predict(mixed)[0], dtype=actions.dtype).reshape(n, *actions.shape[1:])

    def _fit(self, role: str, policy, data: _RoundData) -> None:
        """Behaviour cloning on the aggregated dataset, then the value head on the round's returns; logs both."""
        cfg, logger = self.cfg, self.models[role].logger
        obs, actions = self.dataset[role].arrays()
        values = self._value_targets(role, data)  # before the fit: tails use the critic that played the round
        rng = np.random.default_rng([cfg.seed, self.state.phase, *role.encode()])
        if data.first > 0:  # the round's states are new to the policy: a held-out agreement
            logger.record("imitate/agreement_new_states", _agreement(policy, obs[data.first :], actions[data.first :]))
        mixed_obs, mixed_actions = self._mixed_states(role, obs, actions)
        policy.set_training_mode(True)
        x = torch.as_tensor(np.concatenate([obs, mixed_obs]), device=policy.device)
        a = torch.as_tensor(np.concatenate([actions, mixed_actions]), device=policy.device)
        optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.imitate_learning_rate)
        losses = []
        for _ in range(cfg.imitate_epochs):
            for batch in _batches(len(x), cfg.imitate_batch_size, rng):
                _, log_prob, _ = policy.evaluate_actions(x[batch], a[batch])
                loss = -log_prob.mean()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
        logger.record("imitate/bc_loss", float(np.mean(losses[-(len(losses) // cfg.imitate_epochs or 1) :])))
        logger.record("imitate/samples", len(obs))
        logger.record("imitate/mixed_states", len(mixed_obs))
        if values is not None:
            v_x = torch.as_tensor(values[0], device=policy.device)
            v_y = torch.as_tensor(values[1], device=policy.device)
            optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.imitate_learning_rate)
            for _ in range(cfg.imitate_epochs):
                for batch in _batches(len(v_x), cfg.imitate_batch_size, rng):
                    loss = torch.nn.functional.mse_loss(policy.predict_values(v_x[batch]).flatten(), v_y[batch])
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
            with torch.no_grad():
                predicted = policy.predict_values(v_x).flatten().cpu().numpy()
            logger.record("imitate/value_explained_variance", float(explained_variance(predicted, values[1])))
        policy.set_training_mode(False)
        logger.record("imitate/agreement", _agreement(policy, obs, actions))


def _agreement(policy, obs: np.ndarray, actions: np.ndarray) -> float:
    """Share of ``obs`` where the policy's greedy action is the teacher's (discrete seats), or 1 - half the mean
    absolute action difference (Box seats in [-1, 1])."""
    chosen, _ = policy.predict(obs, deterministic=True)
    if np.issubdtype(actions.dtype, np.integer):
        return float(np.mean(chosen.reshape(actions.shape) == actions))
    return float(1.0 - np.mean(np.abs(chosen - actions)) / 2.0)


def _batches(n: int, size: int, rng: np.random.Generator):
    order = rng.permutation(n)
    for i in range(0, n, size):
        yield torch.as_tensor(order[i : i + size])


def _discounted(rewards: list[float], gamma: float) -> list[float]:
    """Discounted return from every step of one episode."""
    out, g = [0.0] * len(rewards), 0.0
    for t in range(len(rewards) - 1, -1, -1):
        g = rewards[t] + gamma * g
        out[t] = g
    return out


def _running(rewards: list[float], gamma: float) -> list[float]:
    """The discounted sums a :class:`~selfplay.learners.RewardScaler` tracks, after every step of one episode."""
    out, g = [], 0.0
    for r in rewards:
        g = g * gamma + r
        out.append(g)
    return out
