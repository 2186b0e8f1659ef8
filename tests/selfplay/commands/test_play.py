import re

import numpy as np
import pytest

from selfplay.commands.cli import main
from tests.conftest import TINY


def _returns(text: str) -> list[str]:
    return re.findall(r"│ 0\s+│ \d+\s+│\s+(\S+) │\s+(\S+) │", text)


def test_play_a_checkpoint_against_a_scripted_player_to_mp4(lander_runs, tmp_path, capsys):
    out = tmp_path / "replay.mp4"
    ref = f"{lander_runs / 'sct'}@64:blue"
    assert main(["play", "--players", ref, "heuristic", "--out", str(out)]) == 0
    first = capsys.readouterr().out
    assert "wrote" in first and out.stat().st_size > 1000

    import imageio.v2 as imageio

    with imageio.get_reader(out, format="FFMPEG") as reader:
        n = sum(1 for _ in reader)
    assert n > 100
    assert [p.name for p in tmp_path.iterdir()] == ["replay.mp4"]
    # deterministic policies and a seeded game: the same returns again
    assert main(["play", "--players", ref, "heuristic", "--no-gif"]) == 0
    assert _returns(capsys.readouterr().out) == _returns(first)


def test_checkpoint_defaults_to_the_last_step_and_the_learning_side(lander_runs, tmp_path, capsys):
    assert main(["play", "--players", "heuristic", str(lander_runs / "fot"), "--out", str(tmp_path / "a.gif")]) == 0
    assert (tmp_path / "a.gif").exists()


@pytest.mark.parametrize(
    "player, message",
    [
        ("{runs}/sct:green", "has no player 'green'"),
        ("{runs}/sct@7", "has no checkpoint at step 7"),
        ("{runs}/missing", "is not a selfplay run"),
        ("{racing}", "is a racing checkpoint; this game is lander"),
    ],
)
def test_bad_checkpoint_players(lander_runs, tmp_path, capsys, player, message):
    racing = tmp_path / "racing"
    if "{racing}" in player:
        assert (
            main(["train", "--env", "racing", "--paradigm", "sct", "--timesteps", "64", "--out", str(racing), *TINY])
            == 0
        )
        capsys.readouterr()
    name = player.format(runs=lander_runs, racing=racing)
    assert main(["play", "--players", name, "heuristic", "--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.gif").exists()


def test_replay_format_is_checked(capsys, tmp_path):
    assert main(["play", "--out", str(tmp_path / "x.avi")]) == 2
    assert "--out must end in .gif or .mp4" in capsys.readouterr().err


@pytest.fixture(scope="module")
def pixel_run(tmp_path_factory):
    """A tiny racing run with frame-stacked CNN policies on pixel observations."""
    run = tmp_path_factory.mktemp("pixels") / "cnn"
    assert (
        main(
            [
                "train",
                "--env",
                "racing",
                "--timesteps",
                "64",
                "--out",
                str(run),
                "--set",
                "env_options.obs_type=pixels",
                "--set",
                "ppo.policy=CnnPolicy",
                "--set",
                "ppo.frame_stack=2",
                *TINY,
            ]
        )
        == 0
    )
    return run


def test_pixel_checkpoints_replay_with_their_frame_stacks(pixel_run, capsys):
    assert main(["play", "--env", "racing", "--players", f"{pixel_run}:car_0", f"{pixel_run}:car_1", "--no-gif"]) == 0
    assert "car_0 return" in capsys.readouterr().out


def test_scripted_player_that_cannot_read_pixels_is_a_one_line_error(pixel_run, capsys):
    assert main(["play", "--env", "racing", "--players", f"{pixel_run}:car_0", "heuristic", "--no-gif"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot play this game" in err and "\n" not in err


def test_a_skill_seat_is_captioned_with_its_skill_in_the_timelines_colour():
    from selfplay.commands.play import CAPTION_PX, SKILL_COLOURS, captioned

    frame = np.zeros((40, 300, 3), dtype=np.uint8)
    assert captioned(frame, {}) is frame
    shown = captioned(frame, {"red_descender": 2, "red_attacker": 0})
    assert shown.shape == (40 + CAPTION_PX, 300, 3) and not shown[:40].any()  # the render itself untouched
    assert tuple(shown[40 + 7, 8]) == SKILL_COLOURS[2]  # the first seat's swatch
    band = {tuple(px) for px in shown[40:].reshape(-1, 3)}
    assert SKILL_COLOURS[0] in band
