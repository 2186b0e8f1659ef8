import json

import numpy as np
import scipy.stats
import torch

from selfplay.pool import OpponentPool, Snapshot
from tests.conftest import TINY, killed_after, run_json


def make_pool(kind, tmp_path, n=6, **kw):
    pool = OpponentPool(
        kind,
        tmp_path,
        save_steps=1,
        swap_steps=1,
        window=kw.get("window", 0),
        latest_ratio=kw.get("latest_ratio", 0.5),
        recent_fraction=kw.get("recent_fraction", 0.5),
    )
    pool.snapshots = [Snapshot(i, i * 10) for i in range(n)]
    return pool


def draws(pool, n=6000, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for step in range(n):
        out.append(pool.maybe_swap(step, rng))
    return out


def assert_matches(observed, ids, probs):
    counts = np.array([sum(o == i for o in observed) for i in ids])
    expected = np.asarray(probs) * len(observed)
    assert scipy.stats.chisquare(counts, expected).pvalue > 0.001, (counts, expected)


def test_history_plays_latest_with_its_ratio_and_past_uniformly(tmp_path):
    pool = make_pool("history", tmp_path, latest_ratio=0.4, window=4)
    got = draws(pool)
    assert_matches(got, [None, 2, 3, 4, 5], [0.4, 0.15, 0.15, 0.15, 0.15])
    assert not any(g in (0, 1) for g in got)  # outside the window


def test_recent_fraction_is_uniform_over_the_newest_share(tmp_path):
    pool = make_pool("recent_fraction", tmp_path, n=8, recent_fraction=0.5)
    got = draws(pool)
    assert_matches(got, [4, 5, 6, 7], [0.25] * 4)


def test_pfsp_prefers_opponents_that_beat_the_learner(tmp_path):
    pool = make_pool("pfsp", tmp_path, n=3)
    for snap, (wins, games) in zip(pool.snapshots, [(9, 10), (5, 10), (1, 10)]):
        snap.wins, snap.games = wins, games
    weights = np.array([(1 - 0.9) ** 2, 0.5**2, 0.9**2])
    got = draws(pool)
    assert_matches(got, [0, 1, 2], weights / weights.sum())


def test_swap_only_after_swap_steps(tmp_path):
    pool = make_pool("history", tmp_path)
    pool.swap_steps = 100
    rng = np.random.default_rng(0)
    first = pool.maybe_swap(0, rng)
    assert all(pool.maybe_swap(s, rng) == first for s in range(1, 100))


def test_snapshots_are_immutable_copies(tmp_path):
    pool = OpponentPool("history", tmp_path, 10, 10, 0, 0.5, 0.5)
    net = torch.nn.Linear(3, 2)
    assert pool.maybe_save(0, {"p": net})
    saved = {k: v.clone() for k, v in net.state_dict().items()}
    with torch.no_grad():
        net.weight.add_(5.0)
    assert not pool.maybe_save(5, {"p": net})  # save_steps not reached
    loaded = pool.weights(0)["p"]
    assert all(torch.equal(loaded[k], saved[k]) for k in saved)


def test_a_snapshot_file_depends_only_on_the_weights(tmp_path):
    """Same seed, same files: the snapshot's bytes do not carry the name of the temp file it was written as."""
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    files = []
    for name in ("a", "b"):
        pool = OpponentPool("history", tmp_path / name, 10, 10, 0, 0.5, 0.5)
        assert pool.maybe_save(0, {"p": net})
        files.append((tmp_path / name / "0.pt").read_bytes())
    assert files[0] == files[1]


def test_elo_and_results_move_with_recorded_games(tmp_path):
    pool = make_pool("pfsp", tmp_path, n=2)
    pool.current = 1
    for _ in range(5):
        pool.record(1.0, started=0)
    assert pool.learner_elo > 0 > pool.snapshots[1].elo
    assert pool.snapshots[1].games == 5 and pool.snapshots[1].wins == 5.0
    assert pool.win_rate() == 1.0 and pool.win_rate() is None
    elo, theirs = pool.learner_elo, [snap.elo for snap in pool.snapshots]
    pool.current = None  # the latest weights: the learner against itself
    pool.record(1.0, started=0)
    assert pool.learner_elo == elo and [snap.elo for snap in pool.snapshots] == theirs and pool.win_rate() == 1.0


def test_a_game_that_met_two_opponents_is_credited_to_neither(tmp_path):
    pool = make_pool("history", tmp_path, n=2, latest_ratio=0.0)  # every draw a snapshot, each half the time
    rng = np.random.default_rng(0)
    pool.maybe_swap(0, rng)
    first, step = pool.current, 100
    while pool.maybe_swap(step, rng) == first:  # the first draw of the other snapshot
        step += 100
    other = next(s for s in pool.snapshots if s.id != first)
    assert pool.current == other.id and pool.current_since == step
    pool.record(1.0, started=step - 50)  # started against the first snapshot, ended against the other
    assert other.games == 0 and pool.learner_elo == 0.0 and pool.win_rate() == 1.0  # still the learner's own game
    pool.record(1.0, started=step)
    assert other.games == 1 and pool.learner_elo > 0.0
    last = pool.current_since
    pool.maybe_swap(step + 100 * pool.swap_steps, np.random.default_rng(1))  # a draw of the same one changes nothing
    assert pool.current != other.id or pool.current_since == last
    restored = make_pool("history", tmp_path, n=0)
    restored.restore(pool.state())
    assert restored.current_since == pool.current_since


def test_pool_and_elo_survive_resume(tmp_path):
    from selfplay.commands.cli import main
    from selfplay.commands.train import train

    out = tmp_path / "sp"
    argv = [
        "train",
        "--paradigm",
        "selfplay",
        "--timesteps",
        "640",
        "--checkpoint-every",
        "320",
        "--out",
        str(out),
        "--set",
        "pool=pfsp",
        "--set",
        "pool_save_steps=64",
        "--set",
        "pool_swap_steps=64",
        "--set",
        "env_options.max_cycles=50",
        *TINY,
    ]
    assert main(argv) == 0
    mid = json.loads((out / "checkpoints" / "320" / "state.json").read_text())["pool"]
    assert mid["snapshots"] and mid["learner_elo"] != 0.0
    killed_after(out, 320)
    seen = []
    train(resume=out, progress=False, hooks={"on_step": [lambda e: seen.append(e.pool.state()) if not seen else None]})
    first = seen[0]
    assert [s["id"] for s in first["snapshots"]][: len(mid["snapshots"])] == [s["id"] for s in mid["snapshots"]]
    assert run_json(out)["status"] == "finished"
    final = json.loads((out / "checkpoints" / "640" / "state.json").read_text())["pool"]
    assert len(final["snapshots"]) >= len(mid["snapshots"])


def test_bad_pool_settings(tmp_path, capsys):
    from selfplay.commands.cli import main

    for sets, message in (
        (["pool=league"], "pool must be one of"),
        (["pool_latest_ratio=1.5"], "pool_latest_ratio"),
        (["pool_recent_fraction=0"], "pool_recent_fraction"),
    ):
        args = ["train", "--paradigm", "selfplay", "--out", str(tmp_path / "x"), "--no-progress"]
        for s in sets:
            args += ["--set", s]
        assert main(args) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_fot_anchor_stays_a_candidate_of_every_kind(tmp_path):
    recent = make_pool("recent_fraction", tmp_path, n=8, recent_fraction=0.25)
    recent.anchor = True
    assert_matches(draws(recent), [None, 6, 7], [1 / 3] * 3)  # the frozen team plus the newest quarter
    pfsp = make_pool("pfsp", tmp_path, n=2)
    pfsp.anchor = True
    pfsp.anchor_record.wins, pfsp.anchor_record.games = 1, 10  # the frozen team beats the learner
    for snap in pfsp.snapshots:
        snap.wins, snap.games = 9, 10
    ids, p = pfsp.probabilities()
    assert ids == [None, 0, 1] and p[0] > 0.9
    pfsp.current = None
    pfsp.record(1.0, started=0)  # a win against the frozen team is the anchor's record, not the learner's own
    assert pfsp.anchor_record.games == 11 and pfsp.anchor_record.elo < 0 < pfsp.learner_elo
    restored = make_pool("pfsp", tmp_path, n=0)
    restored.restore(pfsp.state())
    assert restored.anchor_record == pfsp.anchor_record
