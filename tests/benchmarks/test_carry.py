"""benchmarks/carry.py: a benchmark's runs carried through the repository resume where they stopped."""

import shutil
import sys
from pathlib import Path

import pytest
import torch
from stable_baselines3 import PPO

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import carry  # noqa: E402
import competence  # noqa: E402

from selfplay.run import RunRecord, checkpoint_steps  # noqa: E402

SETTINGS = {
    "paradigm": "sct",
    "timesteps": 64,
    "checkpoints": [0, 32, 64],
    "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "net_arch": [16]},
}


def _params(run: Path, step: int, policy: str = "red_descender") -> list[torch.Tensor]:
    return [p.detach().clone() for p in PPO.load(run / "checkpoints" / str(step) / f"{policy}.zip").policy.parameters()]


def test_a_carried_run_resumes_to_the_same_end_as_one_never_stopped(tmp_path):
    out, carried = tmp_path / "out", tmp_path / "carried"
    run = competence.trained(out / "sct_s0", SETTINGS, until=32)
    assert checkpoint_steps(run) == [0, 32] and RunRecord.load(run).status == "running"
    (out / "judged").mkdir()
    (out / "judged" / "sct_s0@0+red-vs-heuristic-20.json").write_text("{}")
    assert carry.save(out, carried) == ["sct_s0: checkpoint 32"]
    assert not (carried / "judged").exists() and (carried / carry.TABLE).read_text().count("\n") == 1  # one table
    assert checkpoint_steps(carried / "sct_s0") == [32] and RunRecord.load(carried / "sct_s0").checkpoints == [32]
    assert list((carried / "sct_s0" / "checkpoints" / "32").glob("*.rollout.npz"))  # an unfinished run's rollouts

    shutil.rmtree(out)  # a fresh clone: runs/ is gone
    assert len(carry.restore(carried, out)) == 1
    assert competence.judged_steps(out / "sct_s0", "red", 20) == [0, 32]  # the judgement stands for the lost step
    competence.trained(out / "sct_s0", SETTINGS)
    assert checkpoint_steps(out / "sct_s0") == [32, 64] and RunRecord.load(out / "sct_s0").status == "finished"

    whole = competence.trained(tmp_path / "never_stopped" / "sct_s0", SETTINGS)
    for mine, theirs in zip(_params(out / "sct_s0", 64), _params(whole, 64), strict=True):
        assert torch.equal(mine, theirs)

    # a finished run travels as its run.json (its judgements stand for its checkpoints); restore replaces nothing
    assert carry.save(whole.parent, carried) == ["sct_s0: run.json only (finished; its judgements carried)"]
    assert checkpoint_steps(carried / "sct_s0") == [] and RunRecord.load(carried / "sct_s0").checkpoints == []
    before = (out / "sct_s0" / "run.json").read_text()
    assert carry.restore(carried, out) == [] and (out / "sct_s0" / "run.json").read_text() == before
    assert carry.restore(tmp_path / "nothing", out) == []


@pytest.fixture(autouse=True)
def _one_worker(monkeypatch):
    """The updates in the test's own process (worker processes have tests of their own)."""
    real = competence.train
    monkeypatch.setattr(competence, "train", lambda *a, **k: real(*a, **k | {"workers": 1, "progress": False}))


def test_runs_in_subfolders_travel_with_their_judgements(tmp_path):
    """A study's ``selfplay exploit`` folders (``exploit/ARM_sSEED/``: learner runs, judgements, the record) are
    carried like its own runs: on a fresh clone the exploit is found finished, with the same record and curves."""
    from selfplay.commands.cli import main
    from tests import matrix_game
    from tests.selfplay.commands.test_exploit import LEARN

    out, carried = tmp_path / "out", tmp_path / "carried"
    folder = out / "exploit" / "league_s0"
    argv = ["exploit", "rock", "--env", "rps", "--timesteps", "512", "--seeds", "2", "--games", "20", *LEARN]
    argv += ["--out", str(folder), "--no-progress"]
    for _ in matrix_game.registered():
        assert main(argv) == 0
        record, curves = (folder / "exploit.json").read_text(), (folder / "curves.csv").read_text()
        assert len(checkpoint_steps(folder / "learner_s0")) > 1
        assert carry.save(out, carried) == [
            f"exploit/league_s0/learner_s{k}: run.json only (finished; its judgements carried)" for k in range(2)
        ]
        shutil.rmtree(out)  # a fresh clone
        assert len(carry.restore(carried, out)) == 2
        assert checkpoint_steps(folder / "learner_s0") == [] and (folder / "judged").is_dir()
        assert main(argv) == 0
        assert (folder / "exploit.json").read_text() == record
        assert (folder / "curves.csv").read_text() == curves  # the lost checkpoints' points from their judgements


def test_a_finished_run_others_start_from_keeps_its_newest_checkpoint(tmp_path):
    out, carried = tmp_path / "out", tmp_path / "carried"
    base = competence.trained(out / "clone_s0", SETTINGS)
    competence.trained(out / "sct_s0", SETTINGS | {"init": str(base)})
    assert carry.save(out, carried) == [
        "clone_s0: checkpoint 64 (finished, a start of other runs)",
        "sct_s0: run.json only (finished; its judgements carried)",
    ]
    assert checkpoint_steps(carried / "clone_s0") == [64] and not list(carried.rglob("*.npz"))


def test_a_folder_carried_before_the_table_restores_under_windows_names(tmp_path):
    carried, out = tmp_path / "carried", tmp_path / "out"
    (carried / "judged").mkdir(parents=True)
    (carried / "judged" / "sct_s0@0:red-vs-heuristic-20.json").write_text('{"score": 0.5}')
    carry.restore(carried, out)
    assert [p.name for p in (out / "judged").iterdir()] == ["sct_s0@0+red-vs-heuristic-20.json"]
