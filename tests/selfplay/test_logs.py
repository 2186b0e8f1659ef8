"""Training logs are not state: a damaged progress.csv never stops a resume; its damaged lines are set aside."""

import pandas as pd

from selfplay.commands.cli import main
from selfplay.logs import ENV_STEPS_KEY, truncate_progress
from tests.conftest import killed_after


def test_damaged_lines_are_set_aside_and_the_rest_truncated(tmp_path, capsys):
    path = tmp_path / "progress.csv"
    path.write_text(f"{ENV_STEPS_KEY},loss\n32,0.5\n64,0.4\n64,0.3,9,9\n9x,0.2\n96,0.1\n")  # a wide row, a torn step
    truncate_progress(path, 64)
    assert pd.read_csv(path)[ENV_STEPS_KEY].tolist() == [32, 64]
    assert (tmp_path / "progress.csv.damaged").read_text().splitlines() == ["64,0.3,9,9", "9x,0.2"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 damaged log lines set aside" in err[0]


def test_a_run_whose_log_was_torn_resumes(tmp_path, tiny, capsys):
    out = tmp_path / "run"
    assert main(["train", "--timesteps", "128", "--checkpoint-every", "32", "--out", str(out), *tiny]) == 0
    killed_after(out, 64)
    log = out / "logs" / "red_descender" / "progress.csv"
    with open(log, "a") as f:
        f.write("64" + ",0" * 100 + "\n")  # two writers' rows run together: wider than the header
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert "damaged log lines set aside" in capsys.readouterr().err
    steps = pd.read_csv(log)[ENV_STEPS_KEY]
    assert steps.is_monotonic_increasing and steps.max() == 128
