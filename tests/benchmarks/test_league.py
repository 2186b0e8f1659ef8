"""benchmarks/league.py: the study file it reads, and its RATIO lines."""

import sys
from pathlib import Path

import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import league  # noqa: E402

from selfplay.commands.experiment import load_experiment  # noqa: E402


def test_the_study_file_gives_every_arm_the_same_budget_from_the_seeds_clone():
    study = load_experiment(league.STUDY)
    for seed in study.seeds:
        arms = {spec.arm: spec for spec in study.runs() if spec.seed == seed}
        compared = [spec for spec in arms.values() if spec.arm not in league.BASE_ARMS]
        assert {spec.arm for spec in compared} == {"league", *league.RATIOS.values()}
        assert {spec.cfg.timesteps for spec in compared} == {200_000}
        assert all(spec.after == arms["clone"].out for spec in compared)
        assert all(league.clone_of(study, spec) == arms["clone"].out for spec in compared)


def test_ratios_divide_each_arms_best_responder_score_by_the_leagues_seed_by_seed():
    table = pd.DataFrame(
        [
            {"arm": "league", "seed": 0, "responder": 0.5},
            {"arm": "league", "seed": 1, "responder": 0.25},
            {"arm": "selfplay", "seed": 0, "responder": 0.75},
            {"arm": "selfplay", "seed": 1, "responder": 0.5},
            {"arm": "sct", "seed": 1, "responder": 0.25},  # seed 0 not exploited yet: left out
        ]
    )
    lines = league.ratio_lines(table)
    assert lines["league_vs_selfplay_exploitability"] == pytest.approx([1.5, 2.0])
    assert lines["league_vs_sct_exploitability"] == pytest.approx([1.0])
    assert league.ratio_lines(table[table["arm"] != "league"]) == {}
