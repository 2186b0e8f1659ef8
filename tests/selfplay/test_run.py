import json

import pytest

from selfplay.errors import UsageError
from selfplay.run import PolicyRecord, RunRecord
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
