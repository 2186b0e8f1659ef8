import argparse
import os
import subprocess
import sys

import numpy as np
import pytest

from selfplay.commands.cli import main


def test_help_and_version(capsys):
    assert main(["--help"]) == 0
    assert "play" in capsys.readouterr().out
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("selfplay ")


def test_play_writes_gif_and_prints_returns(tmp_path, capsys):
    out = tmp_path / "match.gif"
    assert (
        main(["play", "--env", "lander", "--players", "heuristic", "random", "--episodes", "2", "--out", str(out)]) == 0
    )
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


def test_run_globs_skip_what_is_not_a_run(lander_runs, tmp_path, capsys):
    import shutil

    from selfplay.commands.cli import _expand_runs
    from selfplay.errors import UsageError

    for name in ("sct", "fot"):
        shutil.copytree(lander_runs / name, tmp_path / name)
    (tmp_path / "report").mkdir()  # a report folder, a tournament folder and a stray file beside the runs
    (tmp_path / "tournament_lander").mkdir()
    (tmp_path / "notes.txt").write_text("x")
    assert _expand_runs([str(tmp_path / "*")], "tournament") == [str(tmp_path / "fot"), str(tmp_path / "sct")]
    assert _expand_runs([str(tmp_path / "s*") + ":blue"], "report") == [str(tmp_path / "sct") + ":blue"]
    assert capsys.readouterr().err == ""
    with pytest.raises(UsageError, match="no runs match"):
        _expand_runs([str(tmp_path / "report*")], "tournament")
    with pytest.raises(UsageError, match="report is not a selfplay run"):
        _expand_runs([str(tmp_path / "report")], "tournament")
    missing = str(tmp_path / "missing")  # a typo is not skipped: the command refuses it
    assert _expand_runs([missing, str(tmp_path / "sct")], "tournament") == [missing, str(tmp_path / "sct")]


def test_shell_expanded_glob_skips_folders_that_are_not_runs(lander_runs, tmp_path, capsys):
    """``selfplay tournament runs/*`` after the main job: the shell hands over runs/report too."""
    import shutil

    shutil.copytree(lander_runs / "sct", tmp_path / "sct")
    (tmp_path / "report").mkdir()
    (tmp_path / "notes.txt").write_text("x")
    argv = sorted(str(p) for p in tmp_path.iterdir())
    assert main(["tournament", *argv, "--seeds", "1", "--bootstrap", "20", "--out", str(tmp_path / "t")]) == 0
    out, err = capsys.readouterr()
    assert err.strip() == f"selfplay: skipping {tmp_path / 'notes.txt'}, {tmp_path / 'report'}: not a run (no run.json)"
    assert "tournament 2/2 games (100%)" in out  # no terminal: plain progress lines


def test_runs_of_two_envs_say_how_to_split_them(lander_runs, tmp_path, capsys):
    import json
    import shutil

    runs = tmp_path / "runs"
    shutil.copytree(lander_runs / "sct", runs / "lander_sct_s0")
    shutil.copytree(lander_runs / "fot", runs / "racing_single_s0")
    info = json.loads((runs / "racing_single_s0" / "run.json").read_text())
    (runs / "racing_single_s0" / "run.json").write_text(json.dumps(info | {"env": "racing"}))
    for command in ("tournament", "report"):
        assert (
            main(
                [
                    command,
                    str(runs / "lander_sct_s0"),
                    str(runs / "racing_single_s0"),
                    "--out",
                    str(tmp_path / "out"),
                    "--no-progress",
                ]
            )
            == 2
        )
        err = capsys.readouterr().err
        assert err == (
            f"selfplay: error: runs of lander and racing: run one {command} per env, "
            f"e.g. selfplay {command} {runs / 'lander_*'}\n"
        )
    assert not (tmp_path / "out").exists()


def test_importing_the_cli_imports_nothing_heavy():
    code = (
        "import sys, selfplay.commands.cli; print(sorted(m for m in ('torch', 'stable_baselines3', 'pandas', 'numpy', "
        "'rich', 'matplotlib', 'envs.registry', 'pymunk', 'tournaments') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"  # (envs.defaults, a constant, is all it reads of the games)


def test_help_answers_without_heavy_imports():
    """--help of every subcommand and a usage error, in a fresh interpreter: no torch."""
    code = (
        "import sys\nfrom selfplay.commands.cli import main\n"
        "codes = [main([*c, '--help']) for c in ([], ['play'], ['train'], ['tournament'], ['report'])]\n"
        "codes += [main(['train', '--timesteps', 'many']), main(['train', '--set', 'bogus=1'])]\n"
        "print(codes, 'torch' in sys.modules, 'pandas' in sys.modules, file=sys.stderr)"
    )
    err = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stderr
    assert err.strip().splitlines()[-1] == "[0, 0, 0, 0, 0, 2, 2] False False"


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def _helps() -> dict[str, str]:
    from selfplay.commands.cli import build_parser

    parser = build_parser()
    return {"": parser.format_help()} | {name: p.format_help() for name, p in _subcommands(parser).items()}


@pytest.mark.parametrize("command", ["", "play", "train", "tournament", "report", "experiment", "exploit"])
def test_every_help_exits_0(command, capsys):
    assert main([command, "--help"] if command else ["--help"]) == 0
    assert capsys.readouterr().out.startswith("usage: selfplay")


def test_every_option_has_help_and_papers_are_named():
    from selfplay.commands.cli import build_parser
    from selfplay.paradigms import ALL_PARADIGMS

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.help, (name, action.option_strings)
    helps = _helps()
    for paradigm in ALL_PARADIGMS:
        assert paradigm in " ".join(helps[""].split()) and paradigm in " ".join(helps["train"].split())
    titles = {
        "seed 002": "Emergent Autonomous Racing via Multi-Agent Proximal Policy Optimization",
        "seed 004": "From Static to Adaptive: A Performance and Representational Analysis of "
        "Competitive MARL Training Paradigms",
    }
    for name, text in helps.items():
        text = " ".join(text.split())
        for seed, title in titles.items():
            if seed in text:
                assert title in text, (name, seed)


def test_flags_of_config_fields_show_the_fields_docstring_and_default():
    """Help cannot drift from the config: a flag that sets a field shows its docstring and its default."""
    import dataclasses

    from selfplay.commands.cli import build_parser
    from selfplay.commands.exploit import ExploitConfig
    from selfplay.commands.reports.report import ReportConfig
    from selfplay.config import PPOConfig, TrainConfig, field_docs
    from tournaments.tournament import TournamentConfig

    subcommands = _subcommands(build_parser())
    configs = {
        "train": (TrainConfig, PPOConfig),
        "tournament": (TournamentConfig,),
        "report": (ReportConfig,),
        "exploit": (ExploitConfig,),
    }
    checked = set()
    for command, classes in configs.items():
        fields = {f.name: (cls, f) for cls in classes for f in dataclasses.fields(cls)}
        for action in subcommands[command]._actions:
            if action.dest not in fields or not action.option_strings:  # RUN: expanded by the command
                continue
            cls, field = fields[action.dest]
            text = " ".join(action.help.replace("%%", "%").split())
            assert text.startswith(field_docs(cls.__module__, cls.__name__)[field.name].split("\n\n")[0])
            if field.default is dataclasses.MISSING:  # report --out: the CLI's own default
                shown = action.default
            else:
                assert action.default is None, (command, action.dest)  # omitted: the config's default applies
                shown = field.default
            expected = shown not in (None, "", ()) and not isinstance(shown, bool)
            assert (f"Default: {shown}." in text) == expected, (command, action.dest, text)
            checked.add(f"{command} {action.option_strings[0]}")
    assert {"train --timesteps", "train --algo", "tournament --seed", "report --episodes", "exploit --games"} <= checked
    assert len(checked) == 12 + 15 + 6 + 5


def test_omitted_flags_keep_the_configs_defaults_and_given_ones_reach_it(tmp_path):
    from pathlib import Path

    from selfplay.commands.cli import _exploit_config, _report_config, _tournament_config, _train_config, build_parser
    from selfplay.commands.exploit import ExploitConfig
    from selfplay.commands.reports.report import ReportConfig
    from selfplay.config import TrainConfig
    from tournaments.tournament import TournamentConfig

    parse, run = build_parser().parse_args, str(tmp_path / "run")
    assert _train_config(parse(["train"])) == TrainConfig()
    assert _tournament_config(parse(["tournament", run])) == TournamentConfig(runs=(Path(run),))
    assert _report_config(parse(["report", run])) == ReportConfig(runs=(run,), out=Path("runs") / "report")
    cfg = _train_config(
        parse(["train", "--timesteps", "7", "--n-envs", "2", "--checkpoints", "2,6", "--algo", "ppo_klpen"])
    )
    assert (cfg.timesteps, cfg.n_envs, cfg.checkpoints, cfg.ppo.algo) == (7, 2, (2, 6), "ppo_klpen")
    cfg = _tournament_config(
        parse(
            [
                "tournament",
                run,
                "--seed",
                "3",
                "--stochastic",
                "--k",
                "16",
                "--anchors",
                "random,noop",
                "--anchor",
                "random=0",
            ]
        )
    )
    assert (cfg.base_seed, cfg.stochastic, cfg.k, cfg.anchors, cfg.anchor) == (
        3,
        True,
        16.0,
        ("random", "noop"),
        ("random", 0.0),
    )
    assert _report_config(parse(["report", run, "--episodes", "3", "--seed", "1"])).episodes == 3
    assert _exploit_config(parse(["exploit", "heuristic", "--out", run])) == ExploitConfig(target="heuristic")
    cfg = _exploit_config(parse(["exploit", run, "--out", run, "--games", "5", "--set", "ppo.n_steps=64"]))
    assert (cfg.target, cfg.games, cfg.seeds, cfg.sets) == (run, 5, 3, ("ppo.n_steps=64",))


def test_the_same_train_command_again_reuses_a_finished_run(tmp_path, tiny, capsys):
    out = tmp_path / "run"
    argv = ["train", "--timesteps", "64", "--out", str(out), *tiny]
    assert main(argv) == 0
    capsys.readouterr()
    before = (out / "run.json").read_text()
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert f"{out} already holds this run, finished at 64 env steps; reusing it" in text
    assert (out / "run.json").read_text() == before
    assert main(["train", "--timesteps", "96", "--out", str(out), *tiny]) == 2  # another config
    assert "already holds a run of another config; use --resume" in capsys.readouterr().err


def test_the_same_train_command_again_resumes_an_unfinished_run(tmp_path, tiny, capsys):
    import json
    import shutil

    out = tmp_path / "run"
    argv = ["train", "--timesteps", "64", "--out", str(out), *tiny]
    assert main(argv) == 0
    info = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps(info | {"status": "running", "checkpoints": info["checkpoints"][:-1]}))
    shutil.rmtree(out / "checkpoints" / "64")  # as if killed before its last checkpoint
    capsys.readouterr()
    assert main(argv) == 0
    assert f"{out} holds this run, unfinished; resuming it" in capsys.readouterr().err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "finished" and info["checkpoints"][-1] == 64


def test_training_summary_says_frozen_not_nan(lander_runs, capsys):
    from selfplay.summary import print_run_summary

    print_run_summary(lander_runs / "fot")
    rows = [line for line in capsys.readouterr().out.splitlines() if "blue_" in line]
    assert len(rows) == 2 and all("frozen" in r and "nan" not in r for r in rows)


def test_progress_without_a_terminal_prints_plain_lines(tmp_path, tiny, capsys):
    assert (
        main(
            ["train", "--timesteps", "320", "--out", str(tmp_path / "run"), *[a for a in tiny if a != "--no-progress"]]
        )
        == 0
    )
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("train ")]
    assert 3 <= len(lines) <= 11 and lines[-1].startswith("train 320/320 env steps (100%)")
    assert all("\x1b" not in line and "\r" not in line for line in lines)


def test_plain_lines_every_tenth_or_every_interval(capsys, monkeypatch):
    from selfplay import progress

    lines = progress.PlainLines("games", 1000, "games")
    for done in range(1, 1001):
        lines.update(done)
    lines.update(1000)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "games 100/1000 games (10%)" and out[-1] == "games 1000/1000 games (100%)" and len(out) == 10
    clock = iter([0.0, 10.0, 31.0, 40.0])
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock))
    lines = progress.PlainLines("train", 1000, "env steps")
    lines.update(1)  # 10 s: too soon
    lines.update(2)  # 31 s: a line although under a tenth
    lines.update(3)
    assert capsys.readouterr().out == "train 2/1000 env steps (0%)\n"


def test_device_auto_is_cuda_only_where_torch_sees_a_gpu(monkeypatch):
    import torch

    from selfplay.devices import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == "cpu" and resolve_device("cpu") == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda"


@pytest.mark.parametrize("command", ["train", "tournament", "report", "play"])
def test_device_cuda_without_a_gpu_is_one_line_and_writes_nothing(command, lander_runs, tmp_path, monkeypatch, capsys):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    out = tmp_path / "out"
    argv = {
        "train": ["train", "--timesteps", "64", "--out", str(out)],
        "tournament": ["tournament", str(lander_runs / "sct"), "--out", str(out)],
        "report": ["report", str(lander_runs / "sct"), "--out", str(out)],
        "play": ["play", "--out", str(out / "replay.gif")],
    }[command]
    assert main([*argv, "--device", "cuda", "--no-progress"] if command != "play" else [*argv, "--device", "cuda"]) == 2
    err = capsys.readouterr().err.strip()
    assert "torch sees no CUDA GPU" in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()
    assert main(["play", "--device", "tpu", "--no-gif"]) == 2
    assert "choose one of auto, cpu, cuda" in capsys.readouterr().err


def test_device_cpu_trains_and_plays_on_the_cpu(lander_runs, tmp_path, tiny):
    from stable_baselines3 import PPO

    out = tmp_path / "run"
    assert main(["train", "--timesteps", "64", "--out", str(out), "--device", "cpu", *tiny]) == 0
    model = PPO.load(out / "checkpoints" / "64" / "red_descender.zip", device="cpu")
    assert model.device.type == "cpu"
    games = tmp_path / "tournament"
    argv = ["tournament", str(lander_runs / "sct"), str(out), "--seeds", "1", "--out", str(games), "--device", "cpu"]
    assert main([*argv, "--no-progress"]) == 0
    assert (games / "ratings.csv").exists()


UNREADABLE = {
    "random bytes": lambda path: path.write_bytes(np.random.default_rng(0).bytes(300)),
    "latin-1 text": lambda path: path.write_bytes("seeds = [0]\n# café\n".encode("latin-1")),
    "a folder": lambda path: path.mkdir(),
    "no permission": lambda path: (path.write_text("seeds = [0]\n"), path.chmod(0)),
}


@pytest.mark.parametrize("kind", UNREADABLE)
@pytest.mark.parametrize(
    "command", ["experiment FILE", "train --config FILE", "train --resume RUN", "report RUN", "exploit RUN"]
)
def test_unreadable_files_are_refused_in_one_line_and_nothing_is_written(kind, command, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    path = run / "run.json" if command.endswith("RUN") else tmp_path / "file.toml"
    UNREADABLE[kind](path)
    if kind == "no permission" and os.access(path, os.R_OK):
        pytest.skip("this user reads files whatever their permissions (root)")
    argv = [{"FILE": str(path), "RUN": str(run)}.get(word, word) for word in command.split()]
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    try:
        out = [] if "--resume" in argv or argv[0] == "experiment" else ["--out", str(tmp_path / "out")]
        assert main([*argv, *out, "--no-progress"]) == 2
    finally:
        path.chmod(0o700)
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and str(path) in err, err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
