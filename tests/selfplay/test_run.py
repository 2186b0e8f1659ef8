import json

import pytest

from selfplay.errors import UsageError
from selfplay.run import CheckpointState, PolicyRecord, RunRecord, checkpoint_dir, checkpoint_steps, write_checkpoint
from tests.conftest import run_json

OLD_POLICY = {  # a policy record of a run written before pixel policies: no policy_class, no frame_stack
    "seat": "red_descender",
    "role": "descender",
    "frozen": False,
    "algo": "ppo",
    "net_arch": [64, 64],
    "activation": "tanh",
    "observation_space": {"type": "Box", "shape": [32]},
    "action_space": {"type": "Discrete"},
}


def test_run_json_round_trips_through_the_record(lander_runs, tmp_path):
    record = RunRecord.load(lander_runs / "sct")
    assert record.status == "finished" and record.policies["red_descender"].role == "descender"
    record.save(tmp_path)
    assert run_json(tmp_path) == run_json(lander_runs / "sct")  # the file format is unchanged
    assert RunRecord.load(tmp_path) == record


def test_records_of_older_runs_load_with_the_config_defaults(tmp_path):
    record = PolicyRecord.from_dict(OLD_POLICY)
    assert record.policy_class == "MlpPolicy" and record.frame_stack == 1 and record.lstm_hidden_size is None
    assert "lstm_hidden_size" not in record.to_dict()


@pytest.mark.parametrize("text", ["{", '{"format": 1}', '{"format": 1, "policies": {"p": {"seat": 1}}}', "[]"])
def test_a_damaged_run_json_is_a_one_line_error(tmp_path, text):
    (tmp_path / "run.json").write_text(text)
    with pytest.raises(UsageError) as e:
        RunRecord.load(tmp_path)
    assert "\n" not in str(e.value)
    json.dumps(str(e.value))


def test_state_json_round_trips_through_the_checkpoint_state(lander_runs, tmp_path):
    """Every checkpoint's state.json reads as a CheckpointState that writes the same file back."""
    run = lander_runs / "sct"
    step = checkpoint_steps(run)[-1]
    state = CheckpointState.load(checkpoint_dir(run, step))
    assert state.progress.env_steps == step and set(state.reward_scalers) == set(state.learners)
    write_checkpoint(tmp_path, step, {}, state)
    assert json.loads((checkpoint_dir(tmp_path, step) / "state.json").read_text()) == json.loads(
        (checkpoint_dir(run, step) / "state.json").read_text()
    )
    assert CheckpointState.load(checkpoint_dir(tmp_path, step)) == state


@pytest.mark.parametrize("text", ["[]", '{"phase": 1}', '{"env_steps": 5, "mystery": 1}', "{not json"])
def test_a_state_json_without_engine_state_is_a_damaged_checkpoint(tmp_path, text):
    (tmp_path / "state.json").write_text(text)
    with pytest.raises(ValueError):
        CheckpointState.load(tmp_path)
