"""The report's summary: the questions a user asks of a comparison, answered with intervals, and the warnings
(thin data, degenerate results) a reader must see first. Pure functions of the episodes and records tables."""

from __future__ import annotations

import numpy as np
import pandas as pd

from selfplay.commands.reports import sanity, stats
from tournaments.competence import YARDSTICK, parity, wilson
from tournaments.ratings import headline_rating

MIN_EPISODES = 30  # fewer evaluation episodes per group and session than this earn a warning
ANCHORS = ("noop", "random", YARDSTICK)  # every contender meets each at the last checkpoint
BASELINES = ("noop", "random")
"""Reference players, not strategies: the pooled seen / held-out win rates of a mixture leave them out."""


def anchor_table(last: pd.DataFrame) -> pd.DataFrame:
    """Per (contender, anchor) at the last checkpoint: games, wins, draws, losses, win rate with its 95% CI, the
    score (draws half) with Wilson's 95% CI, and (games with a goal) the share of those games in which the
    contender and the anchor had done the task.

    :param last: episodes (:func:`~selfplay.commands.reports.evaluation.episodes_table`) of the judged sides at
        the last session; rows whose opponent is not a compared group (a scripted anchor) are counted
    :return: one row per (contender, anchor), anchors in :data:`ANCHORS` order, then the others
    """
    rows = []
    scripted = last[~last["opponent_group"].isin(set(last["group"]))]
    for (contender, anchor), d in scripted.groupby(["contender", "opponent"]):
        wins, losses = int((d["score"] == 1).sum()), int((d["score"] == 0).sum())
        rate = stats.win_rate(wins, len(d))
        rows.append(
            {
                "contender": contender,
                "anchor": anchor,
                "checkpoint_step": int(d["checkpoint_step"].iat[0]),
                "games": len(d),
                "wins": wins,
                "draws": len(d) - wins - losses,
                "losses": losses,
                "win_rate": rate["rate"],
                "ci_low": rate["ci_low"],
                "ci_high": rate["ci_high"],
                "mean_return": float(d["net_return"].mean()),
                "score": float(d["score"].mean()),
                "score_low": wilson(float(d["score"].sum()), len(d))[0],
                "score_high": wilson(float(d["score"].sum()), len(d))[1],
                "goal": float(d["goal"].mean()) if "goal" in d else np.nan,
                "anchor_goal": float(d["opponent_goal"].mean()) if "opponent_goal" in d else np.nan,
            }
        )
    order = {a: k for k, a in enumerate(ANCHORS)}
    out = pd.DataFrame(
        rows,
        columns=[
            "contender",
            "anchor",
            "checkpoint_step",
            "games",
            "wins",
            "draws",
            "losses",
            "win_rate",
            "ci_low",
            "ci_high",
            "mean_return",
            "score",
            "score_low",
            "score_high",
            "goal",
            "anchor_goal",
        ],
    )
    return out.sort_values(
        ["contender", "anchor"], key=lambda c: c.map(order) if c.name == "anchor" else c, ignore_index=True
    )


def strategy_kind(anchor: str, members: tuple[str, ...]) -> str:
    """What ``anchor`` was to a side trained against the mixture ``members``: seen, held-out, or reference
    (noop and random, unless in the mixture: :data:`BASELINES`).

    :param anchor: a scripted player's name
    :param members: the scripted members of the side's training mixture
    :return: ``seen``, ``reference`` or ``held-out``
    """
    return "seen" if anchor in members else "reference" if anchor in BASELINES else "held-out"


def mixture_table(anchors: pd.DataFrame, seen: dict[str, tuple[str, ...]]) -> pd.DataFrame:
    """Per contender trained against a mixture (``seen``: contender -> the scripted members it trained against):
    the win rate against each scripted anchor, marked by :func:`strategy_kind`, and pooled over the seen members
    (the whole mixture: every member gets the same games) and over the held-out ones, with Wilson 95% intervals.

    :param anchors: from :func:`anchor_table`
    :param seen: contender -> the scripted members of the mixture it trained against
        (:func:`~selfplay.commands.reports.report.trained_mixtures`)
    """
    rows = []
    for contender, members in seen.items():
        mine = anchors[anchors["contender"] == contender]
        mine = mine.assign(strategies=[strategy_kind(a, members) for a in mine["anchor"]])
        for _, row in mine.iterrows():
            rows.append(row[["contender", "anchor", "strategies", "games", "wins", "win_rate", "ci_low", "ci_high"]])
        for kind, pooled in mine[mine["strategies"] != "reference"].groupby("strategies"):
            wins, games = int(pooled["wins"].sum()), int(pooled["games"].sum())
            rate = stats.win_rate(wins, games)
            name = "the mixture (seen)" if kind == "seen" else "held-out strategies"
            rows.append(
                pd.Series(
                    {"contender": contender, "anchor": name, "strategies": f"{kind}, pooled", "games": games}
                    | {"wins": wins, "win_rate": rate["rate"], "ci_low": rate["ci_low"], "ci_high": rate["ci_high"]}
                )
            )
    columns = ["contender", "anchor", "strategies", "games", "wins", "win_rate", "ci_low", "ci_high"]
    return pd.DataFrame(rows, columns=columns).reset_index(drop=True)


TREND_UNIT = 10_000  # env steps: trend slopes are per this many


def trend_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per contender: the least-squares slope of its episode returns over checkpoint steps (per TREND_UNIT env
    steps) with its 95% CI, the first and last checkpoints' means, and a verdict from the interval's sign.

    :param episodes: episodes (:func:`~selfplay.commands.reports.evaluation.episodes_table`) against one fixed
        opponent, every session
    """
    rows = []
    for contender, d in episodes.groupby("contender"):
        t = stats.trend(d["checkpoint_step"] / TREND_UNIT, d["net_return"])
        means = d.groupby("checkpoint_step")["net_return"].mean()
        verdict = (
            "improving"
            if t["ci_low"] > 0
            else "worsening"
            if t["ci_high"] < 0
            else "no detectable trend"
            if np.isfinite(t["slope"])
            else "too few checkpoints"
        )
        rows.append(
            {
                "contender": contender,
                "checkpoints": len(means),
                "first_step": int(means.index[0]),
                "first_mean": float(means.iloc[0]),
                "last_step": int(means.index[-1]),
                "last_mean": float(means.iloc[-1]),
            }
            | t
            | {"verdict": verdict}
        )
    return pd.DataFrame(rows)


def _verdict(row) -> str:
    if row["ci_low"] > 0.5:
        return "beats"
    loss = stats.win_rate(int(row["losses"]), int(row["games"]))
    return "loses to" if loss["ci_low"] > 0.5 else "is not clearly better than"


def answers(
    anchors: pd.DataFrame,
    trends: pd.DataFrame,
    heads: pd.DataFrame,
    cands,
    sessions: int,
    opponent: str,
    ranking,
    reward: str,
    task: str = "did the game's task",
) -> list[str]:
    """The summary's first lines: the questions a user asks of a comparison, each answered with its interval
    (``task``: what the game's goal means, e.g. "landed on the pad").

    :param anchors: from :func:`anchor_table`
    :param trends: from :func:`trend_table`
    :param heads: the judged sides' head-to-head episodes (opponent a compared group), every session
    :param cands: the contenders (:class:`~selfplay.commands.reports.evaluation.Contender`)
    :param sessions: checkpoints evaluated; the head-to-head answer reads the last one
    :param opponent: the fixed scripted opponent of the trends
    :param ranking: the tournament's per-paradigm ratings
        (:func:`~selfplay.commands.reports.tournament.paradigm_ratings`); None: no tournament, no rating answer
    :param reward: what a return is called in the text, the game's ``EnvEntry.return_name``
    :param task: the game's goal in words, a verb phrase
    :return: one sentence per answer
    """
    lines = _anchor_answers(anchors, task) + _trend_answers(trends, opponent, reward)
    paradigms = sorted({c.paradigm for c in cands})
    if len(paradigms) == 1:
        lines.append(f"Only one paradigm ({paradigms[0]}) is compared, so no paradigm is ranked.")
    lines += _head_to_head_answer(heads[heads["session"] == sessions - 1], paradigms, reward)
    if ranking is not None and len(ranking) and len(paradigms) > 1:
        lines.append(_rating_answer(ranking, paradigms))
    return lines


def _anchor_answers(anchors: pd.DataFrame, task: str) -> list[str]:
    """Per contender: its win rate against each anchor at its last checkpoint, and where it stands against the
    yardstick: parity or not, and how often each side did the game's ``task`` in those games."""
    lines = []
    for contender, d in anchors.groupby("contender", sort=False):
        parts = [
            f"{_verdict(r)} {r['anchor']} ({r['wins']}/{r['games']} won, {r['win_rate']:.0%}, 95% CI "
            f"{r['ci_low']:.0%}-{r['ci_high']:.0%})"
            for _, r in d.iterrows()
        ]
        lines.append(
            f"Against the anchors at its last checkpoint (step {d['checkpoint_step'].iat[0]}), {contender} "
            + "; ".join(parts)
            + "."
        )
        for _, r in d[d["anchor"] == YARDSTICK].iterrows():
            stand = parity(r["score_low"], r["score_high"])
            goal = (
                f"; it {task} in {r['goal']:.0%} of those games, the {YARDSTICK} in {r['anchor_goal']:.0%}"
                if np.isfinite(r["goal"])
                else ""
            )
            lines.append(
                f"Against the {YARDSTICK}, the competence yardstick, {contender} scores {r['score']:.2f} (draws half; "
                f"Wilson 95% CI {r['score_low']:.2f}-{r['score_high']:.2f} over {r['games']} games): {stand} "
                f"parity{goal}."
            )
    return lines


def _trend_answers(trends: pd.DataFrame, opponent: str, reward: str) -> list[str]:
    """Per contender: whether it improves against ``opponent`` over training."""
    lines = []
    for _, t in trends.iterrows():
        if not np.isfinite(t["slope"]):
            lines.append(f"{t['contender']}: too few checkpoints ({t['checkpoints']}) to tell a trend.")
            continue
        lines.append(
            f"Over training, {t['contender']} is {t['verdict']} against {opponent}: {t['slope']:+.1f} "
            f"{reward} per {TREND_UNIT:,} env steps (95% CI [{t['ci_low']:+.1f}, {t['ci_high']:+.1f}]); mean "
            f"{t['first_mean']:.1f} at step {t['first_step']} -> {t['last_mean']:.1f} at step {t['last_step']}."
        )
    return lines


def _head_to_head_answer(final: pd.DataFrame, paradigms: list[str], reward: str) -> list[str]:
    """The best two groups' paired head-to-head games at the last checkpoint (none with fewer than two groups)."""
    groups = sorted(final["group"].unique())
    if len(groups) < 2:
        return []
    a, b = final.groupby("group")["net_return"].mean().reindex(groups).sort_values(ascending=False).index[:2]
    pairs = paired_returns(final, a, b)
    diff = stats.clipped_summary(pairs[a] - pairs[b])
    score = final.loc[final["episode"].isin(pairs.index) & (final["group"] == a), "score"]
    sure = diff["ci_low"] > 0
    what = "paradigm" if len(paradigms) > 1 else "side"
    verdict = f"{a} beats {b}" if sure else f"no detectable difference between the {what}s {a} and {b} at this budget"
    return [
        f"Head-to-head at the last checkpoint, {verdict}: "
        f"{a} scores {diff['mean']:+.1f} {reward} per game against {b} (95% CI [{diff['ci_low']:+.1f}, "
        f"{diff['ci_high']:+.1f}], clipped 5-95%), a mean game score of {score.mean():.2f} over {len(pairs)} games."
    ]


def _rating_answer(ranking: pd.DataFrame, paradigms: list[str]) -> str:
    """How far apart the tournament rates the top two paradigms."""
    key = headline_rating(ranking)
    compared = ranking[ranking["paradigm"].isin(paradigms)]
    top, second = compared.iloc[0], compared.iloc[1]
    apart = key == "bt" and top["ci_low"] > second["ci_high"]
    return (
        f"The tournament rates {top['paradigm']} {top[key] - second[key]:.0f} {key} above "
        f"{second['paradigm']} ({'intervals apart' if apart else 'intervals overlap: not certain'})."
    )


def warnings(mine: pd.DataFrame, records: pd.DataFrame, entry, sessions: int, cands, opponent: str) -> list[str]:
    """Thin data and degenerate results: what a reader must know before trusting the figures.

    :param mine: the judged sides' episodes (:func:`~selfplay.commands.reports.evaluation.episodes_table`)
    :param records: the judged sides' records (:mod:`~selfplay.commands.reports.evaluation`)
    :param entry: the game's registry entry: its action names, failure and goal flags
    :param sessions: checkpoints evaluated (the fewest any run has)
    :param cands: the contenders (:class:`~selfplay.commands.reports.evaluation.Contender`)
    :param opponent: the fixed scripted opponent; identical checkpoints are looked for in games against it
    :return: one sentence per warning; empty when nothing is wrong
    """
    warns = []
    steps = ", ".join(f"{c.label} at step {c.players[sessions - 1].step}" for c in cands)
    counts = [len(c.players) for c in cands]
    if len(set(counts)) > 1:
        warns.append(
            f"The runs have {', '.join(map(str, counts))} checkpoints: session i pairs each run's i-th, and "
            f"only the first {sessions} are evaluated (the last one is {steps})."
        )
    per_group = mine[mine["session"] == sessions - 1].groupby(["group", "opponent_group"]).size()
    if len(per_group) and per_group.min() < MIN_EPISODES:
        warns.append(
            f"Only {per_group.min()} evaluation games per pairing and checkpoint (seed 004 used 2,000); "
            f"use --episodes {MIN_EPISODES} or more for firmer statistics."
        )
    per_paradigm = pd.Series([c.paradigm for c in cands]).value_counts()
    if len({c.paradigm for c in cands}) > 1 and per_paradigm.max() < 2:
        warns.append("One run (seed) per paradigm: a difference may be seed noise; train more seeds to be sure.")
    if sessions < 3:
        warns.append(f"Only {sessions} checkpoints in common: the trends are not meaningful.")
    yard = records[records["opponent_group"] == opponent]
    for _, r in sanity.identical_checkpoints(yard).iterrows():
        warns.append(
            f"{r['contender']}'s checkpoints at steps {', '.join(map(str, r['steps']))} play identically in "
            f"all {r['games']} games against {opponent}: training changed nothing they do."
        )
    names = entry.action_names
    last = records[records["session"] == sessions - 1]
    for _, r in sanity.dominant_actions(last).iterrows():
        action = r["action"]
        if not isinstance(action, list) and r["role"] in names and 0 <= action < len(names[r["role"]]):
            action = names[r["role"]][action]
        warns.append(
            f"{r['contender']}'s {r['role']} takes the action {action} on {r['share']:.0%} of its steps at "
            f"step {r['checkpoint_step']}: a collapsed policy."
        )
    for _, r in sanity.flag_rates(last, list(entry.failures)).iterrows():
        if r["games"] > r["total"] / 2:
            warns.append(
                f"{r['contender']} {entry.failures[r['flag']]} in {r['games']} of its {r['total']} games "
                "at the last checkpoint."
            )
    for flag, meaning in entry.goals.items():
        rates = sanity.flag_rates(records, [flag])
        if len(rates) and rates["games"].sum() == 0:
            warns.append(f"No judged player {meaning} in any evaluation game (a rate of 0 everywhere).")
    return warns


def paired_returns(episodes: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """Games between groups ``a`` and ``b``: one row per episode, the two sides' returns as columns a, b.

    :param episodes: episodes (:func:`~selfplay.commands.reports.evaluation.episodes_table`), e.g. the last
        session's head-to-head games
    :param a: the first group
    :param b: the second group
    :return: indexed by episode; episodes missing either side are dropped (a group with no games at all is
        kept as a NaN column instead)
    """
    both = episodes[episodes["group"].isin([a, b])]
    wide = both.pivot_table(index="episode", columns="group", values="net_return", aggfunc="first")
    return wide.dropna(subset=[c for c in (a, b) if c in wide]).reindex(columns=[a, b])
