"""The imitation paradigm: behaviour cloning + DAgger of scripted players into PPO's own MlpPolicy."""

import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from stable_baselines3 import PPO

from envs.registry import get_env
from selfplay.commands.cli import main
from selfplay.run import checkpoint_dir, checkpoint_steps
from tests.conftest import killed_after

QUIET = ["--no-progress", "--workers", "1"]


def _imitate(out, *extra: str, timesteps: int = 2000) -> None:
    args = ["train", "--paradigm", "imitate", "--timesteps", str(timesteps), "--out", str(out), *QUIET, *extra]
    assert main(args) == 0


def make_clone(folder: Path) -> Path:
    """A lander clone of the heuristic team in ``folder``/clone: 4 rounds of 2000 env steps over 4 copies, 10 epochs
    each (most of half a minute)."""
    out = folder / "clone"
    _imitate(out, "--n-envs", "4", "--set", "imitate_rounds=4", "--set", "imitate_epochs=10", timesteps=8000)
    return out


def shared_jobs(items, folders) -> list[tuple[str, Callable, tuple]]:
    """The clone, made once for the tests that share it (tests/conftest.py)."""
    wanted = any(item.module is sys.modules[__name__] and "clone" in item.fixturenames for item in items)
    return [("imitation: clone", make_clone, (folders.mktemp("imitate"),))] if wanted else []


@pytest.fixture(scope="module")
def clone(shared) -> Path:
    return shared.result("imitation: clone")


def _heuristic_states(seat: str, seed: int, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """States of ``seat`` in heuristic-vs-heuristic games on seeds the clone never played, with the teacher's
    actions there."""
    entry = get_env("lander")
    env = entry.make()
    rng = np.random.default_rng(0)
    heuristic = entry.scripted["heuristic"]
    drivers = {s: heuristic(s, env.observation_space(s), env.action_space(s), rng) for s in env.possible_agents}
    states, labels = [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        while env.agents:
            actions = {s: int(drivers[s].predict(obs[s])[0]) for s in env.possible_agents}
            states.append(obs[seat])
            labels.append(actions[seat])
            obs, *_ = env.step(actions)
    return np.stack(states), np.array(labels)


@pytest.mark.slow
def test_a_clone_matches_its_teacher_on_held_out_states(clone):
    for seat, role in (("red_descender", "descender"), ("blue_attacker", "attacker")):
        states, labels = _heuristic_states(seat, seed=90_000, episodes=4)
        model = PPO.load(checkpoint_dir(clone, 8000) / f"{role}.zip", device="cpu")  # plain SB3 zips
        untrained = PPO.load(checkpoint_dir(clone, 0) / f"{role}.zip", device="cpu")
        agreement = np.mean(model.predict(states, deterministic=True)[0] == labels)
        before = np.mean(untrained.predict(states, deterministic=True)[0] == labels)
        assert agreement >= 0.55, (role, agreement)  # measured 0.68 (descender) and 0.60 (attacker)
        assert agreement >= before + 0.25, (role, agreement, before)  # untrained: 0.32 and 0.08


def test_an_imitation_run_records_its_rounds(clone):
    info = json.loads((clone / "run.json").read_text())
    assert info["paradigm"] == "imitate" and info["status"] == "finished"
    assert [p["name"] for p in info["schedule"]["phases"]] == ["behaviour_cloning", "dagger_1", "dagger_2", "dagger_3"]
    assert checkpoint_steps(clone) == [0, 2000, 4000, 6000, 8000]
    assert set(info["players"]) == {"team"}
    state = json.loads((checkpoint_dir(clone, 8000) / "state.json").read_text())
    assert set(state["reward_scalers"]) == {"descender", "attacker"}
    with np.load(checkpoint_dir(clone, 8000) / "dataset.npz") as data:
        assert len(data["descender/obs"]) == len(data["descender/actions"]) > 8000  # learning side, and clone games
    progress = (clone / "logs" / "descender" / "progress.csv").read_text().splitlines()
    assert "imitate/agreement" in progress[0] and len(progress) == 5


def test_dagger_rounds_label_the_states_the_clone_visits(tmp_path, monkeypatch):
    """After behaviour cloning, force the clones to fire their main engine at every step: the DAgger round's
    states are then those of landers climbing out of the arena's top, where the teacher never flies."""
    from selfplay import imitation

    fit = imitation.Imitation._fit

    def fit_then_climb(self, role, policy, data):
        fit(self, role, policy, data)
        with torch.no_grad():
            policy.action_net.weight.zero_()
            policy.action_net.bias.fill_(0.0)
            policy.action_net.bias[2] = 50.0  # "main" for both roles

    monkeypatch.setattr(imitation.Imitation, "_fit", fit_then_climb)
    out = tmp_path / "climb"
    _imitate(out, "--set", "imitate_rounds=2", "--set", "imitate_opponents=noop", timesteps=1000)
    with np.load(checkpoint_dir(out, 1000) / "dataset.npz") as data:
        obs = data["descender/obs"]
    height = obs[:, 1]  # the own descender's block comes first: x, y, ...
    assert len(obs) == 1000  # noop opponents: only the learning side is labelled, one descender per step
    assert height[:500].max() < 1.3  # the heuristic descends from its spawn height
    assert height[500:].max() > 1.5  # the clone's states: above the arena's top


def test_a_killed_imitation_run_resumes_to_the_same_clone_past_a_damaged_dataset(tmp_path):
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    settings = ["--set", "imitate_rounds=3", "--set", "ppo.net_arch=16"]
    _imitate(straight, *settings, timesteps=900)
    _imitate(killed, *settings, timesteps=900)
    killed_after(killed, 600)
    dataset = checkpoint_dir(killed, 600) / "dataset.npz"  # damaged after it was written: set aside, 300 resumed
    dataset.write_bytes(dataset.read_bytes()[:100])
    assert main(["train", "--resume", str(killed), *QUIET]) == 0
    assert (killed / "checkpoints" / ".damaged-600").is_dir()
    for role in ("descender", "attacker"):
        a = PPO.load(checkpoint_dir(straight, 900) / f"{role}.zip", device="cpu").policy.state_dict()
        b = PPO.load(checkpoint_dir(killed, 900) / f"{role}.zip", device="cpu").policy.state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a)
    with (
        np.load(checkpoint_dir(straight, 900) / "dataset.npz") as x,
        np.load(checkpoint_dir(killed, 900) / "dataset.npz") as y,
    ):
        assert all(np.array_equal(x[k], y[k]) for k in x.files)


def test_mixed_states_teach_the_clone_what_its_teacher_ignores(tmp_path):
    """Made-up states keep a dataset state's own block and take every other block from other states; the
    teacher labels them, so the descender's labels stay those of its own block (the heuristic reads nothing
    else), and a fit trains on them."""
    from selfplay.config import TrainConfig
    from selfplay.imitation import Imitation
    from selfplay.run import EngineState

    states, labels = _heuristic_states("red_descender", seed=90_000, episodes=2)
    imitation = Imitation.__new__(Imitation)  # only what _mixed_states reads
    imitation.cfg, imitation.entry = TrainConfig(imitate_mixed_states=1.5, seed=3), get_env("lander")
    imitation.state, imitation.seats = EngineState(), ["red_descender", "red_attacker"]
    imitation.role = {"red_descender": "descender", "red_attacker": "attacker"}
    env = imitation.entry.make()
    imitation.spaces = {s: (env.observation_space(s), env.action_space(s)) for s in imitation.seats}
    for role, own in (("descender", slice(0, 8)), ("attacker", slice(8, 16))):
        mixed, mixed_labels = imitation._mixed_states(role, states, labels)
        assert mixed.shape == (round(1.5 * len(states)), states.shape[1]) and mixed_labels.dtype == labels.dtype
        source = np.array([np.flatnonzero((states[:, own] == row[own]).all(axis=1))[0] for row in mixed])
        others = np.ones(states.shape[1], bool)
        others[own] = False
        assert np.mean((mixed[:, others] != states[source][:, others]).any(axis=1)) > 0.9  # the others swapped
        if role == "descender":  # the heuristic descender reads its own block only: its labels stay
            assert np.array_equal(mixed_labels, labels[source])
    out = tmp_path / "mixed"
    _imitate(out, "--set", "imitate_rounds=2", "--set", "imitate_mixed_states=0.5", timesteps=600)
    progress = pd.read_csv(out / "logs" / "descender" / "progress.csv")
    assert (progress["imitate/mixed_states"] == (progress["imitate/samples"] * 0.5).round()).all()


def test_racing_clones_a_box_action_driver(tmp_path):
    out = tmp_path / "racer"
    _imitate(out, "--env", "racing", "--set", "env_options.num_cars=2", "--set", "imitate_rounds=2", timesteps=600)
    model = PPO.load(checkpoint_dir(out, 600) / "car.zip", device="cpu")
    assert model.action_space.shape == (3,)
    progress = (out / "logs" / "car" / "progress.csv").read_text().splitlines()
    assert len(progress) == 3


@pytest.mark.parametrize("raised", [True, False])
def test_a_gaussian_policy_from_a_clone_starts_at_the_std_floor_and_so_does_its_anchor(tmp_path, raised):
    clone = tmp_path / "racer"
    _imitate(clone, "--env", "racing", "--set", "env_options.num_cars=2", "--set", "imitate_rounds=2", timesteps=600)
    std = PPO.load(checkpoint_dir(clone, 600) / "car.zip", device="cpu").policy.log_std.exp().detach().numpy()
    floor = float(np.median(std)) if raised else 0.0  # some dimensions below it, some above
    out = tmp_path / "sct"
    args = ["train", "--env", "racing", "--init", str(clone), "--timesteps", "64", "--out", str(out), *QUIET]
    args += ["--set", "env_options.num_cars=2", "--set", f"ppo.clone_std_floor={floor}"]
    args += ["--set", "ppo.n_steps=32", "--set", "ppo.batch_size=32", "--set", "ppo.n_epochs=1"]
    assert main(args) == 0
    start = PPO.load(checkpoint_dir(out, 0) / "car_0.zip", device="cpu").policy.log_std.exp().detach().numpy()
    np.testing.assert_allclose(start, np.maximum(std, floor), rtol=1e-6)
    first = pd.read_csv(out / "logs" / "car_0" / "progress.csv").iloc[0]
    assert abs(first["clone/kl"]) < 1e-5  # the first rollout's actions are as likely under its anchor


def test_sct_from_a_clone_keeps_its_scaling_and_pays_its_kl(clone, tmp_path):
    out = tmp_path / "sct"
    args = ["train", "--init", str(clone), "--timesteps", "128", "--out", str(out), *QUIET]
    args += ["--set", "ppo.n_steps=32", "--set", "ppo.batch_size=32", "--set", "ppo.n_epochs=1"]
    assert main(args) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["init"]["paradigm"] == "imitate"
    assert info["init"]["policies"] == {
        "red_descender": "descender",
        "red_attacker": "attacker",
        "blue_descender": "descender",
        "blue_attacker": "attacker",
    }
    progress = (out / "logs" / "red_descender" / "progress.csv").read_text().splitlines()
    header = progress[0].split(",")
    assert "clone/kl" in header and "clone/kl_weight" in header
    first = dict(zip(header, progress[1].split(",")))
    assert float(first["clone/kl_weight"]) == pytest.approx(0.05, rel=0.01)
    clone_state = json.loads((checkpoint_dir(clone, 8000) / "state.json").read_text())["reward_scalers"]["descender"]
    start = json.loads((checkpoint_dir(out, 0) / "state.json").read_text())["reward_scalers"]["red_descender"]
    assert start == clone_state  # the scaler the clone's value head was fitted under


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        (["--set", "imitate_teacher=pilot"], "'pilot' is not a scripted player of lander"),
        (["--set", "imitate_teacher=gunner=rammer"], "lander has no role 'gunner'"),
        (["--set", "imitate_rounds=0"], "imitate_rounds and imitate_epochs must be at least 1"),
        (["--set", "imitate_learning_rate=-1"], "imitate_learning_rate must be positive"),
        (["--set", "imitate_mixed_states=-0.5"], "imitate_mixed_states must be in [0, 10]"),
        (["--set", "imitate_opponents=clone,ghost"], "'ghost' is neither clone nor a scripted player"),
        (["--set", "ppo.policy=MlpLstmPolicy"], "imitate clones into MlpPolicy"),
        (["--set", "ppo.clone_std_floor=-1"], "ppo.clone_std_floor must be >= 0"),
    ],
)
def test_bad_imitation_settings_are_refused_in_one_line(tmp_path, capsys, setting, message):
    out = tmp_path / "bad"
    code = main(["train", "--paradigm", "imitate", "--timesteps", "400", "--out", str(out), *QUIET, *setting])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_pixel_seat_has_no_teacher(tmp_path, capsys):
    args = ["train", "--paradigm", "imitate", "--env", "racing", "--timesteps", "400", "--out", str(tmp_path / "px")]
    code = main([*args, "--set", "env_options.obs_type=pixels", *QUIET])
    err = capsys.readouterr().err
    assert code == 2 and "cannot play this game" in err and not (tmp_path / "px").exists()


def test_a_lander_clone_cannot_start_a_racing_run(clone, tmp_path, capsys):
    out = tmp_path / "race"
    code = main(["train", "--env", "racing", "--init", str(clone), "--timesteps", "64", "--out", str(out), *QUIET])
    err = capsys.readouterr().err
    assert code == 2 and "is from env multilander_v0" in err and not out.exists()
