"""benchmarks/studies.py: the area under a score curve and the curves' figure; a score's interval over seeds."""

import sys
from pathlib import Path

import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import studies  # noqa: E402
from competence import interval  # noqa: E402


def scores(arm: str, seed: int, curve: dict[float, float]) -> list[dict]:
    return [
        {"arm": arm, "seed": seed, "side": side, "step": int(f * 100), "fraction": f, "score": s + d}
        for f, s in curve.items()
        for side, d in (("red", 0.1), ("blue", -0.1))  # the team mean is the curve
    ]


def test_the_area_is_the_mean_height_of_the_team_curve_up_to_where_every_run_reached():
    frame = pd.DataFrame(
        scores("flat", 0, {0.0: 0.4, 0.5: 0.4, 1.0: 0.4})
        + scores("rising", 0, {0.0: 0.2, 0.5: 0.4, 1.0: 0.6})
        + scores("short", 0, {0.0: 0.3})  # has not reached half the budget: left out
    )
    areas = studies.areas(frame, upto=0.5).set_index("arm")["auc"]
    assert areas.to_dict() == pytest.approx({"flat": 0.4, "rising": 0.3})
    assert studies.areas(frame, upto=1.0).set_index("arm")["auc"].to_dict() == pytest.approx(
        {"flat": 0.4, "rising": 0.4}
    )


def test_the_figure_draws_every_arm_it_is_given_scores_for(tmp_path):
    frame = pd.DataFrame(
        scores("baseline", 0, {0.0: 0.4, 0.5: 0.5})
        + scores("baseline", 1, {0.0: 0.3, 0.5: 0.6})
        + scores("entropy", 0, {0.0: 0.4, 0.5: 0.2})
    )
    path = studies.draw_curves(frame, ["baseline", "entropy", "ucb"], 300_000, tmp_path / "curves.png", "a study")
    assert path.stat().st_size > 0


def test_a_scores_interval_stays_inside_zero_to_one():
    assert interval([0.13, 0.27, 0.15]) == "0.18 [0.00, 0.37] over 3 seeds"  # t's lower bound is -0.01
    assert interval([0.5, 0.6]).endswith("over 2 seeds") and interval([0.4]) == "0.40 (one seed)"


def test_a_ratio_line_gives_each_seed_and_never_a_negative_bound():
    line = studies.ratio_line("league_vs_selfplay_exploitability", [0.63, 1.32, 0.75], "; 3 seeds")
    assert line == "RATIO league_vs_selfplay_exploitability=0.90 [0.00, 1.82] (0.63, 1.32, 0.75; 3 seeds)"
    assert studies.ratio_line("x", [1.0, 1.2, 1.1]) == "RATIO x=1.10 [0.85, 1.35] (1.00, 1.20, 1.10)"
