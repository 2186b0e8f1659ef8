"""tournament.json as a typed record, and a tournament folder read back whole or refused in one line."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from selfplay.errors import UsageError
from tournaments.folder import Tournament, TournamentRecord
from tournaments.score_matrix import plot_score_matrix


def _record(**changes) -> TournamentRecord:
    values = dict(
        id="t1",
        env="lander",
        env_id="multilander_v0",
        runs=["runs/a"],
        checkpoints="last",
        anchors=["heuristic"],
        cars=2,
        seeds=4,
        anchor_seeds=0,
        base_seed=0,
        stochastic=False,
        rounds=200,
        k=32.0,
        initial=0.0,
        anchor=None,
        bootstrap=200,
        games=16,
        warnings=["w"],
    )
    return TournamentRecord(**(values | changes))


def _tournament(folder: Path) -> Tournament:
    ids = ["a@0:red", "heuristic"]
    ratings = pd.DataFrame({"player": ids, "run": [str(folder / "a"), ""], "bt": [10.0, -10.0], "elo": [1.0, -1.0]})
    cross = pd.DataFrame([[np.nan, 0.25], [0.75, np.nan]], index=ids, columns=ids)
    matches = pd.DataFrame({"game": ["g0", "g1"], "steps": [100, 120]})
    return Tournament(folder, matches, ratings, cross, ["w"])


def test_a_record_round_trips_and_a_tournament_reads_back_what_it_wrote(tmp_path):
    record = _record(anchor=("random", 0.0))
    tournament = _tournament(tmp_path)
    tournament.save("lander", record)
    back = Tournament.load(tmp_path, [tmp_path / "a"])
    assert back.record == TournamentRecord(**(vars(record) | {"anchor": ["random", 0.0]}))  # JSON keeps lists
    assert back.warnings == ["w"] and back.played == 0
    pd.testing.assert_frame_equal(back.ratings.fillna(""), tournament.ratings.fillna(""), check_dtype=False)
    pd.testing.assert_frame_equal(back.crossplay, tournament.crossplay)
    assert (tmp_path / "crossplay.png").read_bytes().startswith(b"\x89PNG")


def test_a_folder_missing_a_file_or_holding_a_broken_record_or_other_runs_is_refused(tmp_path):
    with pytest.raises(UsageError, match="not a tournament folder"):
        Tournament.load(tmp_path)
    _tournament(tmp_path).save("lander", _record())
    with pytest.raises(UsageError, match="did not rate"):
        Tournament.load(tmp_path, [tmp_path / "b"])
    (tmp_path / "tournament.json").write_text("{not json")
    with pytest.raises(UsageError, match="is not a tournament record"):
        Tournament.load(tmp_path)
    (tmp_path / "tournament.json").write_text('{"id": "t1"}')
    with pytest.raises(UsageError, match="is not a tournament record"):
        TournamentRecord.load(tmp_path)


def test_the_score_matrix_writes_a_png_with_cells_never_played_left_blank(tmp_path):
    m = pd.DataFrame([[np.nan, 1.0, 0.5], [0.0, np.nan, np.nan], [0.5, np.nan, np.nan]], index=list("abc"))
    m.columns = list("abc")
    path = plot_score_matrix(m, tmp_path / "m.png", "title", xlabel="opponent")
    assert path.read_bytes().startswith(b"\x89PNG") and not list(tmp_path.glob("*.tmp*"))
