"""The match table's record: every row it writes reads back as the same record and the same line."""

import json

import pytest

from tournaments.store import MatchRecord, MatchTable

LANDER_ROW = {
    "game": "g1",
    "seed": 3,
    "leg": 1,
    "steps": 212,
    "seconds": 0.5,
    "players": ["sct@64:red", "heuristic"],
    "places": [2, 1],
    "goals": [False, True],
    "player_a": "sct@64:red",
    "run_a": "runs/sct",
    "paradigm_a": "sct",
    "step_a": 64,
    "side_a": "blue",
    "player_b": "heuristic",
    "run_b": "",
    "paradigm_b": "scripted",
    "step_b": -1,
    "side_b": "red",
    "return_a": -12.5,
    "return_b": 12.5,
    "score_a": 0.0,
    "tournament": "t1",
}
RACE_ROW = {
    "game": "g2",
    "seed": 0,
    "leg": 2,
    "steps": 900,
    "seconds": 1.25,
    "players": ["a@0:car", "b@0:car", "heuristic"],
    "places": [3, 1, 2],
    "finish": [-1, 700, 880],
    "progress": [0.4, 1.0, 1.0],
    "grid": [2, 0, 1],
    "goals": [False, True, True],
    "returns": [10.0, 300.0, 250.0],
    "paradigms": ["sct", "sct", "scripted"],
}


@pytest.mark.parametrize("row", [LANDER_ROW, RACE_ROW], ids=["lander", "race"])
def test_a_row_reads_back_as_a_record_that_writes_the_same_row(row):
    record = MatchRecord.from_json(row)
    assert record.to_json() == row and list(record.to_json()) == list(row)  # same columns, same order
    assert record.places == row["places"] and record.returns == row.get("returns", [-12.5, 12.5])


def test_the_record_knows_the_pair_score_and_reads_rows_from_before_places():
    old = {k: v for k, v in LANDER_ROW.items() if k != "places"}
    record = MatchRecord.from_json(old)
    assert record.places == [2, 1] and record.score_a == 0.0 and record.sides == ["blue", "red"]


def test_the_table_appends_records_and_a_torn_last_line_is_dropped(tmp_path):
    path = tmp_path / "matches.jsonl"
    table = MatchTable(path)
    table.append(MatchRecord.from_json(LANDER_ROW))
    with open(path, "a") as f:
        f.write(json.dumps(RACE_ROW)[:40])  # killed mid-write
    again = MatchTable(path)
    assert again.keys() == {"g1"} and again.rows[0] == table.rows[0]
    assert path.read_text().endswith("\n")
    assert again.frame().loc[0, "score_a"] == 0.0
