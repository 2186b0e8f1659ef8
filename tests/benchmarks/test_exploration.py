"""benchmarks/exploration.py: the study file it reads."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import exploration  # noqa: E402

from selfplay.commands.experiment import load_experiment  # noqa: E402


def test_the_study_file_compares_the_ratio_arms_at_one_budget_from_the_clone():
    study = load_experiment(exploration.STUDY)
    arms = {spec.arm: spec for spec in study.runs() if spec.seed == 0}
    assert {a for pair in exploration.RATIOS.values() for a in pair} <= set(arms)
    compared = [spec for spec in arms.values() if spec.arm not in exploration.BASE_ARMS]
    assert {spec.cfg.timesteps for spec in compared} == {300_000}
    assert all(spec.after == arms["clone"].out for spec in compared)
    assert len(compared[0].cfg.checkpoint_steps()) == 11  # every 10% of the budget
