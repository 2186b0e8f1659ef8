import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from stable_baselines3 import PPO

from selfplay.commands.cli import main
from selfplay.engine import Engine
from selfplay.run import checkpoint_steps
from tests.conftest import killed_after, run_files, run_json

LANDER_PARADIGMS = ["single", "sct", "fot", "selfplay"]


def params(path: Path) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in PPO.load(path, device="cpu").policy.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("paradigm", LANDER_PARADIGMS)
def test_every_lander_paradigm_runs_end_to_end(paradigm, tmp_path, tiny):
    out = tmp_path / paradigm
    assert (
        main(["train", "--env", "lander", "--paradigm", paradigm, "--timesteps", "128", "--out", str(out), *tiny]) == 0
    )
    info = run_json(out)
    assert info["status"] == "finished" and info["paradigm"] == paradigm
    assert checkpoint_steps(out) == info["checkpoints"] and info["checkpoints"][-1] == 128
    assert 0 in info["checkpoints"]
    for name in info["policies"]:
        model = PPO.load(out / "checkpoints" / "128" / f"{name}.zip", device="cpu")
        assert model.observation_space.shape == (32,)
    for player in info["players"].values():
        assert set(player.values()) <= set(info["policies"])
    learning = [n for n, r in info["policies"].items() if not r["frozen"]]
    for name in learning:
        df = pd.read_csv(out / "logs" / name / "progress.csv")
        assert {"time/env_steps", "train/approx_kl", "train/entropy_loss"} <= set(df.columns)
    assert json.loads((out / "checkpoints" / "128" / "state.json").read_text())["env_steps"] == 128


def _sample_counts(engine: Engine, log: list) -> None:
    log.append({name: lrn.model.num_timesteps for name, lrn in engine.learners.items()})


def test_simultaneous_every_learner_gets_every_step(tmp_path, tiny):
    from selfplay.commands.train import train
    from selfplay.config import TrainConfig, apply_sets

    log: list = []
    cfg = TrainConfig.from_dict(apply_sets({"timesteps": 96, "n_envs": 2}, [s for s in tiny if "=" in s]))
    train(cfg, out=tmp_path / "r", progress=False, hooks={"on_step": [lambda e: _sample_counts(e, log)]})
    deltas = [{k: b[k] - a[k] for k in a} for a, b in zip(log, log[1:])]
    assert deltas and all(set(d.values()) == {2} for d in deltas)  # 2 copies: 2 samples per step each


def test_round_robin_exactly_one_learner_per_step(tmp_path, tiny):
    from selfplay.commands.train import train
    from selfplay.config import TrainConfig, apply_sets

    log: list = []
    sets = [s for s in tiny if "=" in s] + ["rotation=round_robin", "rotation_steps=32"]
    cfg = TrainConfig.from_dict(apply_sets({"timesteps": 256}, sets))
    train(cfg, out=tmp_path / "r", progress=False, hooks={"on_step": [lambda e: _sample_counts(e, log)]})
    deltas = [{k: b[k] - a[k] for k in a} for a, b in zip(log, log[1:])]
    assert all(sorted(d.values()) == [0, 0, 0, 1] for d in deltas)
    final = log[-1]
    assert all(v == 64 for v in final.values())  # 256 steps, turns of one 32-step rollout each


def test_fot_frozen_team_never_changes(tmp_path, tiny):
    out = tmp_path / "fot"
    assert main(["train", "--paradigm", "fot", "--timesteps", "128", "--out", str(out), *tiny]) == 0
    first, last = out / "checkpoints" / "0", out / "checkpoints" / "128"
    for name in ("blue_descender", "blue_attacker"):
        assert same(params(first / f"{name}.zip"), params(last / f"{name}.zip"))
    for name in ("red_descender", "red_attacker"):
        assert not same(params(first / f"{name}.zip"), params(last / f"{name}.zip"))


def test_fot_from_init_freezes_the_init_runs_other_team(tmp_path, tiny):
    base = tmp_path / "base"
    assert main(["train", "--paradigm", "sct", "--timesteps", "64", "--out", str(base), *tiny]) == 0
    out = tmp_path / "fot"
    assert main(["train", "--paradigm", "fot", "--init", str(base), "--timesteps", "64", "--out", str(out), *tiny]) == 0
    for name in ("blue_descender", "red_descender"):
        assert same(
            params(base / "checkpoints" / "64" / f"{name}.zip"), params(out / "checkpoints" / "0" / f"{name}.zip")
        )
    assert same(
        params(base / "checkpoints" / "64" / "blue_attacker.zip"),
        params(out / "checkpoints" / "64" / "blue_attacker.zip"),
    )
    assert run_json(out)["init"]["step"] == 64


def test_same_seed_twice_identical_parameters(tmp_path, tiny):
    for name in ("a", "b"):
        assert (
            main(
                ["train", "--paradigm", "sct", "--timesteps", "96", "--seed", "3", "--out", str(tmp_path / name), *tiny]
            )
            == 0
        )
    for policy in ("red_descender", "blue_attacker"):
        pa = params(tmp_path / "a" / "checkpoints" / "96" / f"{policy}.zip")
        pb = params(tmp_path / "b" / "checkpoints" / "96" / f"{policy}.zip")
        assert same(pa, pb)
    assert (
        main(["train", "--paradigm", "sct", "--timesteps", "96", "--seed", "4", "--out", str(tmp_path / "c"), *tiny])
        == 0
    )
    assert not same(
        params(tmp_path / "a" / "checkpoints" / "96" / "red_descender.zip"),
        params(tmp_path / "c" / "checkpoints" / "96" / "red_descender.zip"),
    )


@pytest.mark.parametrize("algo", ["ppo", "ppo_klpen"])
def test_updates_in_worker_processes_give_the_same_parameters(tmp_path, tiny, algo):
    """The parallel update path is the in-process one, bit for bit, whatever the number of workers."""
    for workers in ("1", "2", "3"):
        argv = ["train", "--paradigm", "sct", "--timesteps", "128", "--algo", algo, *tiny, "--workers", workers]
        assert main([*argv, "--out", str(tmp_path / workers)]) == 0
    for policy in ("red_descender", "red_attacker", "blue_descender", "blue_attacker"):
        here = params(tmp_path / "1" / "checkpoints" / "128" / f"{policy}.zip")
        for workers in ("2", "3"):
            assert same(here, params(tmp_path / workers / "checkpoints" / "128" / f"{policy}.zip"))
    logs = [pd.read_csv(tmp_path / w / "logs" / "blue_attacker" / "progress.csv") for w in ("1", "2")]
    assert len(logs[0]) == 4 and logs[0]["train/value_loss"].equals(logs[1]["train/value_loss"])
    if algo == "ppo_klpen":  # the adapted penalty weight comes back from the workers too
        betas = [PPO.load(tmp_path / w / "checkpoints" / "128" / "blue_attacker.zip").kl_beta for w in ("1", "2")]
        assert betas[0] == betas[1] != 1.0


@pytest.mark.slow
def test_resume_after_sigkill_finishes_the_budget(tmp_path, tiny):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "selfplay.commands.cli",
        "train",
        "--paradigm",
        "sct",
        "--timesteps",
        "1200",
        "--checkpoint-every",
        "200",
        "--out",
        str(out),
        *tiny,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and not any(s >= 400 for s in checkpoint_steps(out)):
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = checkpoint_steps(out)[-1]
    assert 400 <= killed_at < 1200, "the run finished before it could be killed"
    assert run_json(out)["status"] == "running"
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    info = run_json(out)
    assert info["status"] == "finished" and info["checkpoints"][-1] == 1200
    state = json.loads((out / "checkpoints" / "1200" / "state.json").read_text())
    assert state["env_steps"] == 1200
    df = pd.read_csv(out / "logs" / "red_descender" / "progress.csv")
    assert df["time/env_steps"].is_monotonic_increasing  # nothing logged twice across the kill
    assert not list((out / "checkpoints").glob(".tmp-*"))
    whole = tmp_path / "whole"  # the same command, never killed: the same checkpoints and logs
    assert main([*cmd[3 : -len(tiny) - 2], "--out", str(whole), *tiny]) == 0
    mine, theirs = run_files(whole), run_files(out)
    assert mine.keys() == theirs.keys() and [name for name in mine if mine[name] != theirs[name]] == []
    # resuming a finished run says so and succeeds
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "pong"], "unknown env 'pong'"),
        (["--paradigm", "arena"], "unknown paradigm 'arena'"),
        (["--paradigm", "alternating"], "does not fit env lander"),
        (["--timesteps", "0"], "--timesteps must be positive"),
        (["--timesteps", "-10"], "--timesteps must be positive"),
        (["--n-envs", "0"], "--n-envs must be positive"),
        (["--set", "ppo.n_steps=-1"], "n_steps must be positive"),
        (["--set", "ppo.bogus=1"], "unknown ppo key"),
        (["--set", "ppo.n_steps=1"], "n_steps * --n-envs must be at least 2"),
        (["--set", "ppo.batch_size=1"], "batch_size must be at least 2"),
        (["--set", "red_attacker.batch_size=1"], "policies.red_attacker.batch_size must be at least 2"),
        (["--init", "does/not/exist"], "not a selfplay run"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *argv, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_out_holding_a_run_is_refused_unless_force(tmp_path, tiny, capsys):
    out = tmp_path / "run"
    assert main(["train", "--timesteps", "32", "--out", str(out), *tiny]) == 0
    before = (out / "run.json").read_text()
    assert main(["train", "--timesteps", "64", "--out", str(out), *tiny]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (out / "run.json").read_text() == before
    assert main(["train", "--timesteps", "64", "--out", str(out), "--force", *tiny]) == 0
    assert run_json(out)["config"]["timesteps"] == 64


def test_out_that_is_a_file_is_refused(tmp_path, tiny, capsys):
    out = tmp_path / "notes.txt"
    out.write_text("mine")
    for extra in ([], ["--force"]):
        assert main(["train", "--timesteps", "32", "--out", str(out), *extra, *tiny]) == 2
        err = capsys.readouterr().err
        assert "is a file" in err and len(err.strip().splitlines()) == 1
    assert out.read_text() == "mine"
    assert main(["train", "--timesteps", "32", "--out", str(out / "run"), *tiny]) == 2
    assert "cannot create" in capsys.readouterr().err


def test_force_replaces_only_a_run_folder(tmp_path, tiny, capsys):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_text("precious")
    for extra in ([], ["--force"]):
        assert main(["train", "--timesteps", "32", "--out", str(out), *extra, *tiny]) == 2
        err = capsys.readouterr().err
        assert "holds no selfplay run" in err and "--force" not in err and len(err.strip().splitlines()) == 1
    assert (out / "holiday.jpg").read_text() == "precious"


def test_a_folder_left_by_a_run_killed_as_it_wrote_run_json_takes_the_run(tmp_path, tiny):
    out = tmp_path / "run"
    out.mkdir()
    (out / ".run.json.x1y2z3.json").write_text('{"format": ')  # a SIGKILL before run.json's rename
    assert main(["train", "--timesteps", "32", "--out", str(out), "--no-progress", *tiny]) == 0
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == [".lock"]  # the temp file is gone
    assert run_json(out)["status"] == "finished"


def test_resume_falls_back_past_a_truncated_checkpoint(tmp_path, tiny, capsys):
    out = tmp_path / "run"
    assert main(["train", "--timesteps", "128", "--checkpoint-every", "32", "--out", str(out), *tiny]) == 0
    steps = checkpoint_steps(out)
    killed_after(out, 96)
    zip_96 = out / "checkpoints" / "96" / "red_descender.zip"
    zip_96.write_bytes(zip_96.read_bytes()[:200])
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    intact = max(s for s in steps if s < 96)
    assert "checkpoint 96" in err and "damaged" in err and f"from checkpoint {intact}," in err
    assert (out / "checkpoints" / ".damaged-96" / "red_descender.zip").stat().st_size == 200  # kept, not deleted
    info = run_json(out)
    assert info["status"] == "finished" and info["checkpoints"] == steps
    PPO.load(out / "checkpoints" / "96" / "red_descender.zip", device="cpu")  # written again, intact


def test_resume_with_no_intact_checkpoint_is_refused_and_changes_nothing(tmp_path, tiny, capsys):
    out = tmp_path / "run"
    assert main(["train", "--timesteps", "64", "--checkpoint-every", "32", "--out", str(out), *tiny]) == 0
    killed_after(out, 32)
    for z in (out / "checkpoints").glob("*/red_attacker.zip"):
        z.write_bytes(b"")
    before = sorted(p.name for p in (out / "checkpoints").iterdir())
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint is intact" in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == before


def test_run_killed_after_its_final_checkpoint_is_recognised_finished(tmp_path, tiny, capsys):
    out = tmp_path / "run"
    assert main(["train", "--timesteps", "64", "--out", str(out), *tiny]) == 0
    info = json.loads((out / "run.json").read_text())
    info |= {"status": "running", "checkpoints": info["checkpoints"][:-1]}  # the kill came before run.json's rewrite
    (out / "run.json").write_text(json.dumps(info))
    final = out / "checkpoints" / "64" / "red_descender.zip"
    written = final.stat().st_mtime_ns
    log = pd.read_csv(out / "logs" / "red_descender" / "progress.csv")
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert "repaired" in capsys.readouterr().err
    info = run_json(out)
    assert (
        info["status"] == "finished" and info["checkpoints"] == checkpoint_steps(out) and info["checkpoints"][-1] == 64
    )
    assert final.stat().st_mtime_ns == written  # nothing trained again
    pd.testing.assert_frame_equal(pd.read_csv(out / "logs" / "red_descender" / "progress.csv"), log)
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert "already finished" in capsys.readouterr().out


def test_resume_removes_the_temp_folders_of_dead_writers_only(tmp_path, tiny):
    out = tmp_path / "run"
    assert main(["train", "--timesteps", "96", "--checkpoint-every", "32", "--out", str(out), *tiny]) == 0
    killed_after(out, 32)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = out / "checkpoints" / f".tmp-64-{int(dead.stdout)}"
    live = out / "checkpoints" / f".tmp-64-{os.getppid()}"  # a writer that is still alive keeps its folder
    for folder in (stale, live):
        folder.mkdir()
        (folder / "red_descender.zip").write_bytes(b"half")
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert not stale.exists() and live.exists()
    assert run_json(out)["status"] == "finished"


def test_init_with_other_spaces_is_refused(tmp_path, tiny, capsys):
    base = tmp_path / "base"
    assert main(["train", "--timesteps", "32", "--out", str(base), *tiny]) == 0
    info = run_json(base)
    info["policies"]["red_descender"]["observation_space"]["shape"] = [30]
    (base / "run.json").write_text(json.dumps(info))
    out = tmp_path / "fot"
    assert main(["train", "--paradigm", "fot", "--init", str(base), "--out", str(out), *tiny]) == 2
    assert "another observation space" in capsys.readouterr().err
    assert not out.exists()


def test_init_from_another_env_is_refused(tmp_path, tiny, capsys):
    base = tmp_path / "base"
    assert main(["train", "--timesteps", "32", "--out", str(base), *tiny]) == 0
    info = run_json(base)
    info["env_id"] = "multiracing_v0"
    (base / "run.json").write_text(json.dumps(info))
    assert main(["train", "--init", str(base), "--out", str(tmp_path / "x"), *tiny]) == 2
    assert "is from env multiracing_v0" in capsys.readouterr().err


@pytest.mark.parametrize("paradigm", ["single", "sct", "fot", "selfplay", "alternating"])
def test_every_racing_paradigm_runs_end_to_end(paradigm, tmp_path, tiny):
    out = tmp_path / paradigm
    assert (
        main(["train", "--env", "racing", "--paradigm", paradigm, "--timesteps", "96", "--out", str(out), *tiny]) == 0
    )
    info = run_json(out)
    assert info["status"] == "finished" and info["env_id"] == "multiracing_v0"
    shapes = {r["observation_space"]["shape"][0] for r in info["policies"].values()}
    assert shapes == {19}  # 2-car layout everywhere, the single car included: they can race each other
    for name in info["policies"]:
        model = PPO.load(out / "checkpoints" / "96" / f"{name}.zip", device="cpu")
        assert model.action_space.shape == (3,)


def test_alternating_ego_switches_every_rollout(tmp_path, tiny):
    from selfplay.commands.train import train
    from selfplay.config import TrainConfig, apply_sets

    log: list = []
    cfg = TrainConfig.from_dict(
        apply_sets({"env": "racing", "paradigm": "alternating", "timesteps": 128}, [s for s in tiny if "=" in s])
    )
    train(cfg, out=tmp_path / "r", progress=False, hooks={"on_step": [lambda e: _sample_counts(e, log)]})
    log.insert(0, dict.fromkeys(log[0], 0))
    growing = [tuple(k for k in a if b[k] > a[k]) for a, b in zip(log, log[1:])]
    assert all(len(g) == 1 for g in growing)
    turns = [g[0] for g in growing]
    assert turns[:32] == ["car_0"] * 32 and turns[32:64] == ["car_1"] * 32  # one 32-step rollout each


def test_subproc_copies_train_like_in_process_copies(tmp_path, tiny):
    for vec in ("dummy", "subproc"):
        out = tmp_path / vec
        assert (
            main(
                [
                    "train",
                    "--paradigm",
                    "sct",
                    "--timesteps",
                    "128",
                    "--n-envs",
                    "2",
                    "--vec",
                    vec,
                    "--seed",
                    "1",
                    "--out",
                    str(out),
                    *tiny,
                ]
            )
            == 0
        )
    a = params(tmp_path / "dummy" / "checkpoints" / "128" / "red_attacker.zip")
    b = params(tmp_path / "subproc" / "checkpoints" / "128" / "red_attacker.zip")
    assert same(a, b)  # the same games, only run elsewhere


def test_foundation_phases_then_sct_and_fot_start_from_identical_weights(tmp_path, tiny):
    base = tmp_path / "foundation"
    # isolation and opponents: 4 turns of one 32-step rollout each; then each team 64 steps
    assert (
        main(
            [
                "train",
                "--paradigm",
                "foundation",
                "--timesteps",
                "384",
                "--set",
                "foundation_steps=128,128,64,64",
                "--out",
                str(base),
                *tiny,
            ]
        )
        == 0
    )
    info = run_json(base)
    assert [p["name"] for p in info["schedule"]["phases"]] == [
        "foundation_isolation",
        "foundation_opponents",
        "foundation_red_team",
        "foundation_blue_team",
    ]
    df = pd.read_csv(base / "logs" / "red_descender" / "progress.csv")
    assert sorted(df["run/phase"].unique()) == [0, 1, 2]  # red learns in phases 0-2; blue in 0, 1 and 3
    blue = pd.read_csv(base / "logs" / "blue_attacker" / "progress.csv")
    assert sorted(blue["run/phase"].unique()) == [0, 1, 3]
    for paradigm in ("sct", "fot"):
        out = tmp_path / paradigm
        assert (
            main(["train", "--paradigm", paradigm, "--init", str(base), "--timesteps", "32", "--out", str(out), *tiny])
            == 0
        )
    for name in ("red_descender", "red_attacker", "blue_descender", "blue_attacker"):
        found = params(base / "checkpoints" / "384" / f"{name}.zip")
        assert same(found, params(tmp_path / "sct" / "checkpoints" / "0" / f"{name}.zip"))
        assert same(found, params(tmp_path / "fot" / "checkpoints" / "0" / f"{name}.zip"))


def test_foundation_phase_lengths_must_add_up(tmp_path, capsys):
    out = tmp_path / "f"
    assert (
        main(
            [
                "train",
                "--paradigm",
                "foundation",
                "--timesteps",
                "256",
                "--set",
                "foundation_steps=64,64,64",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 2
    )
    assert "4 positive phase lengths" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "--paradigm",
                "foundation",
                "--timesteps",
                "300",
                "--set",
                "foundation_steps=64,64,64,64",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 2
    )
    assert "add up to 256, not the budget" in capsys.readouterr().err
    assert not out.exists()
    assert main(["train", "--env", "racing", "--paradigm", "foundation", "--out", str(out), "--no-progress"]) == 2
    assert "does not fit env racing" in capsys.readouterr().err


def test_toml_config_overrides_and_init_at_step(tmp_path, tiny):
    base = tmp_path / "base"
    assert main(["train", "--timesteps", "64", "--checkpoints", "0,32,64", "--out", str(base), *tiny]) == 0
    assert list((base / "logs" / "red_descender").glob("events.out.tfevents.*"))  # TensorBoard beside progress.csv
    config = tmp_path / "cfg.toml"
    config.write_text(
        'paradigm = "fot"\ntimesteps = 32\n[ppo]\nn_steps = 32\nbatch_size = 32\nn_epochs = 1\nnet_arch = [16]\n'
        "[policies.red_attacker]\nlearning_rate = 0.001\n"
    )
    out = tmp_path / "fot"
    assert main(["train", "--config", str(config), "--init", f"{base}@32", "--out", str(out), "--no-progress"]) == 0
    info = run_json(out)
    assert info["config"]["policy_overrides"] == {"red_attacker": {"learning_rate": 0.001}}
    assert PPO.load(out / "checkpoints" / "32" / "red_attacker.zip", device="cpu").learning_rate == 0.001
    assert info["init"]["step"] == 32
    assert same(
        params(base / "checkpoints" / "32" / "blue_descender.zip"),
        params(out / "checkpoints" / "0" / "blue_descender.zip"),
    )
    assert main(["train", "--init", f"{base}@31", "--out", str(tmp_path / "x"), "--no-progress"]) == 2


def test_preset_sits_under_set_and_unknown_presets_are_refused(tmp_path, tiny, capsys):
    from selfplay.config import PRESETS, PPOConfig

    assert PPOConfig().gamma == 0.995 and PRESETS["seed004"]["ppo"]["gamma"] == 0.99
    out = tmp_path / "table1"
    assert main(["train", "--timesteps", "42", "--preset", "seed004", "--out", str(out), *tiny]) == 0
    ppo = run_json(out)["config"]["ppo"]
    assert ppo["gamma"] == 0.99 and ppo["n_steps"] == 32  # the preset's gamma, --set's n_steps
    assert PPO.load(out / "checkpoints" / "42" / "red_descender.zip", device="cpu").gamma == 0.99
    assert sorted(int(p.name) for p in (out / "checkpoints").iterdir()) == [0, 8, 18, 30, 42]  # 0/4/9/15/21 of 21
    capsys.readouterr()
    assert main(["train", "--preset", "zoo", "--out", str(tmp_path / "x"), *tiny]) == 2
    err = capsys.readouterr().err
    assert "unknown --preset 'zoo'; valid: seed002, seed002_pixels, seed004" in err and not (tmp_path / "x").exists()


def test_building_a_config_changes_neither_the_presets_nor_the_callers_tables():
    import copy

    from selfplay.config import PRESETS, apply_preset, apply_sets

    presets = copy.deepcopy(PRESETS)
    data = apply_preset({}, "seed004")
    data["ppo"]["algo"] = "ppo_klpen"  # what --algo does to a config without a [ppo] table
    given = {"policy_overrides": {"red_descender": {"learning_rate": 1e-4}}}
    apply_sets(given, ["red_descender.gamma=0.9"])
    assert presets == PRESETS and given == {"policy_overrides": {"red_descender": {"learning_rate": 1e-4}}}


def test_seed002_pixels_preset_trains_a_kl_penalised_cnn_lstm(tmp_path):
    """Seed 002's network and PPO together: RecurrentPPO's rollouts, the KL-penalised update, a plain zip."""
    from selfplay.ppo_klpen import RecurrentPPOKLPenalty

    out = tmp_path / "pixels"
    sets = ["ppo.n_steps=16", "ppo.batch_size=16", "ppo.n_epochs=1", "ppo.lstm_hidden_size=8"]
    sets.append("env_options.max_cycles=16")
    argv = ["train", "--env", "racing", "--paradigm", "single", "--preset", "seed002_pixels", "--timesteps", "32"]
    assert main([*argv, "--out", str(out), "--no-progress", "--workers", "1", *(f"--set={s}" for s in sets)]) == 0
    info = run_json(out)
    assert {r["algo"] for r in info["policies"].values()} == {"recurrent_ppo_klpen"}
    model = RecurrentPPOKLPenalty.load(out / "checkpoints" / "32" / "car.zip", device="cpu")
    assert (model.kl_target, model.kl_tolerance, model.gae_lambda) == (1.0, 0.1, 1.0)
    assert model.kl_beta != 1.0  # the update measured the KL and moved the penalty by TF-Agents' rule


PIXELS = ["--env", "racing", "--set", "env_options.obs_type=pixels", "--set", "env_options.max_cycles=40"]


@pytest.mark.parametrize(
    "policy, extra, rotation",
    [
        ("CnnPolicy", ["--set", "ppo.frame_stack=2"], "round_robin"),
        ("CnnLstmPolicy", ["--set", "ppo.lstm_hidden_size=16"], "round_robin"),
        ("CnnPolicy", ["--set", "ppo.frame_stack=2"], "simultaneous"),
        ("CnnLstmPolicy", ["--set", "ppo.lstm_hidden_size=16"], "simultaneous"),
    ],
)
def test_pixel_policies_train_under_sct_and_save_checkpoints(policy, extra, rotation, tmp_path, tiny):
    from sb3_contrib import RecurrentPPO

    out = tmp_path / "run"
    assert (
        main(
            [
                "train",
                *PIXELS,
                "--paradigm",
                "sct",
                "--rotation",
                rotation,
                "--rotation-steps",
                "32",
                "--timesteps",
                "128",
                "--checkpoints",
                "0,128",
                "--set",
                f"ppo.policy={policy}",
                *extra,
                "--out",
                str(out),
                *tiny,
            ]
        )
        == 0
    )
    info = run_json(out)
    assert info["status"] == "finished" and info["checkpoints"] == [0, 128]
    frames = 2 if policy == "CnnPolicy" else 1
    algo = RecurrentPPO if policy == "CnnLstmPolicy" else PPO
    for name, record in info["policies"].items():
        assert record["policy_class"] == policy and record["frame_stack"] == frames
        assert record["algo"] == ("recurrent_ppo" if algo is RecurrentPPO else "ppo")
        assert record["observation_space"]["shape"] == [64, 64, 3]  # the seat's own space; the policy's is CHW
        first, last = (algo.load(out / "checkpoints" / str(s) / f"{name}.zip", device="cpu") for s in (0, 128))
        assert first.observation_space.shape == (3 * frames, 64, 64)
        assert not same(first.policy.state_dict(), last.policy.state_dict())  # it learned


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["--set", "ppo.policy=CnnPolicy"],
            "CnnPolicy needs pixel observations (HxWxC uint8), the seat observes Box(32,)",
        ),
        (["--set", "ppo.policy=CnnLstmPolicy"], "CnnLstmPolicy needs pixel observations"),
        (
            ["--env", "racing", "--set", "red_attacker.policy=CnnPolicy"],
            "overrides for unknown policies ['red_attacker']",
        ),
        (["--env", "racing", "--set", "car_1.policy=CnnPolicy"], "policy car_1: CnnPolicy needs pixel observations"),
        (["--set", "ppo.frame_stack=4"], "frame_stack 4 needs pixel observations"),
        (["--set", "ppo.frame_stack=0"], "frame_stack must be at least 1"),
        (["--set", "ppo.policy=TransformerPolicy"], "ppo.policy must be one of"),
        (["--set", "ppo.kl_tolerance=1.5"], "ppo.kl_tolerance must be in [0, 1)"),
        (["--set", "pool=history"], "pool history is for paradigms selfplay and fot, not sct"),
        (["--set", "ppo.epsilon=1.5"], "ppo: epsilon and epsilon_end must be in [0, 1], got 1.5, 0.0"),
        (["--set", "ppo.temperature=0"], "ppo: temperature and temperature_end must be positive"),
        (
            ["--set", "ppo.epsilon=0.1", "--set", "ppo.epsilon_end=0.5", "--set", "ppo.exploration_steps=100"],
            "ppo: epsilon_end 0.5 above epsilon 0.1: its schedule must decay",
        ),
        (["--set", "ppo.entropy_softmax=huge"], "ppo.entropy_softmax must be one of plain, beta, annealed"),
        (["--set", "ppo.entropy_softmax=beta"], "ppo.entropy_softmax beta needs ent_coef and ent_coef_end > 0"),
        (["--env", "racing", "--set", "ppo.temperature=2"], "policy car_0: temperature needs a Discrete action space"),
        (["--env", "racing", "--set", "ppo.ucb_c=1"], "policy car_0: ucb_c needs a Discrete action space"),
        (
            ["--set", "ppo.policy=MlpLstmPolicy", "--set", "ppo.epsilon=0.1"],
            "exploration settings need MlpPolicy or CnnPolicy, not MlpLstmPolicy",
        ),
    ],
)
def test_policy_type_that_does_not_fit_one_line_exit_2(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *argv, "--timesteps", "64", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_fot_with_a_pool_plays_past_learners_in_the_frozen_seats(tmp_path, tiny):
    from selfplay.commands.train import train
    from selfplay.config import TrainConfig, apply_sets

    sets = [s for s in tiny if "=" in s] + [
        "pool=history",
        "pool_latest_ratio=0",
        "pool_save_steps=32",
        "pool_swap_steps=32",
        "env_options.max_cycles=40",
    ]
    cfg = TrainConfig.from_dict(apply_sets({"env": "racing", "paradigm": "fot", "timesteps": 192}, sets))
    seen: list = []

    def watch(engine):
        driver = engine.drivers["car_1"][0]
        if engine.pool.current is None:
            assert driver is engine.models["car_1"].policy  # the frozen car itself
        else:
            assert driver is not engine.models["car_0"].policy  # a frozen copy of a past car_0...
            weights = engine.pool.weights(engine.pool.current)["car_0"]
            assert all(torch.equal(v, weights[k]) for k, v in driver.state_dict().items())  # ...from the pool
        seen.append(engine.pool.current)

    out = train(cfg, out=tmp_path / "fot", progress=False, hooks={"on_step": [watch]})
    assert seen[0] is None and {s for s in seen if s is not None} >= {0, 1}  # frozen car first, then past learners
    assert set(run_json(out)["schedule"]["phases"][0]["slots"][0]["pool_drivers"]) == {"car_1"}
    ckpt = out / "checkpoints"
    assert same(
        params(ckpt / "0" / "car_1.zip"), params(ckpt / "192" / "car_1.zip")
    )  # never trained, never overwritten
    assert not same(params(ckpt / "0" / "car_0.zip"), params(ckpt / "192" / "car_0.zip"))
    pool = json.loads((ckpt / "192" / "state.json").read_text())["pool"]
    assert pool["snapshots"] and pool["anchor"]["id"] == -1
    snap = torch.load(out / "pool" / "0.pt", weights_only=True)
    assert set(snap) == {"car_0"}  # only the learner is snapshotted


RESUME_CASES = {
    "sct, killed mid-rollout": ("sct", 192, []),
    "sct from another run": ("sct", 288, ["--init", "INIT"]),
    "fot with a pool of past teams": ("fot", 192, ["--set", "pool_save_steps=64", "--set", "pool_swap_steps=64"]),
    "a mixture of strategies": ("fot", 96, ["--set", "pool=mixture", "--set", "pool_mixture=heuristic,random,default"]),
    "racing, alternating turns": ("alternating", 288, ["--env", "racing"]),
    "recurrent policies": ("sct", 192, ["--set", "ppo.policy=MlpLstmPolicy", "--set", "ppo.lstm_hidden_size=8"]),
    "skill policies": ("sct", 192, [f"--set=ppo.{s}" for s in ("policy=SkillPolicy", "skills=3", "skill_period=5")]),
    "exploring policies, mid-schedule": (
        "sct",
        192,
        [f"--set=ppo.{s}" for s in ("exploration_steps=400", "epsilon=0.6", "epsilon_end=0.1", "ucb_c=0.5")]
        + [f"--set=ppo.{s}" for s in ("temperature=3", "ent_coef=0.2", "ent_coef_end=0.01", "entropy_softmax=beta")],
    ),
}
"""Paradigm, the checkpoint the kill comes after, extra flags (INIT: a finished run to start from)."""


@pytest.mark.parametrize("case", RESUME_CASES)
def test_a_resumed_run_ends_exactly_as_the_uninterrupted_one(case, tmp_path, tiny):
    """Killed just after a checkpoint (later checkpoints lost, a dead writer's temp folder left, the logs holding
    rows past it), then resumed: every checkpoint (weights, optimiser, state, rollout in progress) and every log
    row is the uninterrupted run's, bit for bit."""
    paradigm, kill_after, extra = RESUME_CASES[case]
    if "INIT" in extra:
        init = tmp_path / "init"
        assert main(["train", "--paradigm", "single", "--timesteps", "128", "--out", str(init), *tiny]) == 0
        extra = [str(init) if a == "INIT" else a for a in extra]
    argv = ["train", "--paradigm", paradigm, "--timesteps", "480", "--checkpoint-every", "96", "--n-envs", "4"]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert main([*argv, *extra, "--out", str(whole), *tiny]) == 0
    shutil.copytree(whole, killed)
    killed_after(killed, kill_after)
    (killed / "checkpoints" / f".tmp-{kill_after + 96}-999999999").mkdir()  # killed while writing the next one
    assert main(["train", "--resume", str(killed), "--no-progress", "--workers", "1"]) == 0
    mine, theirs = run_files(whole), run_files(killed)
    assert mine.keys() == theirs.keys()
    assert [name for name in mine if mine[name] != theirs[name]] == []
    assert any(name.endswith(".rollout.npz") and len(mine[name]) > 1000 for name in mine)  # a rollout was in flight
