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

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from envs.registry import get_env
from selfplay.errors import UsageError
from selfplay.reports import behaviour, divergence, evaluation, figures, racing, representations, stats, training
from selfplay.reports.document import Document, Section, Table, publish
from selfplay.reports.network import PolicyNetwork
from selfplay.reports.tournament import TournamentData, contender_players, elo_table, load_tournament, paradigm_ratings
from tournaments.matches import PolicyCache
from tournaments.players import checkpoint_player, expand_runs, scripted_player
from tournaments.tournament import game_options, plot_crossplay

MIN_EPISODES = 30  # fewer evaluation episodes per group and session than this earn a warning
LANDER_ACTIONS = {"descender": ["noop", "left", "main", "right"], "attacker": ["noop", "left", "main", "right", "fire"]}


@dataclass(frozen=True)
class ReportConfig:
    runs: tuple[str, ...]
    """RUN or RUN:SIDE per compared run (SIDE: which of its players is judged; default its learning side)."""
    out: Path
    tournament: Path | None = None
    episodes: int = evaluation.DEFAULT_EPISODES
    """Evaluation games per pairing and checkpoint (sides alternate)."""
    seed: int = 0
    opponent: str = "heuristic"
    """Scripted opponent when only one run is given."""

    def validate(self) -> None:
        if not self.runs:
            raise UsageError("no runs given (an empty glob?)")
        if self.episodes <= 0:
            raise UsageError(f"--episodes must be positive, got {self.episodes}")


def build_report(cfg: ReportConfig, progress: bool = True) -> Path:
    import torch

    cfg.validate()
    torch.set_num_threads(1)  # small batched forward passes: one thread is fastest (FACTS), and no OpenMP fights
    contenders = [checkpoint_player(ref, steps="all") for ref in cfg.runs]
    run_dirs = [Path(p[0].run) for p in contenders]
    _, facts = expand_runs(run_dirs, "all")  # same env and spaces for all, else a one-line error
    entry = get_env(facts["env"])
    env_options = game_options(entry, facts, scripted=(cfg.opponent,) if len(contenders) == 1 else ())
    tourney = load_tournament(cfg.tournament, run_dirs) if cfg.tournament else None

    paradigms = [p[0].paradigm for p in contenders]
    labels = run_labels(run_dirs)
    by_paradigm = len(set(paradigms)) > 1  # compare paradigms (seeds pooled); runs of one paradigm compare as runs
    cands = [
        evaluation.Contender(label, p[0].paradigm, p[0].paradigm if by_paradigm else label, tuple(p))
        for label, p in zip(labels, contenders)
    ]
    sessions = min(len(c.players) for c in cands)
    opponent = scripted_player(cfg.opponent) if len(cands) == 1 else None
    games = evaluation.plan_games(cands, sessions, cfg.episodes, cfg.seed, opponent)
    cache = PolicyCache(facts["records"])
    last = sessions - 1

    from rich.progress import Progress

    with Progress(disable=not progress) as bar:
        task = bar.add_task("evaluation episodes", total=len(games))
        records = evaluation.evaluate(games, entry, env_options, cache, latents=lambda g: g.session == last,
                                      on_game=lambda: bar.advance(task))

    out = Path(cfg.out)
    staging = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    (staging / "figures").mkdir(parents=True)
    try:
        band = entry.draw_band(entry.make(**env_options))
        doc = _document(cfg, cands, sessions, records, entry.name, band, run_dirs, tourney, cache, staging)
        evaluation.save_records(records, staging / "records.parquet")
        doc.write(staging)
        publish(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out


def run_labels(run_dirs: list[Path]) -> list[str]:
    """Short unique names for runs: the folder name, with parent folders added until they differ."""
    parts = [Path(d).resolve().parts for d in run_dirs]
    for depth in range(1, max(len(p) for p in parts) + 1):
        labels = ["/".join(p[-depth:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    return [str(d) for d in run_dirs]


def _document(cfg, cands, sessions, records, env_name, draw_band, run_dirs, tourney: TournamentData | None, cache, folder) -> Document:
    fig = folder / "figures"
    groups = sorted({c.group for c in cands})
    doc = Document(f"selfplay report: {env_name}, " + " vs ".join(groups))
    episodes = evaluation.episodes_table(records, draw_band)
    mine = episodes[episodes["group"].isin(groups)]

    # --- inference evaluations (seed 004 Table 2, Fig. 3) -------------------------------------
    summary = pd.DataFrame([
        {"session": s, "group": g, "checkpoint_step": int(d["checkpoint_step"].iat[0])} | stats.clipped_summary(d["net_return"])
        for (s, g), d in mine.groupby(["session", "group"])
    ])
    fits = pd.concat([stats.fit_curves(d["checkpoint_step"], d["mean"]).assign(group=g)
                      for g, d in summary.groupby("group")], ignore_index=True)
    inf = Section("Inference evaluations", [
        f"Deterministic head-to-head games at each of {sessions} checkpoints (session i = the i-th checkpoint of "
        f"every run), {cfg.episodes} games per pairing and session, sides swapped every other game. Net episode "
        "reward (lander) or return (racing) of each contender; statistics after clipping to the 5th-95th percentile (seed 004, Table 2).",
    ])
    inf.tables += [Table("inference_rewards", summary, "Net episode reward per session (clipped 5-95%)"),
                   Table("reward_trend_fits", fits.drop(columns=["params"]), "Trend fits of mean reward over checkpoints")]
    inf.figures.append(("Mean net reward per session with 95% CIs, and trend fits",
                        figures.inference_rewards(summary, fits, fig / "inference_rewards.png")))
    doc.sections.append(inf)

    if env_name == "lander":
        doc.sections += _lander_sections(records, cands, cache, folder, cfg.seed)
    else:
        table = racing.race_table(episodes, records)
        table = table[table["group"].isin(groups)]
        rc = Section("Races", ["Lap completion, lap time (finishers), finishing places and overtakes per race."])
        rc.tables.append(Table("races", table, "Race statistics per session and paradigm"))
        if not table.empty:
            rc.figures.append(("Lap completion rate and mean place per session",
                               figures.metric_by_session(mine.assign(lap_completed=mine["finished"].astype(float)),
                                                         ["lap_completed", "place"], fig / "races.png")))
        doc.sections.append(rc)

    # --- training curves ----------------------------------------------------------------------
    labels = [c.label for c in cands]
    curves = training.training_curves(run_dirs, labels=labels)
    bounds = training.phase_boundaries(run_dirs, labels)
    tr = Section("Training", ["Smoothed episode reward and approx KL of every policy over env steps (TensorBoard "
                              "smoothing 0.6); dotted lines mark phase starts."])
    tr.tables += [Table("training_curves", curves, "Training curves (long format)", show=False),
                  Table("phase_boundaries", bounds, "Phase starts")]
    if not curves.empty:
        tr.figures.append(("Training curves", figures.training_curves(curves, bounds, fig / "training.png")))
    doc.sections.append(tr)

    # --- tournament ratings ---------------------------------------------------------------------
    ranking = None
    if tourney is not None:
        ranking = paradigm_ratings(tourney.ratings, contender_players(tourney.ratings, cands))
        rt = Section("Ratings", [f"From tournament {tourney.folder}: Elo (seed 002, Algorithm 2), Bradley-Terry with "
                                 "bootstrap 95% intervals, and Nash averaging. Per paradigm: the compared side of each "
                                 "run at its last rated checkpoint (not, e.g., fot's frozen team), and the scripted anchors."])
        rt.tables += [Table("ratings", tourney.ratings, "Ratings of every player"),
                      Table("paradigm_ratings", ranking, "Ratings per paradigm (last checkpoints)"),
                      Table("elo_table", elo_table(tourney, ranking), "Seed 002 Table 1 layout")]
        rt.figures.append(("Bradley-Terry ratings with 95% intervals",
                           figures.ratings_intervals(tourney.ratings, fig / "ratings.png")))
        path = fig / "crossplay.png"
        plot_crossplay(tourney.crossplay, str(path), env_name)
        rt.figures.append(("Cross-play: mean score of row vs column", path))
        doc.sections.append(rt)

    doc.summary, doc.warnings = _summary(mine, sessions, cands, cfg, ranking, env_name)
    if tourney is not None:  # e.g. checkpoints that play identically: their ratings say nothing about learning
        doc.warnings += [f"Tournament: {w}" for w in tourney.meta.get("warnings", [])]
    return doc


def _lander_sections(records: pd.DataFrame, cands, cache, folder: Path, seed: int) -> list[Section]:
    fig = folder / "figures"
    groups = sorted({c.group for c in cands})
    own = records[records["group"].isin(groups)]
    table = behaviour.behaviour_table(own)
    comparison = stats.compare_groups(table, list(behaviour.METRICS))
    sec = Section("Behaviour", [
        "Per episode: attacker accuracy (cosine of its nose to the opponent descender) and aggression (inverse "
        "distance to it); descender recovery steps (from |angle| > 0.6 back below, above y 0.1), distance to the "
        "pad and speed (lower = more stable). Cohen's d and Welch's t-test between groups (seed 004, Fig. 6).",
    ])
    sec.tables += [Table("behaviour", table, "Behaviour metrics per episode", show=False),
                   Table("behaviour_comparison", comparison, "Group comparison per session and metric")]
    sec.figures.append(("Behaviour metrics per session (95% CIs)",
                        figures.metric_by_session(table, list(behaviour.METRICS), fig / "behaviour.png", log=("aggression",))))
    actions = behaviour.action_distribution(own)
    sec.tables.append(Table("actions", actions, "Action shares per session, group and role", show=False))
    sec.figures.append(("Action distribution at the last session",
                        figures.action_histograms(actions, fig / "actions.png", LANDER_ACTIONS.__getitem__)))
    first_last = sorted({own["session"].min(), own["session"].max()})
    pos = behaviour.positions(own[own["session"].isin(first_last)])
    sec.tables.append(Table("positions", pos, "Position densities (first and last session)", show=False))
    sec.figures.append(("Positional heatmaps (side-canonical: every team seen as red; + = pad)",
                        figures.position_heatmaps(pos, fig / "positions.png")))

    final = own[own["session"] == own["session"].max()]
    rep = Section("Representations", [
        "Latent features (the actor's last hidden layer) at the last checkpoint. Labels are true when a "
        f"normalised distance is below {representations.NEAR}. Probes are trained on 70% of the episodes and "
        "tested on the rest; base_rate is the majority-class accuracy (seed 004, Fig. 9).",
    ])
    latents = representations.with_latents(final)
    if representations.latent_columns(final) and not latents.empty:
        tsne = representations.tsne_embedding(latents, seed=seed)
        neurons = representations.selective_neurons(latents)
        probes = representations.probe_accuracies(latents, seed=seed)
        labels = representations.tactical_labels(latents)
        rep.tables += [Table("tsne", tsne, "t-SNE coordinates", show=False),
                       Table("selective_neurons", neurons, "Most selective neuron per label (ROC AUC)"),
                       Table("probes", probes, "Probe accuracies")]
        if not tsne.empty:
            rep.figures.append(("t-SNE of latents, label-true points in red",
                                figures.tsne_maps(tsne, representations.LABELS, fig / "tsne.png")))
        rep.figures.append(("Activation of each label's most selective neuron",
                            figures.neuron_densities(latents, neurons, labels, fig / "neurons.png")))
        if probes["accuracy"].notna().any():
            rep.figures.append(("Probe accuracies", figures.grouped_bars(
                probes, "probe", "group", "accuracy", "label", fig / "probes.png", "test accuracy")))

    networks, skipped = {}, []
    for c in cands:
        player = c.players[own["session"].max()]
        for rl in player.policies:
            policy = cache.get(player, rl)
            if PolicyNetwork.supports(policy):
                networks[(c.label, rl)] = PolicyNetwork(policy)
            else:
                skipped.append(f"{c.label} {rl}")
    cpd = divergence.cpd_table(final, networks, seed=seed)
    cp = Section("Counterfactual policy divergence", [
        "Mean KL between a policy's action distribution on real states and on states where only one other "
        "agent's position is resampled from positions seen (seed 004, Fig. 5 A-B). 0 = the policy ignores that agent.",
    ] + ([f"Not measured for recurrent policies (their action depends on the LSTM state too): {', '.join(skipped)}."]
         if skipped else []))
    cp.tables.append(Table("cpd", cpd, "Counterfactual policy divergence (nats)"))
    if not cpd.empty:
        cp.figures.append(("Counterfactual policy divergence", figures.grouped_bars(
            cpd, "agent", "group", "cpd", "role", fig / "cpd.png", "KL (nats)")))
    return [sec, rep, cp]


def paired_returns(episodes: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """Games between groups ``a`` and ``b``: one row per episode, the two sides' returns as columns a, b."""
    both = episodes[episodes["group"].isin([a, b])]
    wide = both.pivot_table(index="episode", columns="group", values="net_return", aggfunc="first")
    return wide.dropna(subset=[c for c in (a, b) if c in wide]).reindex(columns=[a, b])


def _summary(episodes: pd.DataFrame, sessions: int, cands, cfg: ReportConfig, ranking,
             env_name: str) -> tuple[list[str], list[str]]:
    """Plain-language findings and warnings about thin data, from the episodes and the ratings."""
    lines, warns = [], []
    reward = "net reward" if env_name == "lander" else "return"
    groups = sorted({c.group for c in cands})
    final = episodes[episodes["session"] == sessions - 1]
    if ranking is not None and len(ranking):
        key = "bt" if ranking["bt"].notna().any() else "elo"
        compared = ranking[ranking["paradigm"].isin({c.paradigm for c in cands})]
        anchors = ranking[~ranking["paradigm"].isin({c.paradigm for c in cands})]
        if len(compared):
            top = compared.iloc[0]
            text = f"The tournament ranks {top['paradigm']} first of the compared paradigms ({key} {top[key]:.0f}"
            if len(compared) > 1:
                second = compared.iloc[1]
                text += f", {top[key] - second[key]:.0f} above {second['paradigm']}"
                if key == "bt" and top["ci_low"] <= second["ci_high"]:
                    warns.append(f"The rating intervals of {top['paradigm']} and {second['paradigm']} overlap: "
                                 "the ranking is not certain.")
            lines.append(text + ")" + (", scripted anchors: " + ", ".join(
                f"{r['paradigm']} {r[key]:.0f}" for _, r in anchors.iterrows()) if len(anchors) else "") + ".")
    steps = ", ".join(f"{c.label} at step {c.players[sessions - 1].step}" for c in cands)
    if len(groups) >= 2:
        a, b = final.groupby("group")["net_return"].mean().reindex(groups).sort_values(ascending=False).index[:2]
        pairs = paired_returns(final, a, b)
        diff = stats.clipped_summary(pairs[a] - pairs[b])
        score = final.loc[final["episode"].isin(pairs.index) & (final["group"] == a), "score"]
        lines.append(f"At the last checkpoint ({steps}), {a} scores {diff['mean']:.1f} more {reward} per game than {b} "
                     f"(95% CI [{diff['ci_low']:.1f}, {diff['ci_high']:.1f}], clipped 5-95%) and a mean game score "
                     f"of {score.mean():.2f} against it (1 = won every game) over {len(pairs)} games.")
        if len(pairs) >= 2 and (pairs[a] - pairs[b]).std() > 0:
            from scipy import stats as st

            test = st.ttest_rel(pairs[a], pairs[b])  # the same games: a paired test (zero-sum: vs 0)
            d = float((pairs[a] - pairs[b]).mean() / (pairs[a] - pairs[b]).std(ddof=1))
            lines.append(f"Paired t-test over those games: p = {test.pvalue:.3g}, effect size d_z = {d:.2f}.")
            if test.pvalue > 0.05:
                warns.append(f"The last-checkpoint difference between {a} and {b} is not significant (p = {test.pvalue:.2g}).")
        if diff["ci_low"] <= 0 <= diff["ci_high"]:
            warns.append(f"The 95% interval of {a}'s advantage over {b} at the last checkpoint includes 0.")
    else:
        g = groups[0]
        s = stats.clipped_summary(final["net_return"])
        lines.append(f"At the last checkpoint ({steps}), {g} scores a mean {reward} of {s['mean']:.1f} per episode "
                     f"against {cfg.opponent} (95% CI [{s['ci_low']:.1f}, {s['ci_high']:.1f}]).")
    counts = [len(c.players) for c in cands]
    if len(set(counts)) > 1:
        warns.append(f"The runs have {', '.join(map(str, counts))} checkpoints: session i pairs each run's i-th, and "
                     f"only the first {sessions} are evaluated (the last one is {steps}).")
    counts = final.groupby("group").size()
    if counts.min() < MIN_EPISODES:
        warns.append(f"Only {counts.min()} evaluation games per group and checkpoint (seed 004 used 2,000); "
                     f"use --episodes {MIN_EPISODES} or more for firmer statistics.")
    per_paradigm = pd.Series([c.paradigm for c in cands]).value_counts()
    if per_paradigm.max() < 2:
        warns.append("One run (seed) per paradigm: a difference may be seed noise; train more seeds to be sure.")
    if sessions < 3:
        warns.append(f"Only {sessions} checkpoints in common: the trend fits are not meaningful.")
    return lines, warns
