import pytest

from selfplay.cli import main


def test_help_and_version(capsys):
    assert main(["--help"]) == 0
    assert "play" in capsys.readouterr().out
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("selfplay ")


def test_play_writes_gif_and_prints_returns(tmp_path, capsys):
    out = tmp_path / "match.gif"
    assert main(["play", "--env", "lander", "--players", "heuristic", "random", "--episodes", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "red return" in text and "blue return" in text
    from PIL import Image

    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.n_frames > 100
    assert [p.name for p in tmp_path.iterdir()] == ["match.gif"]  # no temp file left behind


@pytest.mark.parametrize(
    "argv, message",
    [
        (["play", "--env", "pong"], "unknown env 'pong'; valid: lander, racing"),
        (["play", "--players", "heuristic", "bot"], "unknown player 'bot'"),
        (["play", "--players", "heuristic"], "needs 2 players"),
        (["play", "--episodes", "-1"], "--episodes must be positive"),
    ],
)
def test_bad_input_one_line_error_exit_2(argv, message, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_unknown_subcommand_exit_2(capsys):
    assert main(["fly"]) == 2


def test_run_globs_skip_what_is_not_a_run(lander_runs, tmp_path):
    import shutil

    from selfplay.cli import _expand_runs
    from selfplay.errors import UsageError

    for name in ("sct", "fot"):
        shutil.copytree(lander_runs / name, tmp_path / name)
    (tmp_path / "report").mkdir()  # a report folder, a tournament folder and a stray file beside the runs
    (tmp_path / "tournament_lander").mkdir()
    (tmp_path / "notes.txt").write_text("x")
    assert _expand_runs([str(tmp_path / "*")]) == [str(tmp_path / "fot"), str(tmp_path / "sct")]
    assert _expand_runs([str(tmp_path / "s*") + ":blue"]) == [str(tmp_path / "sct") + ":blue"]
    assert _expand_runs([str(tmp_path / "report")]) == [str(tmp_path / "report")]  # named explicitly: checked later
    with pytest.raises(UsageError, match="no runs match"):
        _expand_runs([str(tmp_path / "report*")])
