import pandas as pd
import pytest

from selfplay.commands.reports import seeds
from selfplay.commands.reports.experiment import ANCHOR_GAMES, PAIR_LINES, _anchor_line, _summary, anchor_results


def test_mixture_arms_are_scored_on_seen_and_held_out_strategies():
    players = pd.DataFrame(
        [
            {"player": f"{arm}{seed}@{session}", "arm": arm, "seed": seed, "session": session}
            for arm in ("single", "mixed")
            for seed in (0, 1)
            for session in (0, 1)
        ]
    )
    wins = {"cautious": 1.0, "aggressive": 0.0, "heuristic": 0.0, "noop": 1.0}
    results = pd.DataFrame(
        [
            {"player": f"{arm}{seed}@1", "opponent": anchor, "score": score}
            for arm in ("single", "mixed")
            for seed in (0, 1)
            for anchor, score in wins.items()
            for _ in range(3)
        ]
        + [{"player": "mixed0@0", "opponent": "cautious", "score": 0.0}]  # not the last checkpoint: left out
    )
    seen = {"single": ("cautious",), "mixed": ("cautious", "aggressive")}
    table = anchor_results(results, players, ("cautious", "aggressive", "heuristic", "noop"), seen)
    rows = table.set_index(["arm", "anchor"])
    assert rows.at[("single", "aggressive"), "strategies"] == "held-out"
    assert rows.at[("mixed", "aggressive"), "strategies"] == "seen"
    assert rows.at[("single", "seen (pooled)"), "win_rate"] == 1.0
    # held out of single: aggressive and heuristic (noop is a reference player, not a strategy)
    assert rows.at[("single", "held-out (pooled)"), "win_rate"] == 0.0
    assert rows.at[("single", "held-out (pooled)"), "games"] == 12
    assert rows.at[("mixed", "seen (pooled)"), "win_rate"] == pytest.approx(0.5)
    assert rows.at[("mixed", "cautious"), "games"] == 6
    assert rows.at[("mixed", "noop"), "strategies"] == "reference"
    assert table["arm"].tolist()[:6] == ["single"] * 6  # arm by arm (players' order), anchors in their order
    assert table["anchor"].tolist()[:6] == [
        "cautious",
        "aggressive",
        "heuristic",
        "noop",
        "seen (pooled)",
        "held-out (pooled)",
    ]
    plain = anchor_results(results, players, ("cautious", "noop"))
    assert "strategies" not in plain and len(plain) == 4


@pytest.mark.parametrize("games", [6, 20])
def test_an_anchor_verdict_needs_enough_games_a_checkpoint(games):
    """Three seeds that win every game against noop: with 6 games a checkpoint the report cannot tell, with 20 it
    says the arm beats noop, with the interval and the games behind it."""
    players = pd.DataFrame([{"player": f"a{seed}@1", "arm": "a", "seed": seed, "session": 1} for seed in range(3)])
    won = [{"player": f"a{seed}@1", "opponent": "noop", "score": 1.0} for seed in range(3) for _ in range(games)]
    mixed = [{"player": f"a{s}@1", "opponent": "random", "score": float(k % 2)} for s in range(3) for k in range(games)]
    table = anchor_results(pd.DataFrame(won + mixed), players, ("noop", "random"))
    line = _anchor_line("a", table)
    if games < ANCHOR_GAMES:
        assert line.startswith(
            "a beats no anchor; too few games to tell for noop (1.00 [0.82, 1.00], 3 seeds, 18 games)"
        )
        assert f"{games} a checkpoint, under the {ANCHOR_GAMES}" in line
    else:
        assert line.startswith("a beats noop (1.00 [0.94, 1.00], 3 seeds, 60 games); not random (0.50")


def test_brittleness_is_read_against_how_hard_each_strategy_is_for_every_arm():
    """The rammer is easy and the sniper hard for both arms; the mixture arm trained on the sniper. Its raw
    held-out score (the rammer) is higher than its seen one, yet against difficulty it does better on what it saw."""
    players = pd.DataFrame(
        [{"player": f"{arm}{seed}@1", "arm": arm, "seed": seed, "session": 1} for arm in ("a", "b") for seed in (0, 1)]
    )
    scores = {("a", "rammer"): 0.8, ("a", "sniper"): 0.4, ("b", "rammer"): 0.6, ("b", "sniper"): 0.0}
    results = pd.DataFrame(
        [
            {"player": f"{arm}{seed}@1", "opponent": anchor, "score": float(k < 10 * score)}
            for (arm, anchor), score in scores.items()
            for seed in (0, 1)
            for k in range(10)
        ]
    )
    table = anchor_results(results, players, ("rammer", "sniper"), {"a": ("sniper",)}).set_index(["arm", "anchor"])
    assert table.at[("a", "seen (pooled)"), "win_rate"] < table.at[("a", "held-out (pooled)"), "win_rate"]
    assert table.at[("a", "seen (pooled)"), "above_mean"] == pytest.approx(0.2)  # 0.4 against the mean 0.2
    assert table.at[("a", "held-out (pooled)"), "above_mean"] == pytest.approx(0.1)  # 0.8 against 0.7


def _pairs(arms: list[str], beaten: set[tuple[str, str]]) -> pd.DataFrame:
    """A head-to-head table over every pair of ``arms``: the pairs in ``beaten`` detected, the rest not."""
    pairs = [(a, b) for k, a in enumerate(arms) for b in arms[k + 1 :]]
    return pd.DataFrame(
        {"arm_a": a, "arm_b": b, "games": 72, "seed_pairs": 9, "win_rate_a": 0.9 if (a, b) in beaten else 0.5}
        | {"ci_low": 0.8 if (a, b) in beaten else 0.2, "ci_high": 1.0 if (a, b) in beaten else 0.8}
        | {"p_value": 0.001 if (a, b) in beaten else 0.1 + k / 100, "p_holm": 0.01 if (a, b) in beaten else 1.0}
        | {"detectable": 0.3, "df": 2, "p_improvement": 0.9}
        | {"verdict": f"{a} beats {b}" if (a, b) in beaten else seeds.NO_DIFFERENCE}
        for k, (a, b) in enumerate(pairs)
    )


@pytest.mark.parametrize("n_arms", [3, 8])
def test_the_summary_names_every_detected_pair_and_collapses_many_undetected_ones(n_arms):
    arms = [f"arm{k}" for k in range(n_arms)]
    h2h = _pairs(arms, beaten={("arm0", "arm2")})
    summary = pd.DataFrame({"arm": arms, "mean": 0.0, "ci_low": -1.0, "ci_high": 1.0})
    anchors = pd.DataFrame(columns=["arm", "anchor", "strategies"])
    lines = _summary(summary, h2h, anchors, "bt", "landed")
    pair_lines = [line for line in lines if " vs " in line.split(":")[0]]
    undetected = len(h2h) - 1
    assert any(line.startswith("arm0 vs arm2: arm0 beats arm2") for line in pair_lines)
    if undetected <= PAIR_LINES:  # 3 arms: each of the 3 pairs on its own line
        assert len(pair_lines) == len(h2h)
    else:  # 8 arms, 28 pairs: the detected one, then one line for the 27 others naming the closest
        assert len(pair_lines) == 1
        (rest,) = [line for line in lines if line.startswith(f"{undetected} of the {len(h2h)} pairs")]
        assert "the closest, arm0 vs arm1 (" in rest  # the lowest p among the undetected
