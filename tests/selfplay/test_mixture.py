import json

import numpy as np
import pandas as pd
import pytest
import scipy.stats
import torch

from selfplay.commands.cli import main
from selfplay.mixture import Mixture
from selfplay.run import checkpoint_steps, scripted_player
from tests.conftest import TINY, killed_after, run_json

SHORT = ["--set", "env_options.max_cycles=40"]  # lander episodes of 40 steps: many draws in a tiny run


def mixture_run(tmp_path, name, paradigm, members, steps=960, extra=()):
    out = tmp_path / name
    argv = ["train", "--paradigm", paradigm, "--timesteps", str(steps), "--n-envs", "2", "--out", str(out)]
    argv += ["--set", "pool=mixture", "--set", f"pool_mixture={','.join(members)}", *SHORT, *extra, *TINY]
    assert main(argv) == 0
    return out


def final_state(out):
    return json.loads((out / "checkpoints" / str(checkpoint_steps(out)[-1]) / "state.json").read_text())


def test_draws_are_uniform_per_copy_and_reproducible():
    members = tuple(scripted_player(n) for n in ("a", "b", "c"))
    draws = []
    for seed in (0, 0, 1):
        mixture = Mixture(members, 4, seed)
        seen = []
        for step in range(0, 3000, 4):
            mixture.draw(range(4), step)
            seen.append(mixture.drawn.copy())
        draws.append(np.stack(seen))
    assert (draws[0] == draws[1]).all() and not (draws[0] == draws[2]).all()
    counts = np.bincount(draws[0].ravel(), minlength=3)
    assert scipy.stats.chisquare(counts).pvalue > 0.001, counts
    assert len({tuple(row) for row in draws[0]}) > 10  # copies draw independently of each other


def test_weighted_draws_follow_the_weights_and_a_zero_weight_is_never_drawn():
    members = tuple(scripted_player(n) for n in ("a", "b", "c"))
    mixture = Mixture(members, 4, 0, weights=(3.0, 1.0, 0.0))
    seen = []
    for step in range(0, 4000, 4):
        mixture.draw(range(4), step)
        seen.extend(mixture.drawn.tolist())
    counts = np.bincount(seen, minlength=3)
    assert counts[2] == 0
    assert scipy.stats.chisquare(counts[:2], np.array([0.75, 0.25]) * len(seen)).pvalue > 0.001, counts


def test_a_run_draws_its_members_by_their_weights(tmp_path):
    out = mixture_run(tmp_path, "weighted", "fot", ["heuristic", "noop"], extra=["--set", "pool_mixture_weights=1,0"])
    scores = final_state(out)["mixture"]
    assert scores["heuristic"]["games"] > 0 and scores["noop"]["games"] == 0
    assert run_json(out)["config"]["pool_mixture_weights"] == [1.0, 0.0]


@pytest.mark.parametrize("paradigm", ["fot", "selfplay"])
def test_training_faces_every_member_and_scores_each(tmp_path, paradigm):
    out = mixture_run(tmp_path, paradigm, paradigm, ["default", "rammer", "camper", "noop"])
    scores = final_state(out)["mixture"]
    assert set(scores) == {"default", "rammer", "camper", "noop"}
    assert all(s["games"] > 0 for s in scores.values()), scores
    assert sum(s["games"] for s in scores.values()) == final_state(out)["episodes"]
    learner = "red_descender" if paradigm == "fot" else "descender"
    logs = pd.read_csv(out / "logs" / learner / "progress.csv")
    assert {f"mixture/win_rate/{m}" for m in scores} <= set(logs.columns)
    plain = tmp_path / f"plain_{paradigm}"
    assert main(["train", "--paradigm", paradigm, "--timesteps", "64", "--out", str(plain), *SHORT, *TINY]) == 0
    # the draw is hidden: the learners observe exactly what they observe without a mixture
    assert (
        run_json(out)["policies"][learner]["observation_space"]
        == (run_json(plain)["policies"][learner]["observation_space"])
    )


def test_checkpoint_members_play_frozen(tmp_path):
    from selfplay.checkpoints import load_policy
    from selfplay.commands.train import train
    from selfplay.config import TrainConfig
    from selfplay.run import RunRecord

    member = tmp_path / "member"
    assert main(["train", "--paradigm", "fot", "--timesteps", "64", "--out", str(member), *TINY]) == 0
    folder = member / "checkpoints" / "64"
    zips = {p.name: p.read_bytes() for p in folder.glob("*.zip")}
    cfg = TrainConfig.from_dict(
        {
            "paradigm": "fot",
            "timesteps": 640,
            "n_envs": 2,
            "pool": "mixture",
            "pool_mixture": [f"{member}:red", "heuristic"],
            "env_options": {"max_cycles": 40},
            "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "net_arch": [16]},
        }
    )
    played = []

    def weights(engine, _learner):
        played.append({key: acting.predictor.state_dict() for key, acting in engine.mixture_policies.items()})

    out = train(cfg, tmp_path / "vs_member", progress=False, hooks={"on_update": [weights]}, workers=1)
    assert final_state(out)["mixture"]["member@64:red"]["games"] > 0
    assert {p.name: p.read_bytes() for p in folder.glob("*.zip")} == zips
    records = RunRecord.load(member).policies
    assert len(played) > 5
    for (name, role), state in played[-1].items():
        stored = load_policy(folder / f"red_{role}.zip", records[f"red_{role}"]).state_dict()
        assert name == "member@64:red" and all(torch.equal(state[k], stored[k]) for k in stored)


def test_resume_keeps_the_mixture_scores(tmp_path):
    out = mixture_run(tmp_path, "mx", "fot", ["rammer", "sniper"], steps=1280, extra=["--checkpoint-every", "640"])
    mid = json.loads((out / "checkpoints" / "640" / "state.json").read_text())["mixture"]
    killed_after(out, 640)
    from selfplay.commands.train import train

    seen = []
    train(
        resume=out, progress=False, hooks={"on_step": [lambda e: seen.append(e.mixture.state()) if not seen else None]}
    )
    assert all(seen[0][m]["games"] >= mid[m]["games"] for m in mid) and run_json(out)["status"] == "finished"
    final = final_state(out)["mixture"]
    assert sum(s["games"] for s in final.values()) > sum(s["games"] for s in mid.values())


def test_bad_mixtures_are_refused_with_nothing_written(tmp_path, capsys):
    racing = tmp_path / "racing"
    assert (
        main(["train", "--env", "racing", "--paradigm", "fot", "--timesteps", "64", "--out", str(racing), *TINY]) == 0
    )
    for paradigm, sets, message in (
        ("fot", ["pool=mixture"], "needs its members in pool_mixture"),
        ("fot", ["pool_mixture=rammer"], "pool_mixture needs pool mixture"),
        ("fot", ["pool=mixture", "pool_mixture=rammer,rammer"], "names a member twice"),
        (
            "fot",
            ["pool=mixture", "pool_mixture=rammer,bogus"],
            "unknown mixture member 'bogus' for env lander; valid: default, ",
        ),
        ("sct", ["pool=mixture", "pool_mixture=rammer"], "is for paradigms selfplay and fot"),
        ("fot", ["pool=mixture", f"pool_mixture={racing}"], "is a racing checkpoint; this game is lander"),
        ("fot", ["pool=mixture", f"pool_mixture={tmp_path}/nothing@5"], "not a selfplay run"),
        ("sct", ["greedy_opponents=true"], "greedy_opponents is for the fot paradigm, not sct"),
        ("fot", ["pool=mixture", "pool_mixture=rammer,noop", "pool_mixture_weights=1"], "one weight >= 0 per member"),
        ("fot", ["pool=mixture", "pool_mixture=rammer,noop", "pool_mixture_weights=0,0"], "not all 0"),
        ("fot", ["pool=mixture", "pool_mixture=rammer,noop", "pool_mixture_weights=1,-1"], "one weight >= 0"),
        ("fot", ["pool=mixture", "pool_mixture=rammer,noop", "pool_mixture_weights=nan,1"], "one weight >= 0"),
    ):
        args = ["train", "--paradigm", paradigm, "--out", str(tmp_path / "x"), "--no-progress"]
        for s in sets:
            args += ["--set", s]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()
