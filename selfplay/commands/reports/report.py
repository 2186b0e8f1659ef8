"""``selfplay report``: evaluate the compared runs, analyse, and write the report folder.

::

    OUT/
      report.md, report.html    the document (the HTML embeds every figure)
      records.parquet           the evaluation records (see selfplay.commands.reports.evaluation)
      tables/*.csv              every table
      figures/*.png             every figure

The folder is built next to OUT and moved into place when complete.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import torch

from envs.registry import get_env
from selfplay.atomic import write_folder_atomic
from selfplay.commands.exploit import CURVES_FILE, ExploitRecord, target_label
from selfplay.commands.reports import (
    answers,
    evaluation,
    figures,
    skills,
    stats,
    training,
)
from selfplay.commands.reports.document import Document, Section, Table
from selfplay.commands.reports.game_sections import GameInputs, game_sections
from selfplay.commands.reports.tournament import contender_players, elo_table, paradigm_ratings
from selfplay.errors import UsageError
from selfplay.paradigms import playable_scripted
from selfplay.progress import Counter
from selfplay.run import Player, RunRecord, RunRef, checkpoint_player, scripted_player, split_side
from selfplay.skills import SkillPolicy
from tournaments.folder import Tournament, crossplay_title
from tournaments.matches import PolicyCache
from tournaments.players import expand_runs
from tournaments.score_matrix import plot_score_matrix
from tournaments.tournament import game_options


@dataclass(frozen=True)
class ReportConfig:
    """What ``selfplay report`` compares and how: the runs (and judged sides), the tournament, games per pairing, the
    seed and the opponent."""

    runs: tuple[str, ...]
    """RUN or RUN:SIDE per compared run (SIDE: which of its players is judged; default its learning side)."""
    out: Path
    """Report folder."""
    tournament: Path | None = None
    """A tournament folder over these runs: adds its ratings."""
    episodes: int = evaluation.DEFAULT_EPISODES
    """Evaluation games per pairing and checkpoint (sides alternate; seed 004: 2,000)."""
    seed: int = 0
    """Seed of the evaluation games and the analyses."""
    opponent: str = "heuristic"
    """Scripted opponent when only one run is given."""
    exploits: tuple[Path, ...] = ()
    """Folders of finished ``selfplay exploit`` runs (its --out) whose estimates and learning curves join the report,
    e.g. of the compared runs' final checkpoints."""

    def validate(self) -> None:
        """A one-line UsageError for no runs or a bad number of games."""
        if not self.runs:
            raise UsageError("no runs given (an empty glob?)")
        if self.episodes <= 0:
            raise UsageError(f"--episodes must be positive, got {self.episodes}")


def build_report(cfg: ReportConfig, progress: bool = True, device: str = "cpu") -> Path:
    """Evaluate the runs head to head and against the scripted players, analyse, and write the report folder (report.md,
    report.html, records.parquet, tables, figures) atomically; returns it.

    :param cfg: what to compare.
    :param progress: show a progress bar.
    :param device: the torch device the policies act on.
    """
    cfg.validate()
    exploits = [finished_exploit(folder) for folder in cfg.exploits]  # before any game: a bad folder writes nothing
    torch.set_num_threads(1)  # small batched forward passes: one thread is fastest (FACTS), and no OpenMP fights
    judged = [judged_sides(ref) for ref in cfg.runs]
    run_dirs = [Path(sides[0][0].run) for sides in judged]
    _, run_set = expand_runs(run_dirs, "all")  # same env and spaces for all, distinct runs, else a one-line error
    entry = get_env(run_set.env)
    env_options = game_options(entry, run_set, scripted=(cfg.opponent,))
    tourney = Tournament.load(cfg.tournament, run_dirs) if cfg.tournament else None

    cands = contenders(judged, run_dirs)
    seen = trained_mixtures(cands, entry)
    strategies = tuple(entry.scripted) if seen else ()  # held-out strategies are the game's others
    anchors, unplayable = playable_anchors(entry, env_options, cfg.opponent, strategies)
    sessions = min(len(c.players) for c in cands)
    games = evaluation.plan_games(
        cands,
        sessions,
        cfg.episodes,
        cfg.seed,
        scripted_player(cfg.opponent),
        tuple(scripted_player(a) for a in anchors),
    )
    cache = PolicyCache(run_set.records, device)
    last = sessions - 1

    with Counter("report", len(games), "evaluation games", enabled=progress) as bar:
        records = evaluation.evaluate(
            games,
            entry,
            env_options,
            cache,
            latents=lambda g: g.session == last and g.groups[1] == cfg.opponent,
            on_game=bar.advance,
        )

    def fill(staging: Path) -> None:
        (staging / "figures").mkdir()
        probe = entry.make(**env_options)
        doc = _document(
            cfg, cands, sessions, records, entry, entry.step_seconds(probe), run_dirs, tourney, cache, staging, seen
        )
        doc.warnings += [f"Not an anchor here: {why}." for why in unplayable]
        if exploits:
            doc.sections.append(_exploit_section(exploits, staging / "figures"))
        evaluation.save_records(records, staging / "records.parquet")
        doc.write(staging)

    return write_folder_atomic(cfg.out, fill, replace=True)


def contenders(judged: list[list[list[Player]]], run_dirs: list[Path]) -> list[evaluation.Contender]:
    """Every judged side of every run as a contender, labelled by its run (and side, where a run has several);
    grouped by paradigm (seeds pooled) when the runs' paradigms differ, else by run.

    :param judged: per run, its judged sides, each the side's player at every checkpoint, oldest first (what
        :func:`judged_sides` returns)
    :param run_dirs: the runs' folders, in the order of ``judged``; they name the labels (:func:`run_labels`)
    """
    by_paradigm = len({sides[0][0].paradigm for sides in judged}) > 1
    cands = []
    for label, sides in zip(run_labels(run_dirs), judged):
        for players in sides:
            name = f"{label}:{players[0].side}" if len(sides) > 1 else label
            group = players[0].paradigm if by_paradigm else name
            cands.append(evaluation.Contender(name, players[0].paradigm, group, tuple(players)))
    return cands


def playable_anchors(
    entry, env_options: dict, opponent: str, extra: tuple[str, ...] = ()
) -> tuple[tuple[str, ...], list[str]]:
    """The scripted anchors (and ``extra`` scripted players) that can play these games (``opponent`` first), and
    what the others said.

    :param entry: the game's registry entry (:class:`envs.registry.EnvEntry`)
    :param env_options: keyword arguments of the game's ``make``, as the evaluation plays it
    :param opponent: the scripted yardstick; it leads the anchors unchecked
    :param extra: scripted players to try besides :data:`~selfplay.commands.reports.answers.ANCHORS`, e.g. the
        game's every strategy for runs that trained against a mixture
    :return: (the anchor names, one refusal message per scripted player that cannot play)
    """
    others = dict.fromkeys(a for a in (*answers.ANCHORS, *extra) if a != opponent)
    anchors, unplayable = playable_scripted(entry, entry.make(**env_options), others)
    return (opponent, *anchors), unplayable


def trained_mixtures(cands: list[evaluation.Contender], entry) -> dict[str, tuple[str, ...]]:
    """Contender -> the scripted members of the mixture its run trained against (runs with a mixture only).

    :param cands: the contenders; each one's run config is read from its run folder
    :param entry: the game's registry entry: mixture members not in its ``scripted`` players (checkpoints) are left
        out
    """
    seen = {}
    for cand in cands:
        cfg = RunRecord.load(cand.players[0].run).train_config()
        if cfg.pool == "mixture":
            seen[cand.label] = tuple(m for m in cfg.pool_mixture if m in entry.scripted)
    return seen


def judged_sides(ref: str) -> list[list[Player]]:
    """``RUN:SIDE`` -> that side at every checkpoint; ``RUN`` -> every side that learned (sct: red and blue).

    :param ref: a run folder, with ``:SIDE`` to judge only that side
    :return: per judged side, its player at every checkpoint, oldest first
    """
    head, side = split_side(ref)
    if side:
        return [checkpoint_player(ref, steps="all")]
    return [
        checkpoint_player(f"{head}:{s}", steps="all")
        for s in RunRecord.load(RunRef.parse(head).run_dir).learning_sides()
    ]


def run_labels(run_dirs: list[Path]) -> list[str]:
    """Short unique names for runs: the folder name, with parent folders added until they differ.

    :param run_dirs: the runs' folders (resolved, so relative and absolute paths of one folder give one label)
    :return: one ``/``-joined label per run, in order; the full paths where no suffix is unique (a run given twice)
    """
    parts = [Path(d).resolve().parts for d in run_dirs]
    for depth in range(1, max(len(p) for p in parts) + 1):
        labels = ["/".join(p[-depth:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    return [str(d) for d in run_dirs]


def _document(
    cfg, cands, sessions, records, entry, step_seconds, run_dirs, tourney: Tournament | None, cache, folder, seen
) -> Document:
    fig = folder / "figures"
    groups = sorted({c.group for c in cands})
    doc = Document(f"selfplay report: {entry.name}, " + " vs ".join(groups))
    episodes = evaluation.episodes_table(records, next(iter(entry.goals), None))
    mine = episodes[episodes["group"].isin(groups)]
    yardstick = mine[mine["opponent_group"] == cfg.opponent]
    heads = mine[mine["opponent_group"].isin(groups)]
    reward = entry.return_name

    # the anchors, and the trend against the fixed opponent (seed 004 Table 2, Fig. 3)
    anchors = answers.anchor_table(mine[mine["session"] == sessions - 1])
    trends = answers.trend_table(yardstick)
    doc.sections.append(_inference_section(cfg, sessions, reward, anchors, trends, yardstick, heads, fig))
    if seen:
        doc.sections.append(_mixture_section(answers.mixture_table(anchors, seen)))
    judged = records[records["group"].isin(groups) & (records["opponent_group"] == cfg.opponent)]
    if not skills.skill_rows(judged).empty:
        last = int(judged["session"].max())
        policies = skill_policies(cands, cache, last)
        doc.sections.append(_skills_section(judged[judged["session"] == last], policies, step_seconds, fig))
    doc.sections += game_sections(
        GameInputs(entry, cfg.opponent, cfg.seed, cands, records, episodes, yardstick, groups, cache, fig, step_seconds)
    )
    doc.sections.append(_training_section(run_dirs, fig))
    ranking = None
    if tourney is not None:
        ranking = paradigm_ratings(tourney.ratings, contender_players(tourney.ratings, cands))
        doc.sections.append(_ratings_section(tourney, ranking, entry.name, fig))

    task = next(iter(entry.goals.values()), "did the game's task")
    doc.summary = answers.answers(anchors, trends, heads, cands, sessions, cfg.opponent, ranking, reward, task)
    doc.warnings = answers.warnings(mine, records[records["group"].isin(groups)], entry, sessions, cands, cfg.opponent)
    if tourney is not None:  # e.g. checkpoints that play identically: their ratings say nothing about learning
        doc.warnings += [f"Tournament: {w}" for w in tourney.warnings]
    return doc


def _inference_section(cfg, sessions: int, reward: str, anchors, trends, yardstick, heads, fig: Path) -> Section:
    """Every judged side against the opponent at each checkpoint, the anchors at the last, and head-to-head games."""
    inf = Section(
        "Inference evaluations",
        [
            f"Deterministic games at each of {sessions} checkpoints (session i = the i-th checkpoint of every run), "
            f"{cfg.episodes} games per pairing and session, sides swapped every other game. Every judged side plays "
            f"{cfg.opponent} at every checkpoint (the yardstick of the trend) and each scripted anchor at the last; "
            f"sides of different groups also play each other. Statistics of the {reward} are after clipping to the "
            "5th-95th percentile (seed 004, Table 2).",
        ],
    )
    summary = _session_summary(yardstick)
    fits = pd.concat(
        [stats.fit_curves(d["checkpoint_step"], d["mean"]).assign(group=g) for g, d in summary.groupby("group")],
        ignore_index=True,
    )
    inf.tables += [
        Table(
            "anchor_win_rates",
            anchors,
            "Last checkpoint against each scripted anchor: win rate with its Wilson 95% interval",
        ),
        Table(
            "trends",
            trends,
            f"Trend of the {reward} against {cfg.opponent} over checkpoints (slope per 10k env steps, 95% CI)",
        ),
        Table(
            "inference_rewards", summary, f"{reward.capitalize()} against {cfg.opponent} per session (clipped 5-95%)"
        ),
        Table("reward_trend_fits", fits.drop(columns=["params"]), "Trend model fits of the mean over checkpoints"),
    ]
    inf.figures.append(
        (
            f"Mean {reward} against {cfg.opponent} per session with 95% CIs, and trend fits",
            figures.inference_rewards(summary, fits, fig / "inference_rewards.png"),
        )
    )
    if not heads.empty:
        h2h = _session_summary(heads)
        inf.tables.append(
            Table("head_to_head", h2h, f"{reward.capitalize()} in head-to-head games per session (clipped 5-95%)")
        )
        inf.figures.append(
            (
                f"Mean {reward} in head-to-head games per session with 95% CIs",
                figures.inference_rewards(h2h, fits.iloc[0:0], fig / "head_to_head.png"),
            )
        )
    return inf


def skill_policies(cands, cache: PolicyCache, session: int) -> dict[tuple[str, str], SkillPolicy]:
    """(contender, role) -> its skill policy at checkpoint index ``session``, for the contenders that have one.

    :param cands: the judged sides (:class:`~selfplay.commands.reports.evaluation.Contender`)
    :param cache: loads their checkpoints' policies
    :param session: the checkpoint index
    """
    found = {}
    for c in cands:
        player = c.players[min(session, len(c.players) - 1)]
        for role in player.policies:
            policy = cache.get(player, role)
            if isinstance(policy, SkillPolicy):
                found[(c.label, role)] = policy
    return found


def _skills_section(final: pd.DataFrame, policies, step_seconds: float, fig: Path) -> Section:
    """Which skills the skill policies use, how often they switch, how well their discriminators name them, and a
    timeline per game (seed 001)."""
    shares, switching = skills.skill_shares(final), skills.switches(final)
    section = Section(
        "Skills",
        [
            "Skill policies (seed 001's HSL) at the last checkpoint against the yardstick: each skill's share of a "
            "role's steps, how often the skill in force changes (the selector chooses every k steps; it may choose "
            "the same skill again), the discriminator's accuracy at naming the skill in force from the step's "
            "observation and action (chance: 1/M; these greedy games are ones it never trained on), and the skills "
            "over a few games."
        ],
    )
    section.tables += [
        Table("skill_shares", shares, "Share of steps per skill, contender and role"),
        Table("skill_switches", switching, "Skill changes per 100 steps, distinct skills per game"),
        Table("skill_identifiability", skills.identifiability(final, policies), "Discriminator accuracy per policy"),
    ]
    timeline = figures.skill_timelines(final, fig / "skill_timelines.png", step_seconds)
    section.figures.append(("Skill in force per role over the first games", timeline))
    return section


def _mixture_section(table: pd.DataFrame) -> Section:
    """Runs trained against a mixture: the strategies they met in training against those held out."""
    return Section(
        "Against the mixture",
        [
            "Runs that trained against a mixture of opponent strategies (pool mixture: one drawn per episode, its "
            "identity hidden) at their last checkpoint against every scripted strategy of the game: those in their "
            "mixture (seen) and the others (held-out). The pooled rows add the games up: every strategy gets the "
            "same number, so the seen row is the win rate against the whole mixture. noop and random, unless in "
            "the mixture, are reference players and stay out of the pooled rows. Checkpoint members and the "
            "paradigm's default opponent are not scripted anchors and have no row here."
        ],
        [Table("mixture_win_rates", table, "Win rate against seen and held-out strategies, Wilson 95% intervals")],
    )


def finished_exploit(folder: Path) -> tuple[ExploitRecord, pd.DataFrame]:
    """The record and learning curves of the finished exploit in ``folder``; a one-line UsageError otherwise.

    :param folder: a ``selfplay exploit`` folder (its ``--out``)
    """
    try:
        record = ExploitRecord.load(folder)
        curves = pd.read_csv(folder / CURVES_FILE)
    except (OSError, ValueError, TypeError) as e:
        raise UsageError(f"--exploit {folder}: not a finished selfplay exploit folder ({type(e).__name__})") from None
    if not record.learners:
        raise UsageError(f"--exploit {folder}: its exploit has not finished (run selfplay exploit again)")
    return record, curves


def _exploit_section(exploits: list[tuple[ExploitRecord, pd.DataFrame]], fig: Path) -> Section:
    """Each exploit's estimate (the best learner's fresh-game score minus 0.5, Wilson 95%) and learning curves."""
    rows = [
        {"target": target_label(r.config["target"]), "timesteps": r.config["timesteps"], "learners": len(r.learners)}
        | {"exploitability": r.exploitability, "low": r.exploitability_low, "high": r.exploitability_high}
        | {"best": r.best["run"], "best_step": r.best["step"], "fresh_games": r.best["games"]}
        for r, _ in exploits
    ]
    section = Section(
        "Exploitability",
        [
            "How far fresh PPO learners got against each frozen target (selfplay exploit: Timbers et al. 2020's "
            "approximate exploitability, a lower bound): the best learner's score on fresh games minus 0.5, with "
            "Wilson's 95% interval over those games; 0 is not beaten, 0.5 loses every game."
        ],
        [Table("exploitability", pd.DataFrame(rows), "Exploitability estimates")],
    )
    for k, (record, curves) in enumerate(exploits):
        label = target_label(record.config["target"])
        section.figures.append(
            (f"Learners against {label}", figures.exploitability_curves(curves, label, fig / f"exploitability_{k}.png"))
        )
    return section


def _training_section(run_dirs: list[Path], fig: Path) -> Section:
    """Every policy's smoothed training curves, with the phase starts."""
    labels = run_labels(run_dirs)
    curves = training.training_curves(run_dirs, labels=labels)
    bounds = training.phase_boundaries(run_dirs, labels)
    tr = Section(
        "Training",
        [
            "Smoothed episode reward and approx KL of every policy over env steps (TensorBoard "
            "smoothing 0.6); dotted lines mark phase starts. Teammates learn from their team's "
            "reward, so their reward curves coincide (each line has its own colour; coinciding lines dash in turn)."
        ],
    )
    tr.tables += [
        Table("training_curves", curves, "Training curves (long format)", show=False),
        Table("phase_boundaries", bounds, "Phase starts", empty="every run has a single phase"),
    ]
    if not curves.empty:
        tr.figures.append(("Training curves", figures.training_curves(curves, bounds, fig / "training.png")))
    return tr


def _ratings_section(tourney: Tournament, ranking: pd.DataFrame, env_name: str, fig: Path) -> Section:
    """The tournament's ratings of every player and per paradigm, and its cross-play matrix."""
    rt = Section(
        "Ratings",
        [
            f"From tournament {tourney.folder}: Elo (seed 002, Algorithm 2), Bradley-Terry with "
            "bootstrap 95% intervals, and Nash averaging. Per paradigm: every judged side of each "
            "run at its last rated checkpoint (sct: both teams; not, e.g., fot's frozen team), "
            "and the scripted anchors."
        ],
    )
    rt.tables += [
        Table("ratings", tourney.ratings, "Ratings of every player"),
        Table("paradigm_ratings", ranking, "Ratings per paradigm (last checkpoints)"),
        Table("elo_table", elo_table(tourney, ranking), "Seed 002 Table 1 layout"),
    ]
    rt.figures.append(
        (
            "Bradley-Terry ratings with 95% intervals",
            figures.ratings_intervals(tourney.ratings, fig / "ratings.png"),
        )
    )
    path = plot_score_matrix(tourney.crossplay, fig / "crossplay.png", crossplay_title(env_name))
    rt.figures.append(("Cross-play: mean score of row vs column", path))
    return rt


def _session_summary(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per (session, group): the checkpoint step and the clipped summary of the episodes' returns."""
    return pd.DataFrame(
        [
            {"session": s, "group": g, "checkpoint_step": int(d["checkpoint_step"].iat[0])}
            | stats.clipped_summary(d["net_return"])
            for (s, g), d in episodes.groupby(["session", "group"])
        ]
    )
