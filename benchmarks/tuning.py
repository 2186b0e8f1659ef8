"""The tuning study behind the training defaults: which PPO settings learn the most per wall-clock minute.

    python benchmarks/tuning.py run [--trials N]   # the next trials, one at a time (resumable, trial by trial)
    python benchmarks/tuning.py table              # every trial: settings, speed, curves, objective; the choice

Pre-registered on 2026-12-25, before its first trial (a change after seeing
trials is said here, dated):

- **Question.** Which copies (``n_envs``), rollout length (``ppo.n_steps``),
  minibatch (``ppo.batch_size``), epochs (``ppo.n_epochs``) and learning rate
  (``ppo.learning_rate``) make lander SCT learn the most per wall-clock minute
  of 2-core training, from scratch and from the clone. Every other setting is
  the defaults' of 2026-12-25 (``gamma`` 0.995, clipping 0.2, ...).
- **Seeds.** Tuning seed 100 only, for training and for its clone. The seeds
  the defaults are reported on (0-7) are never run here. Judged games are
  drawn from :data:`EVAL_SEED` (held out from training's own seeds).
- **Search space** (:func:`suggest`): ``n_envs`` in {8, 16, 32, 64};
  ``n_steps`` in {64, 128, 256, 512, 1024} with a rollout ``n_envs *
  n_steps`` of 1,024 to 16,384 samples a learner; ``batch_size`` in {256,
  512, 1024, 2048, 4096}, at most the rollout; ``n_epochs`` in {2, 3, ...,
  10}; ``learning_rate`` log-uniform in [1e-4, 1e-3]. A draw outside the
  rollout bounds is pruned before it trains.
- **Budget.** :data:`TRIALS` trials of Optuna's TPE sampler (seeded; its
  first :data:`STARTUP_TRIALS` draws at random), as RL Zoo tunes, pruned
  draws not counted; before them, the old defaults (1 copy, 2,048 steps,
  minibatch 64, 10 epochs, 3e-4) run once the same way as the reference
  (outside the searched space, so not an Optuna trial).
- **A trial.** Two runs of lander SCT, seed 100, one after the other, nothing
  else running on the 2 cores: from scratch, and from seed 100's clone of the
  heuristic team (the competence benchmark's clone settings, trained once; its
  minutes are not counted here). Each trains :data:`MINUTES` wall-clock
  minutes (from the training call on: startup included, imports excepted) and
  is stopped at its first env step past them; checkpoints at
  :data:`CHECKPOINTS` env steps.
- **Judged.** Every checkpoint, each team (red, blue) against the heuristic
  team on :data:`GAMES` held-out seeds x 2 colours, greedy
  (:func:`tournaments.competence.standing`); a checkpoint's score is the mean
  of its two teams'.
- **Metric** (:func:`objective`): per run, the area under its score over
  training minutes from 0 to :data:`MINUTES` (trapezoid between checkpoints,
  held flat after the last one), over the minutes: a mean score over the
  run's time. A trial's objective is the mean of its two runs'. Maximised.
- **Choice.** The trial with the highest objective gives the new defaults.

Deviations (2026-12-25, after the reference and trials 0 and 1, before any
choice): parts of those three ran while a second process (a benchmark's
judging, at nice 19) used the other core, against "nothing else running". Their
JSON files are kept as ``NAME.deviated.json`` and count for nothing: the
reference runs again, and each deviated trial's settings are enqueued again as
a new trial, which counts in its place (:func:`rerun_deviated`). Optuna's
sampler has seen their objectives; that steers later draws only. Found the
same day: the sampler, seeded 0 at every start of ``run``, drew trial 0's
settings again after a restart (trial 7, stopped and marked failed before it
finished); it is now seeded with the number of trials so far, so each
session's draws go on from where the last stopped.

Carried between sessions in ``benchmarks/carried/tuning/``: Optuna's journal
(``study.log``), one JSON per finished trial and the reference (settings, env
steps, seconds, each checkpoint's wall time and scores) and seed 100's clone
(its newest checkpoint).
A trial killed before it finished is not carried: the next ``run`` trains it
again from its start, with the same settings.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

import carry
import numpy as np
from competence import CLONE, trained

from envs.registry import get_env
from selfplay.commands.train import train
from selfplay.config import TrainConfig
from selfplay.run import checkpoint_player, checkpoint_steps, scripted_player, write_json
from tournaments.competence import YARDSTICK, standing, summary

SEED = 100
EVAL_SEED = 20_000
GAMES = 10
MINUTES = 5.0
TRIALS = 24
STARTUP_TRIALS = 6
CHECKPOINTS = (0, 16_384, 32_768, 65_536, 131_072, *range(262_144, 50_000_000, 262_144))
BUDGET = 50_000_000  # env steps a trial's run is given: its time runs out long before
OLD_DEFAULTS = {"n_envs": 1, "n_steps": 2048, "batch_size": 64, "n_epochs": 10, "learning_rate": 3e-4}
CARRIED = carry.CARRIED / "tuning"


class _OutOfTime(Exception):
    """Raised by the clock hook at the first env step past the trial's minutes."""


def suggest(trial) -> dict[str, Any] | None:
    """The trial's settings from the pre-registered space; None for a draw outside the rollout bounds."""
    settings = {
        "n_envs": trial.suggest_categorical("n_envs", [8, 16, 32, 64]),
        "n_steps": trial.suggest_categorical("n_steps", [64, 128, 256, 512, 1024]),
        "batch_size": trial.suggest_categorical("batch_size", [256, 512, 1024, 2048, 4096]),
        "n_epochs": trial.suggest_int("n_epochs", 2, 10),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-3, log=True),
    }
    rollout = settings["n_envs"] * settings["n_steps"]
    if not 1024 <= rollout <= 16384 or settings["batch_size"] > rollout:
        return None
    return settings


def config(settings: dict[str, Any], init: str = "") -> TrainConfig:
    """Lander SCT on seed 100 with ``settings`` (copies and PPO's), every other setting the defaults."""
    ppo = {k: v for k, v in settings.items() if k != "n_envs"}
    return TrainConfig.from_dict(
        {
            "paradigm": "sct",
            "seed": SEED,
            "timesteps": BUDGET,
            "checkpoints": list(CHECKPOINTS),
            "n_envs": settings["n_envs"],
            "init": init,
            "ppo": ppo,
        }
    )


def timed_run(cfg: TrainConfig, out: Path) -> dict[str, Any]:
    """Train ``cfg`` into ``out`` for :data:`MINUTES` wall-clock minutes; each checkpoint's wall seconds since
    the call began, and the env steps trained."""
    shutil.rmtree(out, ignore_errors=True)  # a killed trial's run starts again from its start
    start = time.perf_counter()
    wall: dict[int, float] = {}
    steps = [0]
    due = iter(CHECKPOINTS)
    pending = [next(due)]

    def clock(engine) -> None:
        steps[0] = engine.state.env_steps
        if steps[0] > pending[0]:  # the checkpoint due at pending[0] is on disk now (saved after the hooks)
            for step in checkpoint_steps(out):
                wall.setdefault(step, time.perf_counter() - start)
            while pending[0] < steps[0]:
                pending[0] = next(due)
        if time.perf_counter() - start > MINUTES * 60:
            raise _OutOfTime

    with contextlib.suppress(_OutOfTime):
        train(cfg, out=out, progress=False, hooks={"on_step": [clock]})
    elapsed = time.perf_counter() - start
    return {"wall": {str(k): v for k, v in sorted(wall.items())}, "env_steps": steps[0], "seconds": elapsed}


def judge(run: Path, wall: dict[str, float]) -> dict[str, list[float]]:
    """Every timed checkpoint's score per team against the heuristic team."""
    entry = get_env("lander")
    scores: dict[str, list[float]] = {"red": [], "blue": []}
    for step in wall:
        for side in scores:
            me = checkpoint_player(f"{run}@{step}:{side}")[0]
            rows = standing(me, scripted_player(YARDSTICK), entry, {}, GAMES, EVAL_SEED)
            scores[side].append(summary(rows)["score"])
    return scores


def area(minutes: list[float], scores: list[float]) -> float:
    """The mean score over [0, MINUTES]: trapezoid between the points, held flat after the last one."""
    x = np.clip(np.array([*minutes, MINUTES]), 0, MINUTES)
    y = np.array([*scores, scores[-1]])
    return float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2) / MINUTES)


def objective(result: dict[str, Any]) -> float:
    """A trial's objective: the mean over its two runs of the mean score over their minutes."""
    areas = []
    for run in result["runs"].values():
        minutes = [w / 60 for w in run["wall"].values()]
        areas.append(area(minutes, [(r + b) / 2 for r, b in zip(run["scores"]["red"], run["scores"]["blue"])]))
    return float(np.mean(areas))


def clone(out: Path) -> Path:
    """Seed 100's clone of the heuristic team in ``out/clone`` (trained once, then carried and reused)."""
    run = out / "clone" / f"clone_s{SEED}"
    if not (CARRIED / "clone").exists():
        trained(run, CLONE | {"seed": SEED}, progress=False)
        carry.save(out / "clone", CARRIED / "clone")
    return run


def run_trial(settings: dict[str, Any], number: int, out: Path, clone_run: Path) -> dict[str, Any]:
    """Both runs of a trial, timed then judged."""
    runs = {}
    for label, init in (("scratch", ""), ("clone", str(clone_run))):
        folder = out / f"trial{number}_{label}"
        timing = timed_run(config(settings, init), folder)
        timing["scores"] = judge(folder, timing["wall"])
        runs[label] = timing
        print(
            f"trial {number} {label}: {timing['env_steps']:,} env steps in {timing['seconds']:.0f} s; scores "
            + " ".join(
                f"{float(w) / 60:.1f}m {(r + b) / 2:.2f}"
                for w, r, b in zip(timing["wall"].values(), *timing["scores"].values())
            ),
            flush=True,
        )
        shutil.rmtree(folder)  # its judgements are all the study keeps
    return {"number": number, "settings": settings, "runs": runs}


def case_run(args) -> None:
    import optuna  # deferred: the bench extra's; `table` reads the carried JSON without it
    from optuna.storages.journal import JournalFileBackend

    CARRIED.mkdir(parents=True, exist_ok=True)
    storage = optuna.storages.JournalStorage(JournalFileBackend(str(CARRIED / "study.log")))
    study = optuna.create_study(study_name="defaults", storage=storage, direction="maximize", load_if_exists=True)
    # Seeded by the trials so far: a sampler seeded alike at every restart would draw the same settings again.
    study.sampler = optuna.samplers.TPESampler(seed=len(study.trials), n_startup_trials=STARTUP_TRIALS)
    for stale in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        storage.set_trial_state_values(stale._trial_id, optuna.trial.TrialState.FAIL)  # killed with its session
        study.enqueue_trial(stale.params)  # trained again from its start, same settings
    rerun_deviated(study)
    clone_run = clone(args.out)
    if not (CARRIED / "reference.json").exists():
        _finished(run_trial(OLD_DEFAULTS, -1, args.out, clone_run), "reference")
    for _ in range(args.trials):
        done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        if len(done) - len(_deviated()) >= TRIALS:
            print(f"the study's {TRIALS} trials are done")
            break
        trial = study.ask()
        settings = suggest(trial)
        if settings is None:
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            continue
        result = _finished(run_trial(settings, trial.number, args.out, clone_run), f"trial{trial.number:03d}")
        study.tell(trial, result["objective"])


def _deviated() -> list[Path]:
    """The trials (and the reference) that broke the protocol: their JSON, kept as ``NAME.deviated.json``."""
    return sorted(CARRIED.glob("trial*.deviated.json"))


def rerun_deviated(study) -> None:
    """Enqueue once more the settings of every deviated trial not enqueued again yet (``rerun_of`` in the new
    trial's user attributes says which one it stands for)."""
    again = {t.user_attrs.get("rerun_of") for t in study.trials}
    for path in _deviated():
        name = path.name.split(".")[0]
        if name not in again:
            result = json.loads(path.read_text())
            study.enqueue_trial(result["settings"], user_attrs={"rerun_of": name})


def _finished(result: dict[str, Any], name: str) -> dict[str, Any]:
    result["objective"] = objective(result)
    write_json(CARRIED / f"{name}.json", result)
    print(f"{name}: objective {result['objective']:.3f} {result['settings']}", flush=True)
    return result


def case_table(args) -> None:
    results = [json.loads(p.read_text()) for p in sorted(CARRIED.glob("*.json")) if ".deviated" not in p.name]
    for r in sorted(results, key=lambda r: -r["objective"]):
        speeds = {k: run["env_steps"] / run["seconds"] for k, run in r["runs"].items()}
        finals = {k: (run["scores"]["red"][-1] + run["scores"]["blue"][-1]) / 2 for k, run in r["runs"].items()}
        label = "old defaults" if r["number"] < 0 else f"trial {r['number']:3d}"
        print(
            f"{label}: objective {r['objective']:.3f}  {r['settings']}  "
            f"env steps/s scratch {speeds['scratch']:,.0f} clone {speeds['clone']:,.0f}  "
            f"last score scratch {finals['scratch']:.2f} clone {finals['clone']:.2f}"
        )
    tuned = [r for r in results if r["number"] >= 0]
    if tuned:
        best = max(tuned, key=lambda r: r["objective"])
        print(f"best so far: trial {best['number']} {best['settings']} ({len(tuned)} of {TRIALS} trials done)")


CASES = {"run": case_run, "table": case_table}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("case", choices=sorted(CASES))
    parser.add_argument("--trials", type=int, default=TRIALS, help="run: at most this many trials this time")
    parser.add_argument("--out", type=Path, default=Path("runs/benchmarks/tuning"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for line in carry.restore(CARRIED / "clone", args.out / "clone") if (CARRIED / "clone").exists() else []:
        print(line, flush=True)
    CASES[args.case](args)


if __name__ == "__main__":
    main()
