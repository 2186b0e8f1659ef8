"""Training configs: named sets of defaults keep a study's settings when newer defaults land."""

import pytest

from selfplay import config
from selfplay.commands.cli import main
from selfplay.config import DEFAULT_SETS, FIRST_DEFAULTS, LATEST_DEFAULTS, TrainConfig
from selfplay.errors import UsageError
from selfplay.run import RunRecord


@pytest.fixture
def two_sets(monkeypatch):
    """An older set that differs from today's in its copies and rollout, as a set does once newer defaults land."""
    sets = {"old": {"n_envs": 2, "ppo": {"n_steps": 64, "batch_size": 32}}, **DEFAULT_SETS}
    monkeypatch.setattr(config, "DEFAULT_SETS", sets)
    return sets


def test_a_config_names_the_newest_set_unless_it_names_one():
    assert TrainConfig().defaults == LATEST_DEFAULTS == list(DEFAULT_SETS)[-1]
    assert DEFAULT_SETS[LATEST_DEFAULTS] == {}  # the dataclasses' own defaults are the newest set's
    assert TrainConfig.from_dict({}).to_dict()["defaults"] == LATEST_DEFAULTS  # run.json records it


def test_an_older_set_gives_the_settings_a_config_leaves_unset(two_sets):
    cfg = TrainConfig.from_dict({"defaults": "old", "ppo": {"batch_size": 16}})
    assert (cfg.n_envs, cfg.ppo.n_steps, cfg.ppo.batch_size) == (2, 64, 16)  # what the config gives wins
    assert cfg.ppo.gamma == TrainConfig().ppo.gamma  # what the set does not name is the dataclasses'
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_an_unknown_set_is_refused_in_one_line():
    with pytest.raises(UsageError, match="defaults: unknown set 'nope'; valid: "):
        TrainConfig.from_dict({"defaults": "nope"})


def test_a_run_recorded_before_sets_existed_was_trained_on_the_first(tmp_path, tiny):
    assert main(["train", "--timesteps", "32", "--out", str(tmp_path / "run"), "--no-progress", *tiny]) == 0
    info = RunRecord.load(tmp_path / "run")
    del info.config["defaults"]
    assert info.train_config().defaults == FIRST_DEFAULTS


def test_an_experiment_refuses_arms_of_two_sets(two_sets, tmp_path, capsys):
    path = tmp_path / "mixed.toml"
    out = tmp_path / "exp"
    path.write_text(
        f'seeds = [0]\nout = "{out}"\n[arms.a]\nparadigm = "sct"\ndefaults = "old"\n[arms.b]\nparadigm = "fot"\n'
    )
    assert main(["experiment", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"arms.b.defaults: '{LATEST_DEFAULTS}', where arms.a takes 'old'" in err and len(err.splitlines()) == 1
    assert not out.exists()
