"""Training configuration as frozen dataclasses; ``run.json`` stores them resolved.

Each field's docstring is its documentation (and the CLI's ``--help`` text).
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import importlib.util
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from envs.defaults import DEFAULT_ENV
from selfplay.errors import UsageError

# Seed 004's 0/4/9/15/21 M checkpoints of a 21 M budget, as fractions.
DEFAULT_CHECKPOINT_FRACTIONS = (0.0, 0.2, 0.45, 0.7, 1.0)
POLICY_TYPES = ("MlpPolicy", "CnnPolicy", "MlpLstmPolicy", "CnnLstmPolicy", "LosiPolicy", "SkillPolicy")
"""``PPOConfig.policy`` values; the *Lstm* ones train with sb3-contrib's RecurrentPPO, LosiPolicy with
LOSI's contrastive term (selfplay.losi), SkillPolicy with HSL's skills (selfplay.skills)."""
IMAGE_POLICIES = ("CnnPolicy", "CnnLstmPolicy")
RECURRENT_POLICIES = ("MlpLstmPolicy", "CnnLstmPolicy")
ENTROPY_SOFTMAX = ("plain", "beta", "annealed")
"""``PPOConfig.entropy_softmax`` values: seed 003's three entropy-regularisation variants (selfplay.exploration)."""
CONTEXT_ENCODERS = ("gru", "mlp")
"""``PPOConfig.context_encoder`` values: what reads a LosiPolicy's window (selfplay.losi)."""
DEFAULT_SETS: dict[str, dict[str, Any]] = {
    "2026-12": {},
}
"""The named sets of training defaults, oldest first: each maps to the settings in which it differs from the
dataclasses' own defaults below (the newest set's, so its entry is empty), as a config file's tables hold them
(``n_envs``, ``ppo``). A config names the set its unset settings come from (``TrainConfig.defaults``), so a
pre-registered study keeps the defaults it ran with when newer ones land, and a run records its set."""
LATEST_DEFAULTS = "2026-12"
"""The set a config gets when it names none: the newest."""
FIRST_DEFAULTS = "2026-12"
"""The set of every run whose run.json names none: the defaults before there were sets."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters; defaults are seed 004's Table 1 (= SB3's defaults) but ``gamma`` 0.995.

    0.995 learned the lander's task where 0.99 did not (benchmarks/learning.py;
    docs/learning.md); ``--preset seed004`` restores Table 1 exactly."""

    algo: str = "ppo"
    """ppo (SB3's clipped PPO) or ppo_klpen (adaptive KL penalty, seed 002's Algorithm 1)."""
    policy: str = "MlpPolicy"
    """Network: MlpPolicy (any observation), CnnPolicy (NatureCNN + MLP, pixel observations),
    CnnLstmPolicy (NatureCNN + LSTM + MLP, seed 002's pixel network, trained by sb3-contrib's
    RecurrentPPO), MlpLstmPolicy (LSTM + MLP), LosiPolicy (seed 000's opponent-strategy encoder:
    a GRU over the last context_window transitions, its embedding beside the observation; vector
    observations) or SkillPolicy (seed 001's HSL: skills, a selector choosing one every skill_period steps,
    a discriminator's intrinsic reward; vector observations)."""
    frame_stack: int = 1
    """Pixel observations: the policy sees its seat's last this many frames, stacked on the channel
    axis (the cheap alternative to an LSTM; seed 002 section 4.2). Must be 1 for vector observations."""
    lstm_hidden_size: int = 256
    """*LstmPolicy: units of the actor's and the critic's LSTM (sb3-contrib's default)."""
    context_window: int = 10
    """LosiPolicy: transitions [o_t, a_{t-1}, r_{t-1}] the encoder reads (seed 000's ctx_window)."""
    context_encoder: str = "gru"
    """LosiPolicy: what reads the window: gru (seed 000's encoder) or mlp (two tanh layers over the
    flattened window: history without recurrence, the control that tells the GRU's part apart)."""
    losi_prototypes: int = 8
    """LosiPolicy: K, the prototypes of the InfoNCE loss."""
    losi_lambda_max: float = 0.1
    """LosiPolicy: lambda_max of the InfoNCE weight lambda(t) = lambda_max (1 - exp(-beta t))."""
    losi_beta: float = 0.2
    """LosiPolicy: beta of lambda(t), per PPO update (t counts updates): lambda reaches 63% of its
    maximum after 5 updates, 91% after 12 (100k env steps of 4 copies with the default n_steps)."""
    skills: int = 4
    """SkillPolicy: M, the skills (each a learned embedding the actor and critic read)."""
    skill_period: int = 8
    """SkillPolicy: k, env steps a chosen skill runs before the selector chooses again."""
    skill_beta_m: float = 0.05
    """SkillPolicy: beta_m, weight of the discriminator's intrinsic reward
    r_m = log q(z|o,a) - log pi(a|o,z) + log M per step, in scaled-reward units."""
    skill_beta_s: float = 0.01
    """SkillPolicy: beta_s, weight of the selector's entropy reward -log pi_sel(z|o) at its decision steps."""
    random_skill: bool = False
    """SkillPolicy: the ablation: a uniform draw every skill_period steps in place of the selector."""
    kl_target: float = 0.01
    """ppo_klpen: the KL per update the penalty steers towards."""
    kl_beta: float = 1.0
    """ppo_klpen: initial penalty weight (adapted after each update)."""
    kl_clip: bool = False
    """ppo_klpen: clip the ratio as well ("besides clipping")."""
    kl_tolerance: float = 0.0
    """ppo_klpen: 0 adapts the penalty by Algorithm 1's rule; above 0, by TF-Agents' rule with this
    tolerance, which seed 002's runs used (0.1): beta / 1.5 below kl_target * (1 - tolerance), beta * 1.5
    above kl_target * (1 + tolerance)."""
    learning_rate: float = 3e-4
    """Adam step size."""
    n_steps: int = 2048
    """Env steps per game copy in one rollout (a learner's buffer holds n_steps * n_envs samples)."""
    batch_size: int = 64
    """Minibatch size of each gradient step."""
    n_epochs: int = 10
    """Passes over a rollout per update."""
    gamma: float = 0.995
    """Discount factor (seed 004: 0.99): at 25 decisions per second a horizon of 8 s, beyond the 5 s episode."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clipping parameter."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient (beta); with exploration_steps, where its schedule starts."""
    ent_coef_end: float = 0.0
    """The entropy coefficient after exploration_steps (linear from ent_coef; seed 003 anneals beta from 1.0
    to 0.05 over its first 50k steps and then holds it). Ignored while exploration_steps is 0."""
    entropy_softmax: str = "plain"
    """Which distribution's entropy the bonus rewards (seed 003's three variants; discrete seats): plain (the
    policy's own, -beta H(pi)), beta (of softmax(logits / beta): the softmax temperature tied to the current
    coefficient) or annealed (of softmax(logits * beta / sigma), sigma decaying from 1000 to 1 over
    exploration_steps). The policy still acts from its own softmax: only the regulariser is tempered."""
    epsilon: float = 0.0
    """Epsilon mixture: the policy acts from (1 - eps) pi + eps uniform (uniform over the action Box for
    continuous seats), and PPO stores and optimises that mixture's log-probability; 0 is off. With
    exploration_steps, where its schedule starts (seed 003: 1.0 to 0.05 over 50k steps)."""
    epsilon_end: float = 0.0
    """The epsilon after exploration_steps (linear from epsilon). Ignored while exploration_steps is 0."""
    temperature: float = 1.0
    """Boltzmann exploration (discrete seats): the policy acts from softmax(logits / temperature); 1 is off.
    With exploration_steps, where its schedule starts (seed 003: 1000 to 0.05 over 50k steps)."""
    temperature_end: float = 1.0
    """The temperature after exploration_steps (linear from temperature). Ignored while exploration_steps is 0."""
    ucb_c: float = 0.0
    """UCB1-style count bonus (discrete seats): c sqrt(2 ln t / N_t(a)) added to each action's logit, t the
    policy's actions so far and N_t(a) how often it took a; sampled, not argmax, so PPO keeps a log-probability.
    0 is off."""
    exploration_steps: int = 0
    """Env steps of the policy (summed over the copies) over which ent_coef, epsilon and temperature move
    linearly to their _end values, then hold; 0 keeps the start values throughout."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy and value networks."""
    activation: str = "tanh"
    """Hidden activation: tanh or relu."""
    clone_kl: float = 0.05
    """Runs whose --init is an imitation run (``imitate``): weight of the KL penalty towards that clone at the
    start, paid in the reward (per step, in scaled-reward units: ``-w (log pi(a|s) - log pi_clone(a|s))``, as
    RLHF's PPO pays its KL to the reference policy), so the first updates keep the clone's skills; 0 turns it
    off. Other runs ignore it."""
    clone_kl_end: float = 0.01
    """The clone KL weight after ``clone_kl_steps`` of the policy's own env steps (linear in between)."""
    clone_kl_steps: int = 200_000
    """Env steps of the seat over which the clone KL weight moves from clone_kl to clone_kl_end."""
    clone_std_floor: float = 0.3
    """Runs whose --init is an imitation run, Gaussian policies (Box actions) only: the action std each
    dimension starts RL with, at least (and the clone it pays its KL towards has the same). Behaviour cloning
    shrinks the std to the clone's error (0.009-0.11 for the racing clone), where one PPO update moved the
    policy by a KL of 130 and the clone KL penalty then drowned the reward (measured, docs/results.md); 0
    keeps the clone's std."""
    normalize_reward: bool = True
    """Scale rewards by a running std of the discounted return (SB3 VecNormalize's norm_reward).

    Under the lander's ``reward_shape="paper"`` per-step rewards are tens and returns tens of
    thousands; unscaled, the value loss swamps the clipped gradient and PPO learns nothing.
    The default task shape's returns are LunarLander-sized (hundreds)."""

    def validate(self, who: str = "ppo") -> None:
        """A one-line UsageError for a setting out of range.

        :param who: what the message names: ``ppo`` for the run's settings, ``policies.NAME`` for a policy's with
            its overrides
        """
        positive = ("learning_rate", "n_steps", "batch_size", "n_epochs", "clip_range", "max_grad_norm")
        for name in positive:
            if not getattr(self, name) > 0:
                raise UsageError(f"{who}.{name} must be positive, got {getattr(self, name)!r}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise UsageError(f"{who}: gamma must be in (0, 1] and gae_lambda in [0, 1]")
        if self.algo not in ("ppo", "ppo_klpen"):
            raise UsageError(f"{who}.algo must be ppo or ppo_klpen, got {self.algo!r}")
        if self.policy not in POLICY_TYPES:
            raise UsageError(f"{who}.policy must be one of {', '.join(POLICY_TYPES)}, got {self.policy!r}")
        if self.frame_stack < 1:
            raise UsageError(f"{who}.frame_stack must be at least 1, got {self.frame_stack}")
        if self.lstm_hidden_size < 1:
            raise UsageError(f"{who}.lstm_hidden_size must be positive, got {self.lstm_hidden_size}")
        if not self.kl_target > 0 or not self.kl_beta > 0:
            raise UsageError(f"{who}: kl_target and kl_beta must be positive")
        if not 0 <= self.kl_tolerance < 1:
            raise UsageError(f"{who}.kl_tolerance must be in [0, 1), got {self.kl_tolerance}")
        if self.context_window < 2 or self.losi_prototypes < 2:
            raise UsageError(f"{who}: context_window and losi_prototypes must be at least 2")
        if self.context_encoder not in CONTEXT_ENCODERS:
            raise UsageError(
                f"{who}.context_encoder must be one of {', '.join(CONTEXT_ENCODERS)}, got {self.context_encoder!r}"
            )
        if self.losi_lambda_max < 0 or not self.losi_beta > 0:
            raise UsageError(f"{who}: losi_lambda_max must be >= 0 and losi_beta positive")
        if self.skills < 2 or self.skill_period < 1:
            raise UsageError(f"{who}: skills must be at least 2 and skill_period at least 1")
        if self.skill_beta_m < 0 or self.skill_beta_s < 0:
            raise UsageError(f"{who}: skill_beta_m and skill_beta_s must be >= 0")
        if self.activation not in ("tanh", "relu"):
            raise UsageError(f"{who}.activation must be tanh or relu, got {self.activation!r}")
        if not self.net_arch or any(int(h) <= 0 for h in self.net_arch):
            raise UsageError(f"{who}.net_arch must be a list of positive layer sizes, got {list(self.net_arch)}")
        if self.clone_kl < 0 or self.clone_kl_end < 0 or self.clone_kl_steps < 0:
            raise UsageError(f"{who}: clone_kl, clone_kl_end and clone_kl_steps must be >= 0")
        self._validate_exploration(who)
        if not self.clone_std_floor >= 0:
            raise UsageError(f"{who}.clone_std_floor must be >= 0, got {self.clone_std_floor}")
        if self.batch_size < 2:  # SB3 asserts it: a minibatch of 1 has no advantage spread to normalise by
            raise UsageError(
                f"{who}.batch_size must be at least 2 (SB3 normalises advantages per minibatch), got {self.batch_size}"
            )

    def _validate_exploration(self, who: str) -> None:
        """A one-line UsageError for an exploration setting out of range (:mod:`selfplay.exploration`)."""
        if self.entropy_softmax not in ENTROPY_SOFTMAX:
            raise UsageError(
                f"{who}.entropy_softmax must be one of {', '.join(ENTROPY_SOFTMAX)}, got {self.entropy_softmax!r}"
            )
        if not (0 <= self.epsilon <= 1 and 0 <= self.epsilon_end <= 1):
            raise UsageError(
                f"{who}: epsilon and epsilon_end must be in [0, 1], got {self.epsilon}, {self.epsilon_end}"
            )
        if not (self.temperature > 0 and self.temperature_end > 0):
            raise UsageError(
                f"{who}: temperature and temperature_end must be positive, got {self.temperature}, "
                f"{self.temperature_end}"
            )
        if self.ent_coef < 0 or self.ent_coef_end < 0 or self.ucb_c < 0 or self.exploration_steps < 0:
            raise UsageError(f"{who}: ent_coef, ent_coef_end, ucb_c and exploration_steps must be >= 0")
        if self.exploration_steps > 0:
            for name in ("ent_coef", "epsilon", "temperature"):
                start, end = getattr(self, name), getattr(self, f"{name}_end")
                if end > start:
                    raise UsageError(f"{who}: {name}_end {end} above {name} {start}: its schedule must decay")
        if self.entropy_softmax != "plain" and min(self.ent_coef, self.ent_coef_end) <= 0:
            raise UsageError(f"{who}.entropy_softmax {self.entropy_softmax} needs ent_coef and ent_coef_end > 0")

    @property
    def explores(self) -> bool:
        """Whether the policy acts or regularises otherwise than plain PPO: an epsilon mixture, a temperature, a
        count bonus or a tempered entropy (its model then has a :class:`selfplay.exploration.ExploringPolicy`)."""
        temperatures = {self.temperature, self.temperature_end if self.exploration_steps else self.temperature}
        epsilons = {self.epsilon, self.epsilon_end if self.exploration_steps else self.epsilon}
        return temperatures != {1.0} or epsilons != {0.0} or self.ucb_c > 0 or self.entropy_softmax != "plain"

    def check_actions(self, space: Any, who: str) -> None:
        """UsageError unless this policy's exploration fits a seat acting in ``space``.

        :param space: the seat's action space (a gymnasium space)
        :param who: what the message names, e.g. ``policy NAME``
        """
        discrete = type(space).__name__ == "Discrete"
        discrete_only = {
            "temperature": self.temperature != 1 or (self.exploration_steps and self.temperature_end != 1),
            "ucb_c": self.ucb_c > 0,
            "entropy_softmax": self.entropy_softmax != "plain",
        }
        for name, used in discrete_only.items():
            if used and not discrete:
                raise UsageError(f"{who}: {name} needs a Discrete action space, the seat acts in {space}")
        bounds = [] if discrete else [*space.low.flatten().tolist(), *space.high.flatten().tolist()]
        bounded = all(math.isfinite(x) for x in bounds)
        if self.explores and not (discrete or type(space).__name__ == "Box" and bounded):
            raise UsageError(f"{who}: epsilon needs a Discrete or a bounded Box action space, the seat acts in {space}")
        if self.explores and (self.recurrent or self.losi or self.skilled):
            raise UsageError(f"{who}: exploration settings need MlpPolicy or CnnPolicy, not {self.policy}")

    def check_rollout(self, n_envs: int, who: str = "ppo") -> None:
        """UsageError unless a rollout of ``n_steps * n_envs`` samples is one SB3 can train on.

        :param n_envs: game copies stepped together (``--n-envs``)
        :param who: what the message names, as for :meth:`validate`
        """
        if self.n_steps * n_envs < 2:  # SB3's PPO asserts the same rule in its constructor
            raise UsageError(
                f"{who}.n_steps * --n-envs must be at least 2 (SB3 normalises advantages over the rollout), "
                f"got {self.n_steps} * {n_envs}"
            )

    @property
    def recurrent(self) -> bool:
        """Whether the policy is an LSTM one (RecurrentPPO)."""
        return self.policy in RECURRENT_POLICIES

    @property
    def losi(self) -> bool:
        """Whether the policy is a LOSI one (:mod:`selfplay.losi`)."""
        return self.policy == "LosiPolicy"

    @property
    def skilled(self) -> bool:
        """Whether the policy is an HSL one (:mod:`selfplay.skills`)."""
        return self.policy == "SkillPolicy"

    @property
    def steps_seen(self) -> int:
        """Past steps of its seat the policy sees: stacked frames, or LOSI's context window."""
        return self.context_window if self.losi else self.frame_stack

    def check_fits(self, space: Any, who: str) -> None:
        """UsageError unless this network can read observations of ``space``.

        :param space: a seat's own observation space (a gymnasium space, before frame stacking or a LOSI window)
        :param who: what the message names, e.g. ``policy NAME``
        """
        from selfplay.observations import (  # deferred: the CLI reads configs without numpy
            NATURE_CNN_MIN_SIDE,
            is_pixels,
        )

        pixels = is_pixels(space)
        seen = f"{type(space).__name__}{tuple(space.shape or ())} {getattr(space, 'dtype', '')}".strip()
        if self.policy in IMAGE_POLICIES and not pixels:
            raise UsageError(
                f"{who}: {self.policy} needs pixel observations (HxWxC uint8), the seat observes {seen}; "
                f"use MlpPolicy, or pixel observations where the game has them (--set env_options.obs_type=pixels)"
            )
        if self.policy in IMAGE_POLICIES and min(space.shape[:2]) < NATURE_CNN_MIN_SIDE:
            raise UsageError(
                f"{who}: {self.policy}'s NatureCNN needs frames of at least {NATURE_CNN_MIN_SIDE}x"
                f"{NATURE_CNN_MIN_SIDE} pixels, the seat observes {seen}"
            )
        if (self.losi or self.skilled) and pixels:
            raise UsageError(f"{who}: {self.policy} reads vector observations, the seat observes {seen}")
        if self.frame_stack > 1 and not pixels:
            raise UsageError(f"{who}.frame_stack {self.frame_stack} needs pixel observations, the seat observes {seen}")


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    env: str = DEFAULT_ENV
    """Game: lander or racing."""
    paradigm: str = "sct"
    """Training schedule: single, sct, fot, selfplay, alternating (racing), foundation (lander), imitate or
    league."""
    timesteps: int = 50_000
    """Budget in env steps of the game, summed over the n_envs copies (not agent samples)."""
    seed: int = 0
    """Seeds the games, the policies' initial weights and their action sampling."""
    n_envs: int = 1
    """Copies of the game stepped together."""
    vec: str = "dummy"
    """How copies run: dummy (this process) or subproc (one worker process per copy)."""
    rotation: str = "simultaneous"
    """sct only: simultaneous (all learn from every step) or round_robin (one learner at a time)."""
    rotation_steps: int = 250_000
    """round_robin: env steps each learner trains before the next one takes over (seed 004)."""
    foundation_steps: tuple[int, ...] = ()
    """foundation only: env steps of its 4 phases (isolation, opponents, red team, blue team); empty = quarters."""
    pool: str = "latest"
    """Opponents of the learning side: latest, history, recent_fraction or pfsp (see selfplay.pool).

    selfplay: drawn from the learner's own snapshots (latest: its current weights).
    fot: latest is plain FOT (always the frozen team); any other kind also snapshots the
    learning team every pool_save_steps and, every pool_swap_steps, draws who drives the
    frozen team's seats: the frozen team itself (a permanent candidate, in the place
    selfplay gives the latest weights) or a past snapshot of the learning team, by the
    same rules (history: the frozen team with probability pool_latest_ratio; recent_fraction:
    uniform over the frozen team and the newest share; pfsp: by the learner's loss rate).
    The frozen team's own weights never change. mixture: every episode of every game copy
    draws one of pool_mixture to drive the seats the learners do not drive (see
    selfplay.mixture). Other paradigms refuse a pool."""
    pool_mixture: tuple[str, ...] = ()
    """pool = "mixture": its members: default (the paradigm's own opponent), scripted players of the game
    (e.g. rammer, sniper, camper; cautious, aggressive, blocker) or checkpoints ``RUN[@STEP][:SIDE]``."""
    pool_mixture_weights: tuple[float, ...] = ()
    """pool = "mixture": each member's chance of being drawn, in pool_mixture's order (scaled to sum to 1;
    empty: uniform), e.g. the nash_prob of the members in ``selfplay tournament``'s ratings.csv."""
    greedy_opponents: bool = False
    """fot only: the frozen side (or the mixture member in its seats) picks its greedy action, as tournaments,
    reports and exploit judge a player; off, it samples from its policy (selfplay's opponents are always greedy)."""
    pool_save_steps: int = 10_000
    """Env steps between two snapshots of the learning side."""
    pool_swap_steps: int = 5_000
    """Env steps between two opponent draws."""
    pool_window: int = 10
    """Most recent snapshots kept as candidates (0 = all)."""
    pool_latest_ratio: float = 0.5
    """history: probability of playing the latest weights instead of a past snapshot."""
    pool_recent_fraction: float = 0.5
    """recent_fraction: share of the history (newest first) to draw from."""
    league_main_agents: int = 1
    """league only: main agents (they play self-play and PFSP against the whole league; see selfplay.league)."""
    league_main_exploiters: int = 1
    """league only: main exploiters (they play the current main agents, and go back to their starting weights
    whenever they are frozen)."""
    league_exploiters: int = 1
    """league only: league exploiters (PFSP against every frozen member; back to their starting weights with
    league_reset_probability when frozen)."""
    league_threshold: float = 0.7
    """league only: a player is frozen into the league once its win rate against every frozen member (a main
    exploiter's: against every main agent) passes this, after league_min_steps."""
    league_min_steps: int = 20_000
    """league only: env steps a player plays on its turns before it may be frozen."""
    league_max_steps: int = 60_000
    """league only: env steps after which a player is frozen whatever its win rates."""
    league_reset_probability: float = 0.25
    """league only: chance that a frozen league exploiter goes back to its starting weights."""
    league_decay: float = 0.99
    """league only: each game between two players multiplies their past games in the payoff table by this."""
    checkpoints: tuple[int, ...] = ()
    """Env steps at which to save every policy; empty = checkpoint_fractions of the budget."""
    checkpoint_fractions: tuple[float, ...] = DEFAULT_CHECKPOINT_FRACTIONS
    """Where the checkpoints fall when ``checkpoints`` is empty, as fractions of the budget."""
    checkpoint_every: int = 0
    """If > 0, also save every this many env steps."""
    init: str = ""
    """RUN or RUN@STEP whose checkpoint gives the starting weights (e.g. a foundation or an imitate run)."""
    imitate_teacher: tuple[str, ...] = ("heuristic",)
    """imitate only: the scripted players that teach, NAME for every role or ROLE=NAME for one
    (e.g. heuristic,attacker=rammer): any scripted player of the game."""
    imitate_rounds: int = 8
    """imitate only: rounds the budget is split into: behaviour cloning (the teachers drive), then DAgger
    rounds (the clones drive, the teachers label the states they visit); a checkpoint after each."""
    imitate_opponents: tuple[str, ...] = ()
    """imitate only: who drives the opposing side of a game copy, drawn per episode: clone (the clones
    themselves) or scripted players of the game; empty = clone and every scripted player."""
    imitate_epochs: int = 20
    """imitate only: passes over the aggregated dataset (and over the round's returns, for the value head)
    after each round."""
    imitate_learning_rate: float = 1e-3
    """imitate only: Adam step size of behaviour cloning and of the value fit."""
    imitate_batch_size: int = 256
    """imitate only: minibatch size of behaviour cloning and of the value fit."""
    imitate_mixed_states: float = 1.0
    """imitate only, games with a block layout (the lander): each fit also trains on this many times the
    dataset's size of made-up states, a dataset state whose every block but the seat's own comes from
    another state, labelled by the teacher: what the teacher ignores, the clone learns to ignore (on the
    tuning seed, 200 games a pairing: the clone's descender landed against a random team in 0.57 of games
    with 0, in 0.77 with 1, as often as the heuristic's; 0 turns it off)."""
    env_options: dict[str, Any] = field(default_factory=dict)
    """Options passed to the game, e.g. {"num_cars": 2} for racing."""
    ppo: PPOConfig = PPOConfig()
    """PPO hyperparameters of every policy."""
    policy_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-policy PPO overrides, e.g. {"red_attacker": {"learning_rate": 1e-4}}."""
    torch_threads: int = 1
    """torch threads (one is fastest for small MLPs on 2 cores)."""
    defaults: str = LATEST_DEFAULTS
    """The set of defaults every setting not given comes from (``selfplay.config.DEFAULT_SETS``; default the
    newest): a pre-registered study names the set it ran with, so newer defaults do not change it."""

    def ppo_for(self, policy: str) -> PPOConfig:
        """The PPO settings of ``policy``: ``ppo`` with that policy's overrides applied (checked).

        :param policy: a policy name of the paradigm; one without a ``policy_overrides`` entry gets ``ppo``'s
            settings
        """
        overrides = self.policy_overrides.get(policy, {})
        return _replace_checked(self.ppo, overrides, f"policies.{policy}")

    def checkpoint_steps(self) -> list[int]:
        """The env steps a checkpoint is saved at: ``checkpoints``, else the ``checkpoint_fractions`` of the budget,
        plus every ``checkpoint_every`` steps and always the last."""
        steps = (
            set(self.checkpoints)
            if self.checkpoints
            else {int(round(f * self.timesteps)) for f in self.checkpoint_fractions}
        )
        if self.checkpoint_every > 0:
            steps |= set(range(0, self.timesteps + 1, self.checkpoint_every))
        steps.add(self.timesteps)
        return sorted(s for s in steps if 0 <= s <= self.timesteps)

    def validate(self) -> None:
        """A one-line UsageError for a setting out of range or settings that do not go together."""
        if self.timesteps <= 0:
            raise UsageError(f"--timesteps must be positive, got {self.timesteps}")
        if self.n_envs <= 0:
            raise UsageError(f"--n-envs must be positive, got {self.n_envs}")
        if self.vec not in ("dummy", "subproc"):
            raise UsageError(f"--vec must be dummy or subproc, got {self.vec!r}")
        if self.rotation not in ("simultaneous", "round_robin"):
            raise UsageError(f"--rotation must be simultaneous or round_robin, got {self.rotation!r}")
        if self.rotation_steps <= 0:
            raise UsageError(f"--rotation-steps must be positive, got {self.rotation_steps}")
        if self.foundation_steps:
            if len(self.foundation_steps) != 4 or any(s <= 0 for s in self.foundation_steps):
                raise UsageError(f"foundation_steps needs 4 positive phase lengths, got {list(self.foundation_steps)}")
            if any(s % self.n_envs for s in self.foundation_steps):
                raise UsageError(f"foundation_steps must be multiples of --n-envs {self.n_envs}")
            if sum(self.foundation_steps) != self.timesteps:
                raise UsageError(
                    f"foundation_steps {list(self.foundation_steps)} add up to {sum(self.foundation_steps)}, "
                    f"not the budget --timesteps {self.timesteps}"
                )
        self._validate_opponents()
        self._validate_league()
        if any(s < 0 for s in self.checkpoints) or self.checkpoint_every < 0:
            raise UsageError("checkpoint steps must be non-negative")
        if not all(0 <= f <= 1 for f in self.checkpoint_fractions):
            raise UsageError(f"checkpoint_fractions must lie in [0, 1], got {list(self.checkpoint_fractions)}")
        if self.imitate_rounds < 1 or self.imitate_epochs < 1 or self.imitate_batch_size < 2:
            raise UsageError("imitate_rounds and imitate_epochs must be at least 1, imitate_batch_size at least 2")
        if not 0 <= self.imitate_mixed_states <= 10:
            raise UsageError(f"imitate_mixed_states must be in [0, 10], got {self.imitate_mixed_states}")
        if not self.imitate_learning_rate > 0:
            raise UsageError(f"imitate_learning_rate must be positive, got {self.imitate_learning_rate}")
        if self.paradigm == "imitate" and self.timesteps < self.imitate_rounds * self.n_envs:
            raise UsageError(
                f"--timesteps {self.timesteps} is too small for {self.imitate_rounds} imitate rounds of "
                f"{self.n_envs} copies"
            )
        if self.torch_threads <= 0:
            raise UsageError(f"torch_threads must be positive, got {self.torch_threads}")
        self.ppo.validate()
        self.ppo.check_rollout(self.n_envs)
        for policy in self.policy_overrides:
            self.ppo_for(policy).validate(f"policies.{policy}")
            self.ppo_for(policy).check_rollout(self.n_envs, f"policies.{policy}")

    def _validate_opponents(self) -> None:
        """The opponent settings' part of :meth:`validate`: the pool and its mixture, fot's greedy opponents."""
        from selfplay.pool import POOL_KINDS, POOL_PARADIGMS  # deferred: the CLI reads configs without torch

        if self.pool not in POOL_KINDS:
            raise UsageError(f"pool must be one of {', '.join(POOL_KINDS)}, got {self.pool!r}")
        if self.pool != "latest" and self.paradigm not in POOL_PARADIGMS:
            raise UsageError(f"pool {self.pool} is for paradigms {' and '.join(POOL_PARADIGMS)}, not {self.paradigm}")
        if (self.pool == "mixture") != bool(self.pool_mixture):
            raise UsageError("pool mixture needs its members in pool_mixture, and pool_mixture needs pool mixture")
        if len(set(self.pool_mixture)) != len(self.pool_mixture):
            raise UsageError(f"pool_mixture names a member twice: {list(self.pool_mixture)}")
        check_mixture_weights(self.pool_mixture_weights, len(self.pool_mixture), "pool_mixture_weights", "member")
        if self.greedy_opponents and self.paradigm != "fot":
            raise UsageError(f"greedy_opponents is for the fot paradigm, not {self.paradigm}")
        if self.pool_save_steps <= 0 or self.pool_swap_steps <= 0 or self.pool_window < 0:
            raise UsageError("pool_save_steps and pool_swap_steps must be positive and pool_window >= 0")
        if not 0.0 <= self.pool_latest_ratio <= 1.0:
            raise UsageError(f"pool_latest_ratio must be in [0, 1], got {self.pool_latest_ratio}")
        if not 0.0 < self.pool_recent_fraction <= 1.0:
            raise UsageError(f"pool_recent_fraction must be in (0, 1], got {self.pool_recent_fraction}")

    def _validate_league(self) -> None:
        """The league settings' part of :meth:`validate`: positive player counts, rates in [0, 1], step limits."""
        settings = {f.name: getattr(self, f.name) for f in fields(self) if f.name.startswith("league_")}
        if self.paradigm != "league":
            changed = [name for name, value in settings.items() if value != getattr(TrainConfig, name)]
            if changed:
                raise UsageError(f"{', '.join(changed)} {'is' if len(changed) == 1 else 'are'} for the league paradigm")
            return
        for name in ("league_main_agents", "league_main_exploiters", "league_exploiters"):
            if not isinstance(settings[name], int) or settings[name] < 1:
                raise UsageError(f"{name} must be a positive integer, got {settings[name]!r}")
        for name in ("league_threshold", "league_reset_probability"):
            if not 0.0 <= settings[name] <= 1.0:
                raise UsageError(f"{name} must be in [0, 1], got {settings[name]}")
        if not 0.0 < self.league_decay <= 1.0:
            raise UsageError(f"league_decay must be in (0, 1], got {self.league_decay}")
        if any("n_steps" in overrides for overrides in self.policy_overrides.values()):
            raise UsageError("a league turn is one rollout of each of a player's policies: drop policies.NAME.n_steps")
        if not 0 <= self.league_min_steps <= self.league_max_steps or self.league_max_steps <= 0:
            raise UsageError(
                f"league_min_steps {self.league_min_steps} and league_max_steps {self.league_max_steps} need "
                "0 <= min <= max and max > 0"
            )

    def to_dict(self) -> dict[str, Any]:
        """The config as plain data (what run.json records)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """The config :meth:`to_dict` wrote (lists back to tuples, PPO settings checked).

        :param data: plain data as :meth:`to_dict`, run.json or a config file gives it, ``ppo`` a table; missing
            keys take their defaults, an unknown key is a UsageError, and values (``--set``'s strings too) are read
            as their fields' types
        """
        name = data.get("defaults", LATEST_DEFAULTS)
        if name not in DEFAULT_SETS:
            raise UsageError(f"defaults: unknown set {name!r}; valid: {', '.join(DEFAULT_SETS)}")
        data = merge_tables(DEFAULT_SETS[name], dict(data))  # the set's values under everything given
        ppo = _replace_checked(PPOConfig(), data.pop("ppo", {}), "ppo")
        for key in (
            "checkpoints",
            "checkpoint_fractions",
            "foundation_steps",
            "pool_mixture",
            "pool_mixture_weights",
            "imitate_teacher",
            "imitate_opponents",
        ):
            if key in data and not isinstance(data[key], str):
                data[key] = tuple(data[key])
        return _replace_checked(cls(), data | {"ppo": ppo}, "config")


def check_mixture_weights(weights: tuple[float, ...], members: int, name: str, member: str) -> None:
    """A one-line UsageError unless ``weights`` is empty (uniform) or one finite weight >= 0 per member of a
    mixture, not all 0 (``pool_mixture_weights``, exploit's ``--weights``).

    :param weights: the weights given, in the members' order
    :param members: how many members the mixture has
    :param name: the setting, as the message names it
    :param member: what a member is called there (``member``, ``player of the target``)
    """
    fits = len(weights) == members and all(math.isfinite(w) and w >= 0 for w in weights) and sum(weights) > 0
    if weights and not fits:
        raise UsageError(
            f"{name} needs one weight >= 0 per {member} ({members}), all finite, not all 0; got {list(weights)}"
        )


def _replace_checked(obj, changes: dict[str, Any], where: str):
    """``dataclasses.replace`` that names unknown keys and coerces values to the field's type."""
    fields = {f.name: f for f in dataclasses.fields(obj)}
    unknown = sorted(set(changes) - set(fields))
    if unknown:
        raise UsageError(f"unknown {where} key(s) {unknown}; valid: {sorted(fields)}")
    coerced = {}
    for name, value in changes.items():
        default = getattr(obj, name)
        annotation = str(fields[name].type)  # an empty default says nothing of its items
        item = next((kind for kind in (str, float) if annotation.startswith(f"tuple[{kind.__name__}")), None)
        coerced[name] = _coerce(value, default, f"{where}.{name}", item)
    return dataclasses.replace(obj, **coerced)


def _coerce(value: Any, default: Any, where: str, item: type | None = None) -> Any:
    if isinstance(default, (PPOConfig, dict)):
        return value
    try:
        if isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                return value.lower() in ("true", "1")
            return bool(value)
        if isinstance(default, tuple):
            if isinstance(value, str):
                value = [v for v in value.strip("[]() ").split(",") if v.strip()]
            kind = item or (type(default[0]) if default else int)
            return tuple(kind(v).strip() if kind is str else kind(v) for v in value)
        if isinstance(default, int):
            number = float(value)
            if number != int(number):
                raise ValueError(value)
            return int(number)
        if isinstance(default, float):
            return float(value)
        return type(default)(value)
    except (TypeError, ValueError):
        raise UsageError(f"{where}: cannot read {value!r} as {type(default).__name__}") from None


SEED004_TABLE1 = {  # seed 004's Table 1, which is SB3's PPO defaults
    "learning_rate": 3e-4,
    "n_steps": 2048,
    "batch_size": 64,
    "n_epochs": 10,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
}
SEED002_APPENDIX = {  # seed 002's appendix 9.1 (TF-Agents' PPO), in SB3's terms
    "algo": "ppo_klpen",
    "kl_beta": 1.0,  # initial KL beta
    "kl_target": 1.0,  # adaptive KL target
    "kl_tolerance": 0.1,  # adaptive KL tolerance
    "kl_clip": False,  # importance ratio clipping 0
    "gae_lambda": 1.0,  # no GAE and no TD-lambda: Monte Carlo returns
    "n_steps": 1000,  # a replay buffer of 1000 steps, one episode
    "batch_size": 100,  # unstated; a divisor of the buffer, so no truncated mini-batch
    "learning_rate": 8e-5,
    "vf_coef": 0.5,  # value prediction loss coefficient c1
}
PRESETS: dict[str, dict[str, Any]] = {
    "seed004": {"ppo": SEED004_TABLE1, "checkpoint_fractions": (0.0, 4 / 21, 9 / 21, 15 / 21, 1.0)},
    "seed002": {"ppo": SEED002_APPENDIX},
    "seed002_pixels": {
        "ppo": SEED002_APPENDIX | {"policy": "CnnLstmPolicy", "lstm_hidden_size": 256},  # appendix 9.2: 256 units
        "env_options": {"obs_type": "pixels"},
    },
}
"""Named settings (``--preset``, an experiment's ``preset``) under a config file's and ``--set``'s values:
seed004 is Table 1 with its checkpoints at 0, 4, 9, 15 and 21 of 21 parts of the budget; seed002 its
adaptive-KL PPO; seed002_pixels that PPO on a CNN-LSTM over 64x64 pixels."""


def apply_preset(data: dict[str, Any], name: str, flag: str = "--preset") -> dict[str, Any]:
    """``data`` with the preset ``name`` under its own values (``ppo`` and ``env_options`` merged key by key).

    :param data: a config's plain data (a config file's, an experiment arm's)
    :param name: a key of :data:`PRESETS`: ``seed004``, ``seed002`` or ``seed002_pixels``
    :param flag: what the UsageError for an unknown ``name`` calls it: ``--preset``, or an experiment's ``preset``
    """
    if name not in PRESETS:
        raise UsageError(f"unknown {flag} {name!r}; valid: {', '.join(sorted(PRESETS))}")
    return merge_tables(PRESETS[name], data)


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on ``base``, tables (ppo, env_options, policies) merged key by key.

    :param base: the table whose values give way (a preset, an experiment's ``[train]``)
    :param over: the table whose values win: a nested table merges into ``base``'s table of the same key, any other
        value replaces ``base``'s
    :return: a new dict sharing no table with either argument, so that changing it changes neither (a preset stays
        as the module defines it)
    """
    out = copy.deepcopy(base)
    for k, v in copy.deepcopy(over).items():
        out[k] = merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The TOML file ``path``; UsageError in one line otherwise.

    :param path: the file to read (UTF-8 TOML)
    :param what: how the message names the file: ``"config file"``, ``"experiment file"``
    """
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise UsageError(f"{what} not found: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{what} {path} is not valid TOML: {e}") from None
    except UnicodeDecodeError:  # tomllib decodes the bytes as UTF-8 before it parses them
        raise UsageError(f"{what} {path} is not a text file (not UTF-8); give a TOML file") from None
    except OSError as e:
        raise UsageError(f"cannot read {what} {path}: {e.strerror}") from None


def load_toml(path: Path) -> dict[str, Any]:
    """A TOML config: top-level TrainConfig keys, a [ppo] table and [policies.NAME] tables.

    :param path: the ``--config`` file
    :return: its plain data for :meth:`TrainConfig.from_dict`, the ``[policies.NAME]`` tables as
        ``policy_overrides``
    """
    data = read_toml(path, "config file")
    if "policies" in data:
        data["policy_overrides"] = data.pop("policies")
    return data


def apply_sets(data: dict[str, Any], sets: list[str]) -> dict[str, Any]:
    """Apply ``--set key=value`` strings: ``ppo.n_steps=32``, ``timesteps=1000``, ``POLICY.learning_rate=1e-4``.

    :param data: a config's plain data: top-level TrainConfig keys, ``ppo``, ``env_options`` and
        ``policy_overrides`` tables
    :param sets: ``key=value`` strings, in order (a later one wins): a TrainConfig key, ``ppo.KEY``,
        ``env_options.KEY`` (the value read as an int, a float, true/false or else a string) or ``POLICY.KEY`` (a
        PPO key of one policy); other values stay strings for :meth:`TrainConfig.from_dict` to read
    :return: the data with the settings applied (an unknown TrainConfig key, or PPO key of ``POLICY.KEY``, is a
        UsageError here; an unknown ``ppo.KEY`` only in :meth:`TrainConfig.from_dict`)
    """
    data = copy.deepcopy(data)  # the caller's tables (a preset's, policy_overrides' per-policy ones) stay as they are
    ppo_keys = {f.name for f in dataclasses.fields(PPOConfig)}
    top_keys = {f.name for f in dataclasses.fields(TrainConfig)}
    for item in sets:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--set expects key=value, got {item!r}")
        head, dot, rest = key.partition(".")
        if not dot:
            if head not in top_keys:
                raise UsageError(f"--set: unknown key {head!r}; valid: {sorted(top_keys)} or ppo.KEY or POLICY.KEY")
            data[head] = value
        elif head == "ppo":
            data.setdefault("ppo", {})[rest] = value
        elif head == "env_options":
            data.setdefault("env_options", {})[rest] = _literal(value)
        else:
            if rest not in ppo_keys:
                raise UsageError(f"--set: unknown PPO key {rest!r}; valid: {sorted(ppo_keys)}")
            data.setdefault("policy_overrides", {}).setdefault(head, {})[rest] = value
    return data


def _literal(value: str) -> Any:
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(value.lower(), value)


def field_docs(module: str, name: str) -> dict[str, str]:
    """The docstrings of dataclass ``name``'s fields (the string literal after each), by field name.

    :param module: dotted name of the module that defines the dataclass; its source is read without importing it,
        so that ``--help`` can show the fields of configs whose modules load torch or pandas
    :param name: the dataclass, a top-level class of that module
    :return: field name -> its docstring, paragraphs kept, each on one line (separated by a blank line)
    """
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"no source for module {module!r}")
    source = Path(spec.origin).read_text()
    cls = next(n for n in ast.parse(source).body if isinstance(n, ast.ClassDef) and n.name == name)
    docs = {}
    for node, after in zip(cls.body, cls.body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = "\n\n".join(" ".join(p.split()) for p in after.value.value.split("\n\n"))
    return docs
