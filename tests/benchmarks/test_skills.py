"""benchmarks/skills.py: the study file it reads, the clone it adopts, its RATIO lines and the discriminators'
accuracy."""

import sys
from pathlib import Path

import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import skills  # noqa: E402

from selfplay.commands.cli import main  # noqa: E402
from selfplay.commands.experiment import load_experiment  # noqa: E402
from tests.conftest import TINY  # noqa: E402


def test_the_study_file_differs_between_arms_only_in_the_skill_machinery_and_shares_the_exploration_clone():
    study = load_experiment(skills.STUDY)
    exploration = {s.name: s for s in load_experiment(skills.EXPLORATION).runs()}
    for seed in study.seeds:
        arms = {spec.arm: spec for spec in study.runs() if spec.seed == seed}
        assert set(arms) == {"clone", "ppo", "hsl", "hsl_random_skill"}
        assert arms["clone"].cfg == exploration[arms["clone"].name].cfg  # the clone that adopt_clone copies
        compared = [spec for spec in arms.values() if spec.arm not in skills.BASE_ARMS]
        assert {spec.cfg.timesteps for spec in compared} == {150_000}
        assert all(spec.after == arms["clone"].out for spec in compared)
        hsl, ablation = arms["hsl"].cfg.ppo, arms["hsl_random_skill"].cfg.ppo
        assert (hsl.policy, hsl.skills, hsl.skill_period, hsl.random_skill) == ("SkillPolicy", 4, 8, False)
        assert ablation == type(hsl)(**{**hsl.__dict__, "random_skill": True})
        assert arms["ppo"].cfg.ppo == type(hsl)()


def test_ratios_divide_overall_scores_seed_by_seed_once_both_arms_finished_every_seed():
    finals = pd.DataFrame(
        [
            {"arm": "hsl", "seed": 0, "overall": 0.6},
            {"arm": "hsl", "seed": 1, "overall": 0.4},
            {"arm": "ppo", "seed": 0, "overall": 0.3},
            {"arm": "ppo", "seed": 1, "overall": 0.5},
            {"arm": "hsl_random_skill", "seed": 1, "overall": 0.2},  # seed 0 unfinished: no line yet
        ]
    )
    assert skills.ratio_lines(finals, [0, 1]) == {"hsl_vs_ppo": pytest.approx([2.0, 0.8])}


def test_the_discriminators_accuracy_is_measured_per_policy_and_cached(tmp_path, monkeypatch):
    monkeypatch.setattr(skills, "IDENTIFY_GAMES", 1)
    out = tmp_path / "hsl"
    sets = ["--set", "ppo.policy=SkillPolicy", "--set", "env_options.max_cycles=30"]
    assert main(["train", "--paradigm", "sct", "--timesteps", "64", "--out", str(out), *sets, *TINY]) == 0
    found = skills.identified(out, 64)
    assert set(found) == {"red_descender", "red_attacker", "blue_descender", "blue_attacker"}
    assert all(f["steps"] == 60 for f in found.values())  # one held-out seed in both colours, 30 steps a game
    assert all(f["chance"] in (1, 1 / 2, 1 / 3, 1 / 4) for f in found.values())  # 1/K, K the skills in force
    assert skills.identified(out, 64) == found  # read back from OUT/judged
    assert (tmp_path / "judged" / "identified-hsl@64.json").is_file()
