"""How competent do trained agents get, and at what budget? Judged against each game's scripted heuristic.

    python benchmarks/competence.py clone               # lander clones of the heuristic team, seeds 0 1 2
    python benchmarks/competence.py sct --until 100000  # lander SCT from each clone, 1M env steps (resumable)
    python benchmarks/competence.py racer               # racing SCT (2 cars) from a cloned heuristic driver
    python benchmarks/competence.py scratch             # lander SCT from scratch, up to 5M env steps
    python benchmarks/competence.py figure              # win rate against the heuristic over wall-clock minutes
    python benchmarks/competence.py carry               # keep the judgements and restart points in the repository

Every run is an ordinary run folder under ``--out`` (``selfplay train``
resumes it), trained with the defaults plus the case's settings below,
``--jobs`` seeds at a time (one a core by default), each seed's checkpoints
judged in its own process.
``--until STEPS`` stops each run at that many env steps this time (a later
call continues it), so a long budget can be spread over sessions; where
``runs/`` does not outlive a session, ``carry`` commits what the next one
needs (:mod:`carry`), and every case puts it back first. Every
checkpoint is judged greedily on ``--games`` held-out seeds, each played with
the sides swapped (lander colours, grid slots), by
:func:`tournaments.competence.standing`; each judgement is cached as JSON next to
the runs, and so is each run's training wall time per checkpoint. Prints
per-seed tables, the mean over seeds with a t-interval (3 seeds: 4.3 standard
errors each side), and the ``RATIO`` lines of the competence issue:

- clone: ``clone_vs_teacher`` (the clone team's score against the heuristic
  team, median over seeds) and ``clone_landing_rate`` (the clone's descender's
  landing rate over the heuristic's in the same pairings, the worst of
  against the heuristic team, noop and random; median over seeds);
- sct: ``sct_from_clone_vs_heuristic`` (both final teams' mean score; median
  over seeds) with the curve over checkpoints; also, at 100k env steps, the
  score and the descenders' landing rate over the heuristic's in the same
  games (``..._100k``, ``..._100k_goal_rate``; medians over every team);
- racer: ``racer_from_clone_vs_heuristic`` (both cars, both grid slots; lap
  completion is its goal rate);
- scratch: ``scratch_budget_to_competence``: the first checkpoint whose teams
  score 0.5 against the heuristic team (median over seeds), or "not reached".

Budgets, seeds and the metric of each case are fixed here, before any run:
clone 100k env steps over 8 copies in 8 rounds of 20 epochs; SCT from the clone and racing
SCT 1M env steps; scratch 5M; seeds 0, 1 and 2 (the clone settings were tried
on seed 100, which is not reported); 20 game seeds x 2 sides per judgement,
100 x 2 for the clone's (changed after its first figures: at 40 games a landing
rate's standard error is about 0.075, and the worst of three such ratios sat
about 0.07 below the ratio's value, so the bar read the noise; see
docs/results.md, "The clone"). Racing SCT from the clones collapsed (a car at 0.00 within 20-100k env steps on
two of three seeds) until ``ppo.clone_std_floor`` (default 0.3) was added on 2026-12-21 after seeing those
runs; the floor was tried on seed 100 only (0.1 and 0.3, to 50k env steps) before seeds 0-2 ran again.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import carry
import numpy as np

from envs.registry import get_env
from selfplay.commands.experiment import default_jobs, job_pool
from selfplay.commands.reports.seeds import t_interval
from selfplay.commands.train import train
from selfplay.config import TrainConfig
from selfplay.run import RunRecord, checkpoint_player, checkpoint_steps, scripted_player, write_json
from tournaments.competence import YARDSTICK, standing, summary

EVAL_SEED = 10_000  # judged game seeds start here; training draws its own from the run seed
GAMES = 20  # held-out game seeds per judgement, each played with the sides swapped
CLONE_GAMES = 100  # ... of a clone: its landing bar is the worst of three ratios of rates, which needs the games
CLONE = {"paradigm": "imitate", "timesteps": 100_000, "n_envs": 8, "imitate_rounds": 8, "imitate_epochs": 20}
RACING = {"env": "racing", "env_options": {"num_cars": 2}}
MILLION = 1_000_000
SCT_CHECKPOINTS = (0, 20_000, 50_000, 100_000, 200_000, 400_000, 600_000, 800_000, MILLION)
SCRATCH_CHECKPOINTS = tuple(sorted({*SCT_CHECKPOINTS, *range(0, 5 * MILLION + 1, 250_000)}))


class _Pause(Exception):
    """Raised by the --until hook once the run's checkpoint at the limit is on disk."""


class _Timed:
    """The run's training seconds per checkpoint (``RUN.wall.json``, kept over restarts), as an on_step hook that
    also stops the run after its checkpoint at ``until``."""

    def __init__(self, run_dir: Path, until: int | None):
        self.run_dir, self.until = run_dir, until
        self.path = run_dir.parent / f"{run_dir.name}.wall.json"
        saved = json.loads(self.path.read_text()) if self.path.exists() else {}
        self.wall = {int(k): v for k, v in saved.items()}
        self.base, self.start = max(self.wall.values(), default=0.0), time.perf_counter()

    def note(self) -> None:
        """Record the time of every checkpoint on disk not yet timed."""
        for step in checkpoint_steps(self.run_dir):
            if step not in self.wall:
                self.wall[step] = self.base + time.perf_counter() - self.start
                write_json(self.path, {str(k): v for k, v in sorted(self.wall.items())})

    def __call__(self, engine) -> None:
        self.note()
        if self.until is not None and engine.state.env_steps > self.until and self.until in self.wall:
            raise _Pause


def trained(out: Path, settings: dict[str, Any] | TrainConfig, until: int | None = None, progress: bool = True) -> Path:
    """The run folder ``out`` trained (or resumed) on ``settings`` (a TrainConfig or its fields), up to ``until``
    env steps this time; a finished run of the same config is reused, and one of another config refused
    (:func:`selfplay.commands.train.train`)."""
    cfg = settings if isinstance(settings, TrainConfig) else TrainConfig.from_dict(settings)
    timed = _Timed(out, until)
    try:
        train(cfg, out=out, progress=progress, hooks={"on_step": [timed]})
    except _Pause:
        print(f"{out}: paused at {until} env steps (run it again to continue)", flush=True)
    timed.note()  # the final checkpoint comes after the last step
    return out


def _judged_path(run: Path, step: int | str, side: str, opponent: str, games: int) -> Path:
    return run.parent / "judged" / f"{run.name}@{step}+{side}-vs-{opponent}-{games}.json"  # no ":": Windows


def judged(run: Path, step: int, side: str, opponent: str, games: int) -> dict[str, float]:
    """The side's standing at checkpoint ``step`` against the scripted ``opponent`` (cached next to the run)."""
    path = _judged_path(run, step, side, opponent, games)
    if path.exists():
        return json.loads(path.read_text())
    info = RunRecord.load(run)
    me = checkpoint_player(f"{run}@{step}:{side}")[0]
    rows = standing(me, scripted_player(opponent), get_env(info.env), info.env_options, games, EVAL_SEED)
    result = summary(rows)
    write_json(path, result)
    return result


def judged_steps(run: Path, side: str, games: int) -> list[int]:
    """The run's checkpoints on disk and those judged against the heuristic before (a carried run keeps its
    newest checkpoint only: :mod:`carry`)."""
    cached = _judged_path(run, "*", side, YARDSTICK, games)
    steps = {int(p.name[len(run.name) + 1 :].split("+")[0]) for p in cached.parent.glob(cached.name)}
    return sorted(steps | set(checkpoint_steps(run)))


def yardstick(env: str, env_options: dict, opponent: str, games: int, folder: Path) -> dict[str, float]:
    """The heuristic's own standing against ``opponent`` on the same seeds (what a clone's goal rate is held to)."""
    path = folder / "judged" / f"{YARDSTICK}-vs-{opponent}-{env}-{games}.json"
    if path.exists():
        return json.loads(path.read_text())
    rows = standing(scripted_player(YARDSTICK), scripted_player(opponent), get_env(env), env_options, games, EVAL_SEED)
    result = summary(rows)
    write_json(path, result)
    return result


def interval(values: list[float]) -> str:
    """Mean over seeds of a score or an area in [0, 1], with its t 95% interval
    (:func:`selfplay.commands.reports.seeds.t_interval`) clipped to [0, 1], where the value lies."""
    mean, low, high = t_interval(values)
    if np.isnan(low):
        return f"{mean:.2f} (one seed)"
    return f"{mean:.2f} [{max(low, 0.0):.2f}, {min(high, 1.0):.2f}] over {len(values)} seeds"


# --- the runs of one seed (trained, then judged; --jobs seeds at a time) -------------------
def per_seed(args, fn, *extra) -> list[Path]:
    """``fn(args, seed, *extra)`` for every seed, ``--jobs`` at a time in worker processes
    (:func:`selfplay.commands.experiment.job_pool`); the results in the seeds' order (whatever finished first, the
    judgements are cached per checkpoint and the same)."""
    if args.jobs == 1 or len(args.seeds) == 1:
        return [fn(args, seed, *extra) for seed in args.seeds]
    n = len(args.seeds)
    with job_pool(min(args.jobs, n)) as pool:  # its workers end with this process, never train on as orphans
        return list(pool.map(fn, [args] * n, args.seeds, *([e] * n for e in extra)))


def _clone(args, seed: int, game: dict[str, Any], prefix: str) -> Path:
    return trained(args.out / f"{prefix}clone_s{seed}", game | CLONE | {"seed": seed}, progress=args.jobs == 1)


def clone_seed(args, seed: int, game: dict[str, Any], prefix: str) -> Path:
    """The seed's clone of the game's heuristic, trained (and, for the lander, judged against every yardstick)."""
    run = _clone(args, seed, game, prefix)
    if not game:
        for opponent in (YARDSTICK, "noop", "random"):
            judged(run, checkpoint_steps(run)[-1], "team", opponent, args.games)
    return run


def sct_seed(args, seed: int, game: dict[str, Any], prefix: str, sides: list[str]) -> Path:
    """SCT for 1M env steps from the seed's clone (up to ``--until`` this time), every checkpoint judged."""
    settings = game | {"paradigm": "sct", "seed": seed, "timesteps": MILLION, "checkpoints": SCT_CHECKPOINTS}
    settings["init"] = str(_clone(args, seed, game, prefix))
    run = trained(args.out / f"{prefix}sct_from_clone_s{seed}", settings, args.until, args.jobs == 1)
    return _judge_every_checkpoint(run, sides, args.games)


def scratch_seed(args, seed: int) -> Path:
    """SCT from scratch for 5M env steps (up to ``--until`` this time), every checkpoint judged."""
    settings = {"paradigm": "sct", "seed": seed, "timesteps": 5 * MILLION, "checkpoints": SCRATCH_CHECKPOINTS}
    run = trained(args.out / f"sct_scratch_s{seed}", settings, args.until, args.jobs == 1)
    return _judge_every_checkpoint(run, ["red", "blue"], args.games)


def _judge_every_checkpoint(run: Path, sides: list[str], games: int) -> Path:
    for step in judged_steps(run, sides[0], games):
        for side in sides:
            judged(run, step, side, YARDSTICK, games)
    return run


# --- the cases -----------------------------------------------------------------------
def case_clone(args) -> None:
    scores, ratios = [], []
    for seed, run in zip(args.seeds, per_seed(args, clone_seed, {}, ""), strict=True):
        last = checkpoint_steps(run)[-1]
        line, worst = [], np.inf
        for opponent in (YARDSTICK, "noop", "random"):
            mine = judged(run, last, "team", opponent, args.games)
            if opponent == YARDSTICK:
                theirs, score = mine["opponent_goal"], mine["score"]
                scores.append(score)
            else:
                theirs = yardstick("lander", {}, opponent, args.games, args.out)["goal"]
            ratio = mine["goal"] / theirs if theirs else float("nan")
            worst = min(worst, ratio)
            line.append(f"vs {opponent}: score {mine['score']:.2f} landed {mine['goal']:.2f} (heuristic {theirs:.2f})")
        ratios.append(worst)
        print(f"clone seed {seed} ({mine['games']} games each): " + "; ".join(line), flush=True)
    print(f"clone score vs heuristic team: {interval(scores)}")
    print(f"RATIO clone_vs_teacher={np.median(scores):.2f}")
    print(f"RATIO clone_landing_rate={np.median(ratios):.2f}")


def _curve(runs: list[Path], sides: list[str], label: str, args) -> dict[str, dict[int, float]]:
    """Per run, per checkpoint step: the mean score of ``sides`` against the heuristic; prints each run's row
    (with each side's goal rate against the heuristic's in the same games)."""
    curves: dict[str, dict[int, float]] = {}
    for run in runs:
        cells, curves[run.name] = [], {}
        for step in judged_steps(run, sides[0], args.games):
            results = [judged(run, step, side, YARDSTICK, args.games) for side in sides]
            score = float(np.mean([r["score"] for r in results]))
            goal, theirs = np.mean([r["goal"] for r in results]), np.mean([r["opponent_goal"] for r in results])
            curves[run.name][step] = score
            cells.append(f"{step // 1000}k {score:.2f} (goal {goal:.2f} vs {theirs:.2f})")
        print(f"{label} {run.name}: " + "  ".join(cells), flush=True)
    return curves


def _at(curves: dict[str, dict[int, float]], step: int) -> list[float]:
    """Every run's score at checkpoint ``step`` (runs that reached it)."""
    return [c[step] for c in curves.values() if step in c]


def _sct_from_clone(args, game: dict[str, Any], prefix: str, sides: list[str], ratio: str) -> None:
    """SCT for 1M env steps from each seed's clone: the curve, the 100k figures and the final RATIO line."""
    runs = per_seed(args, sct_seed, game, prefix, sides)
    curves = _curve(runs, sides, f"{prefix}sct from clone", args)
    early = [judged(r, 100_000, s, YARDSTICK, args.games) for r in runs if 100_000 in curves[r.name] for s in sides]
    if early:
        rates = [r["goal"] / r["opponent_goal"] if r["opponent_goal"] else np.nan for r in early]
        print(f"at 100k env steps, per side: scores {[round(r['score'], 2) for r in early]}, goal ratios {rates}")
        print(f"RATIO {ratio}_100k={np.median([r['score'] for r in early]):.2f}")
        print(f"RATIO {ratio}_100k_goal_rate={np.nanmedian(rates):.2f}")
    last = min(max(c) for c in curves.values())  # the furthest step every seed reached
    print(f"{prefix}sct from clone at {last} env steps: {interval(_at(curves, last))}")
    print(f"RATIO {ratio}={np.median(_at(curves, last)):.2f}  (at {last} env steps)")


def case_sct(args) -> None:
    _sct_from_clone(args, {}, "", ["red", "blue"], "sct_from_clone_vs_heuristic")


def case_racer(args) -> None:
    _sct_from_clone(args, RACING, "racing_", ["car_0", "car_1"], "racer_from_clone_vs_heuristic")


def case_scratch(args) -> None:
    runs = per_seed(args, scratch_seed)
    curves = _curve(runs, ["red", "blue"], "sct from scratch", args)
    reached = {name: next((s for s in sorted(c) if c[s] >= 0.5), None) for name, c in curves.items()}
    text = [f"{name}: {s if s is not None else f'not reached by {max(curves[name])}'}" for name, s in reached.items()]
    print(f"scratch budget to competence per seed: {'; '.join(text)}")
    steps = [s for s in reached.values() if s is not None]
    trained_to = min(max(c) for c in curves.values())
    verdict = str(int(np.median(steps))) if len(steps) * 2 > len(runs) else f"not reached by {trained_to}"
    print(f"RATIO scratch_budget_to_competence={verdict}")


def case_figure(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for pattern, clone_of, label, colour in (
        ("sct_scratch_s{}", None, "SCT from scratch", "tab:grey"),
        ("sct_from_clone_s{}", "clone_s{}", "SCT from a clone (clone time included)", "tab:blue"),
    ):
        for seed in args.seeds:
            run = args.out / pattern.format(seed)
            if not run.exists():
                continue
            wall = {int(k): v for k, v in json.loads((args.out / f"{run.name}.wall.json").read_text()).items()}
            offset = 0.0
            if clone_of is not None:
                clone_wall = json.loads((args.out / f"{clone_of.format(seed)}.wall.json").read_text())
                offset = max(clone_wall.values())
            steps = [s for s in judged_steps(run, "red", args.games) if s in wall]
            scores = [
                np.mean([judged(run, s, side, YARDSTICK, args.games)["score"] for side in ("red", "blue")])
                for s in steps
            ]
            ax.plot(
                [(offset + wall[s]) / 60 for s in steps],
                scores,
                "o-",
                color=colour,
                alpha=0.7,
                label=label if seed == args.seeds[0] else None,
            )
    ax.axhline(0.5, color="black", lw=0.8, ls="--")
    ax.set_xlabel("training wall-clock minutes (2 cores)")
    ax.set_ylabel("score against the heuristic team")
    ax.set_ylim(0, 1)
    ax.legend()
    ax.set_title(f"Lander: score against the heuristic team ({args.games} seeds x 2 colours per point)")
    path = args.out / "competence_curve.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def case_carry(args) -> None:
    for line in carry.save(args.out, args.carried):
        print(f"carried {line}")
    print(f"wrote {args.carried}: commit it to go on from here on a fresh clone")


CASES = {
    "carry": case_carry,
    "clone": case_clone,
    "sct": case_sct,
    "racer": case_racer,
    "scratch": case_scratch,
    "figure": case_figure,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("case", choices=sorted(CASES))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument(
        "--games", type=int, default=None, help="held-out seeds per judgement, each played twice (clone 100, else 20)"
    )
    parser.add_argument(
        "--until", type=int, default=None, help="stop each run at its checkpoint at this many env steps, this time"
    )
    parser.add_argument("--out", type=Path, default=Path("runs/benchmarks/competence"))
    parser.add_argument("--jobs", type=int, default=default_jobs(), help="seeds trained at once (default: one a core)")
    parser.add_argument(
        "--carried",
        type=Path,
        default=carry.CARRIED / "competence",
        help="what `carry` saved: judgements and restart points put back into --out where it lacks them",
    )
    args = parser.parse_args()
    if args.until is not None and args.until not in SCRATCH_CHECKPOINTS:
        parser.error(f"--until must be a checkpoint step: one of {', '.join(map(str, SCRATCH_CHECKPOINTS))}")
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    args.games = args.games or (CLONE_GAMES if args.case == "clone" else GAMES)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.case != "carry":
        for line in carry.restore(args.carried, args.out):
            print(line, flush=True)
    CASES[args.case](args)


if __name__ == "__main__":
    main()
