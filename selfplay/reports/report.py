"""``selfplay report``: evaluate the compared runs, analyse, and write the report folder.

::

    OUT/
      report.md, report.html    the document (the HTML embeds every figure)
      records.parquet           the evaluation records (see selfplay.reports.evaluation)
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
from selfplay.errors import UsageError
from selfplay.paradigms import playable_scripted
from selfplay.progress import Counter
from selfplay.reports import (
    answers,
    behaviour,
    divergence,
    evaluation,
    figures,
    racing,
    representations,
    stats,
    training,
)
from selfplay.reports.document import Document, Section, Table
from selfplay.reports.network import PolicyNetwork
from selfplay.reports.tournament import contender_players, elo_table, paradigm_ratings
from selfplay.run import Player, RunRecord, RunRef, checkpoint_player, scripted_player, split_side
from tournaments.folder import Tournament, crossplay_title
from tournaments.matches import PolicyCache
from tournaments.players import expand_runs
from tournaments.score_matrix import plot_score_matrix
from tournaments.tournament import game_options


@dataclass(frozen=True)
class ReportConfig:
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

    def validate(self) -> None:
        if not self.runs:
            raise UsageError("no runs given (an empty glob?)")
        if self.episodes <= 0:
            raise UsageError(f"--episodes must be positive, got {self.episodes}")


def build_report(cfg: ReportConfig, progress: bool = True, device: str = "cpu") -> Path:
    cfg.validate()
    torch.set_num_threads(1)  # small batched forward passes: one thread is fastest (FACTS), and no OpenMP fights
    judged = [judged_sides(ref) for ref in cfg.runs]
    run_dirs = [Path(sides[0][0].run) for sides in judged]
    _, run_set = expand_runs(run_dirs, "all")  # same env and spaces for all, distinct runs, else a one-line error
    entry = get_env(run_set.env)
    env_options = game_options(entry, run_set, scripted=(cfg.opponent,))
    tourney = Tournament.load(cfg.tournament, run_dirs) if cfg.tournament else None

    by_paradigm = len({sides[0][0].paradigm for sides in judged}) > 1  # compare paradigms (seeds pooled)
    cands = []
    for label, sides in zip(run_labels(run_dirs), judged):
        for players in sides:
            name = f"{label}:{players[0].side}" if len(sides) > 1 else label
            cands.append(
                evaluation.Contender(
                    name, players[0].paradigm, players[0].paradigm if by_paradigm else name, tuple(players)
                )
            )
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
        evaluation.save_records(records, staging / "records.parquet")
        doc.write(staging)

    return write_folder_atomic(cfg.out, fill, replace=True)


def playable_anchors(
    entry, env_options: dict, opponent: str, extra: tuple[str, ...] = ()
) -> tuple[tuple[str, ...], list[str]]:
    """The scripted anchors (and ``extra`` scripted players) that can play these games (``opponent`` first), and
    what the others said."""
    others = dict.fromkeys(a for a in (*answers.ANCHORS, *extra) if a != opponent)
    anchors, unplayable = playable_scripted(entry, entry.make(**env_options), others)
    return (opponent, *anchors), unplayable


def trained_mixtures(cands: list[evaluation.Contender], entry) -> dict[str, tuple[str, ...]]:
    """Contender -> the scripted members of the mixture its run trained against (runs with a mixture only)."""
    seen = {}
    for cand in cands:
        cfg = RunRecord.load(cand.players[0].run).train_config()
        if cfg.pool == "mixture":
            seen[cand.label] = tuple(m for m in cfg.pool_mixture if m in entry.scripted)
    return seen


def judged_sides(ref: str) -> list[list[Player]]:
    """``RUN:SIDE`` -> that side at every checkpoint; ``RUN`` -> every side that learned (sct: red and blue)."""
    head, side = split_side(ref)
    if side:
        return [checkpoint_player(ref, steps="all")]
    return [
        checkpoint_player(f"{head}:{s}", steps="all")
        for s in RunRecord.load(RunRef.parse(head).run_dir).learning_sides()
    ]


def run_labels(run_dirs: list[Path]) -> list[str]:
    """Short unique names for runs: the folder name, with parent folders added until they differ."""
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
    if behaviour.supports(entry.obs_layout) and "obs_0" in records:  # the lander's seed 004 analyses
        doc.sections += _lander_sections(
            records[records["opponent_group"] == cfg.opponent], entry, cands, cache, folder, cfg.seed
        )
    if "tiles" in records:  # races: laps, places, overtakes
        doc.sections.append(_race_section(cfg, episodes, records, yardstick, groups, step_seconds, fig))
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


def _race_section(cfg, episodes, records, yardstick, groups: list[str], step_seconds: float, fig: Path) -> Section:
    """Laps, lap times, places and overtakes against the opponent."""
    table = racing.race_table(
        episodes[episodes["opponent_group"] == cfg.opponent],
        records[records["opponent_group"] == cfg.opponent],
        step_seconds,
    )
    table = table[table["group"].isin(groups)]
    rc = Section(
        "Races",
        [f"Lap completion, lap time (finishers), finishing places and overtakes per race against {cfg.opponent}."],
    )
    rc.tables.append(Table("races", table, "Race statistics per session and paradigm"))
    if not table.empty:
        rc.figures.append(
            (
                f"Lap completion rate and mean place per session against {cfg.opponent}",
                figures.metric_by_session(
                    yardstick.assign(lap_completed=yardstick["finished"].astype(float)),
                    ["lap_completed", "place"],
                    fig / "races.png",
                ),
            )
        )
    return rc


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


def _lander_sections(records: pd.DataFrame, entry, cands, cache, folder: Path, seed: int) -> list[Section]:
    """Seed 004's analyses of the judged sides against the opponent: behaviour, representations, CPD."""
    fig = folder / "figures"
    groups = sorted({c.group for c in cands})
    own = records[records["group"].isin(groups)]
    last = own["session"].max()
    final = own[own["session"] == last]
    return [
        _behaviour_section(own, entry, fig),
        _representations_section(final, entry.obs_layout, seed, fig),
        _cpd_section(final, cands, cache, last, entry.obs_layout, seed, fig),
    ]


def _behaviour_section(own: pd.DataFrame, entry, fig: Path) -> Section:
    """Behaviour metrics compared between groups, action shares and positional heatmaps."""
    layout = entry.obs_layout
    table = behaviour.behaviour_table(own, layout)
    comparison = stats.compare_groups(table, list(behaviour.METRICS))
    sec = Section(
        "Behaviour",
        [
            "Per episode: attacker accuracy (cosine of its nose to the opponent descender) and aggression (inverse "
            "distance to it); descender recovery steps (from |angle| > 0.6 back below, above y 0.1), distance to the "
            "pad and speed (lower = more stable). Cohen's d and Welch's t-test between groups (seed 004, Fig. 6).",
        ],
    )
    sec.tables += [
        Table("behaviour", table, "Behaviour metrics per episode", show=False),
        Table(
            "behaviour_comparison",
            comparison,
            "Group comparison per session and metric",
            empty="a comparison needs two groups; this report has one",
        ),
    ]
    sec.figures.append(
        (
            "Behaviour metrics per session (95% CIs)",
            figures.metric_by_session(table, list(behaviour.METRICS), fig / "behaviour.png", log=("aggression",)),
        )
    )
    actions = behaviour.action_distribution(own)
    sec.tables.append(Table("actions", actions, "Action shares per session, group and role", show=False))
    sec.figures.append(
        (
            "Action distribution at the last session",
            figures.action_histograms(actions, fig / "actions.png", lambda rl: list(entry.action_names[rl])),
        )
    )
    first_last = sorted({own["session"].min(), own["session"].max()})
    pos = behaviour.positions(own[own["session"].isin(first_last)])
    sec.tables.append(Table("positions", pos, "Position densities (first and last session)", show=False))
    sec.figures.append(
        (
            "Positional heatmaps (side-canonical: every team seen as red; + = pad)",
            figures.position_heatmaps(pos, fig / "positions.png"),
        )
    )
    return sec


def _representations_section(final: pd.DataFrame, layout, seed: int, fig: Path) -> Section:
    """What the actors' latent features encode at the last checkpoint: t-SNE maps, selective neurons, probes."""
    rep = Section(
        "Representations",
        [
            "Latent features (the actor's last hidden layer) at the last checkpoint. Labels are true when a "
            f"normalised distance is below {representations.NEAR}. Probes are trained on 70% of the episodes and "
            "tested on the rest; base_rate is the majority-class accuracy (seed 004, Fig. 9).",
        ],
    )
    latents = representations.with_latents(final)
    if representations.latent_columns(final) and not latents.empty:
        _add_representations(rep, latents, layout, seed, fig)
    return rep


def _add_representations(rep: Section, latents: pd.DataFrame, layout, seed: int, fig: Path) -> None:
    tsne = representations.tsne_embedding(latents, layout, seed=seed)
    neurons = representations.selective_neurons(latents, layout)
    probes = representations.probe_accuracies(latents, layout, seed=seed)
    labels = representations.tactical_labels(latents, layout)
    constant = neurons[(neurons["positives"] == 0) | (neurons["positives"] == neurons["n"])]
    rep.text += [
        f"{r['label'].replace('_', ' ')} is {'never' if r['positives'] == 0 else 'always'} true in "
        f"{r['contender']}'s {r['n']} {r['role']} steps: no neuron or probe can separate it, so it has no panel."
        for _, r in constant.iterrows()
    ]
    rep.text.append(
        f"Each network (contender and role) is analysed on its own. The t-SNE maps embed up to "
        f"{representations.TSNE_POINTS} sampled steps per network; "
        "the neuron and probe tables use every step (n, positives)."
    )
    rep.tables += [
        Table("tsne", tsne, "t-SNE coordinates", show=False),
        Table("selective_neurons", neurons, "Most selective neuron per label (ranked by |AUC - 0.5|)"),
        Table("probes", probes, "Probe accuracies"),
    ]
    _add_representation_figures(rep, latents, tsne, neurons, probes, labels, fig)


def _add_representation_figures(rep: Section, latents, tsne, neurons, probes, labels, fig: Path) -> None:
    if not tsne.empty:
        rep.figures.append(
            (
                "t-SNE of latents, label-true points in red",
                figures.tsne_maps(tsne, representations.LABELS, fig / "tsne.png"),
            )
        )
    if (neurons["neuron"] >= 0).any():
        rep.figures.append(
            (
                "Activation of each label's most selective neuron",
                figures.neuron_densities(latents, neurons, labels, fig / "neurons.png"),
            )
        )
    measured = probes[probes["accuracy"].notna()]
    if len(measured):
        rep.figures.append(
            (
                "Probe test accuracies; black lines: the base rate (majority-class accuracy)",
                figures.grouped_bars(
                    measured,
                    "probe",
                    "contender",
                    "accuracy",
                    "label",
                    fig / "probes.png",
                    "test accuracy",
                    reference="base_rate",
                ),
            )
        )


def _cpd_section(final: pd.DataFrame, cands, cache, session: int, layout, seed: int, fig: Path) -> Section:
    """How much each policy's actions depend on each other agent's position (recurrent policies skipped)."""
    networks, skipped = {}, []
    for c in cands:
        player = c.players[session]
        for rl in player.policies:
            policy = cache.get(player, rl)
            if PolicyNetwork.supports(policy):
                networks[(c.label, rl)] = PolicyNetwork(policy)
            else:
                skipped.append(f"{c.label} {rl}")
    cpd = divergence.cpd_table(final, networks, layout, seed=seed)
    cp = Section(
        "Counterfactual policy divergence",
        [
            "Mean KL between a policy's action distribution on real states and on states where only one other "
            "agent's position is resampled from positions seen (seed 004, Fig. 5 A-B). "
            "0 = the policy ignores that agent.",
        ]
        + (
            [f"Not measured for recurrent policies (their action depends on the LSTM state too): {', '.join(skipped)}."]
            if skipped
            else []
        ),
    )
    cp.tables.append(Table("cpd", cpd, "Counterfactual policy divergence (nats)"))
    if not cpd.empty:
        cp.figures.append(
            (
                "Counterfactual policy divergence",
                figures.grouped_bars(cpd, "agent", "contender", "cpd", "role", fig / "cpd.png", "KL (nats)"),
            )
        )
    return cp
