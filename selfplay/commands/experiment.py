"""``selfplay experiment FILE.toml``: a paradigm comparison over seeds, in one command.

The file names the game, the seeds, the per-run budget and one *arm* per
compared training config (``experiments/quickstart.toml`` is a small example)::

    env = "lander"
    seeds = [0, 1, 2]
    timesteps = 50000        # each run's budget, unless its arm sets its own
    preset = "seed004"       # optional: selfplay.config.PRESETS, under every table below
    out = "runs/experiments/NAME"    # optional; default runs/experiments/FILE_STEM

    [train]                  # TrainConfig keys for every arm ([train.ppo], [train.env_options], ...)
    [arms.foundation]        # an arm: paradigm = ..., any TrainConfig key, its own preset
    paradigm = "foundation"
    [arms.sct]
    paradigm = "sct"
    init = "foundation"      # each seed starts from the foundation run of the same seed (ARM or ARM@STEP)
    [tournament]             # TournamentConfig keys: checkpoints (default all), anchors, seeds, ...
    [study]                  # the pre-registration: hypothesis, primary_metric, tuning_seeds (none may be a
                             # reported seed unless tuning_seeds_overlap = true), written before the study runs

Every (arm, seed) run trains into ``OUT/ARM_sSEED`` (``--jobs`` at a time,
an arm after the arm it starts from); a finished run is skipped and an
unfinished one resumes from its last checkpoint, so a killed experiment run
again finishes the work without redoing any. Then one tournament rates every
checkpoint of every run (``OUT/tournament``, reusing its played games), and
``OUT/report`` compares the arms with the seed as the unit
(:mod:`selfplay.commands.reports.seeds`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing as mp
import os
import queue as queues
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from envs.defaults import DEFAULT_ENV
from envs.registry import get_env
from selfplay.cluster import RayExecutor, check_backend, connected, require_ray, task_result
from selfplay.commands.train import Plan, holds_config, init_sources, train
from selfplay.config import TrainConfig, apply_preset, merge_tables, read_toml
from selfplay.errors import UsageError
from selfplay.locks import sole_writer
from selfplay.paradigms import check_scripted, playable_scripted
from selfplay.processes import worker_context
from selfplay.progress import UPDATE_EVERY, RunsProgress
from selfplay.run import RUN_FILE, RunRecord, scripted_player
from tournaments.tournament import TournamentConfig, run_tournament

EXPERIMENT_KEYS = {"env", "seeds", "timesteps", "preset", "out", "train", "arms", "tournament", "study"}
ARM_KEYS = {"init", "preset"}
"""Keys of an arm that are not TrainConfig keys."""
TOURNAMENT_DEFAULTS: dict[str, Any] = {"checkpoints": "all", "seeds": 2, "learning_only": True, "anchor_seeds": 10}
"""An experiment's tournament rates every checkpoint (its curves over training) of the sides that learned,
2 seeds per pairing, and plays each final checkpoint against each anchor on 10 seeds (20 games, what the
report's anchor verdicts need: :data:`selfplay.commands.reports.experiment.ANCHOR_GAMES`)."""
LOG_FILE = "experiment.jsonl"
"""One line per run started, resumed, finished or found finished: the experiment's own history."""


@dataclass(frozen=True)
class Study:
    """A study's pre-registration (the experiment file's ``[study]`` table), printed by its report."""

    hypothesis: str = ""
    """What the study expects to find, in a sentence, stated before it runs."""
    primary_metric: str = ""
    """The one figure the verdict rests on (e.g. "sct vs fot head-to-head win rate")."""
    tuning_seeds: tuple[int, ...] = ()
    """Seeds any setting of the study was tuned on; the reported seeds (``seeds``) must not include them."""
    tuning_seeds_overlap: bool = False
    """Allow reported seeds among the tuning seeds (the report then says the verdict is not clean)."""

    def overlap(self, seeds: tuple[int, ...]) -> list[int]:
        """The reported ``seeds`` that are also tuning seeds (a study should report none).

        :param seeds: the experiment's reported seeds (its ``seeds`` key)
        :return: the shared seeds, sorted; empty for a clean study
        """
        return sorted(set(self.tuning_seeds) & set(seeds))


@dataclass(frozen=True)
class Arm:
    """One compared training config; its run for each seed is ``OUT/NAME_sSEED``."""

    name: str
    train: TrainConfig
    """The arm's config at seed 0 and without ``init`` (set per run)."""
    init: str = ""
    """Another arm, ``ARM`` or ``ARM@STEP``: each of this arm's runs starts from that arm's run of its seed."""


@dataclass(frozen=True)
class RunSpec:
    """One run of an experiment: its arm, seed, folder and config, and the run it starts from."""

    arm: str
    seed: int
    out: Path
    cfg: TrainConfig
    after: Path | None = None
    """The run this one starts from (it trains first)."""
    offset: int = 0
    """Env steps trained before this run's step 0: those of the runs it starts from, down the init chain."""

    @property
    def name(self) -> str:
        """The run's folder name (``ARM_sSEED``)."""
        return self.out.name


@dataclass(frozen=True)
class ExperimentConfig:
    """An experiment file: the arms compared, the seeds, the tournament and report settings, and the study's pre-
    registration."""

    file: Path
    env: str
    seeds: tuple[int, ...]
    arms: tuple[Arm, ...]
    out: Path
    tournament: dict[str, Any] = field(default_factory=dict)
    """TournamentConfig fields (not runs and out, which the experiment sets)."""
    study: Study = field(default_factory=Study)

    def runs(self) -> list[RunSpec]:
        """Every (arm, seed) run, each after the run it starts from."""
        specs: dict[tuple[str, int], RunSpec] = {}
        for arm in _dependency_order(self.arms):
            for seed in self.seeds:
                after, init, offset = None, "", 0
                if arm.init:
                    source, sep, step = arm.init.partition("@")
                    parent = specs[(source, seed)]
                    after, init = parent.out, str(parent.out) + sep + step
                    offset = parent.offset + (int(step) if step else parent.cfg.timesteps)
                cfg = dataclasses.replace(arm.train, seed=seed, init=init)
                specs[(arm.name, seed)] = RunSpec(arm.name, seed, self.out / f"{arm.name}_s{seed}", cfg, after, offset)
        return list(specs.values())


def _dependency_order(arms: tuple[Arm, ...]) -> list[Arm]:
    """``arms`` with every arm after the arm it starts from (load_experiment refused cycles)."""
    by_name, ordered, placed = {a.name: a for a in arms}, [], set()

    def place(arm: Arm) -> None:
        if arm.name in placed:
            return
        if arm.init:
            place(by_name[arm.init.partition("@")[0]])
        placed.add(arm.name)
        ordered.append(arm)

    for arm in arms:
        place(arm)
    return ordered


# --- the file -------------------------------------------------------------------------------------------------


def load_experiment(path: Path) -> ExperimentConfig:
    """The experiment in ``path``, every key checked; UsageError naming the file and the key.

    :param path: the experiment's TOML file; its stem names the default out folder ``runs/experiments/STEM``
    """
    data = read_toml(path, "experiment file")

    def fail(key: str, why: str) -> UsageError:
        return UsageError(f"{path}: {key}: {why}")

    unknown = sorted(set(data) - EXPERIMENT_KEYS)
    if unknown:
        raise fail(unknown[0], f"unknown key; valid: {', '.join(sorted(EXPERIMENT_KEYS))}")
    env = data.get("env", DEFAULT_ENV)

    try:
        get_env(env)
    except ValueError as e:
        raise fail("env", str(e)) from None
    seeds = data.get("seeds")
    if not isinstance(seeds, list) or not seeds:
        raise fail("seeds", "needs a non-empty list of seeds, e.g. seeds = [0, 1, 2]")
    if not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds) or len(set(seeds)) < len(seeds):
        raise fail("seeds", f"needs distinct integers, got {seeds}")
    arms_data = data.get("arms")
    if not isinstance(arms_data, dict) or not arms_data:
        raise fail("arms", "needs at least one [arms.NAME] table with a paradigm")
    out = Path(data.get("out", Path("runs") / "experiments" / path.stem))
    arms = tuple(_arm(path, name, table, data, env) for name, table in arms_data.items())
    _check_defaults(path, arms)
    _check_inits(path, arms)
    return ExperimentConfig(
        file=path,
        env=env,
        seeds=tuple(seeds),
        arms=arms,
        out=out,
        tournament=_tournament_table(path, data.get("tournament", {}), env, arms[0].train.env_options),
        study=_study_table(path, data.get("study", {}), tuple(seeds)),
    )


def _arm(path: Path, name: str, table: Any, data: dict[str, Any], env: str) -> Arm:

    key = f"arms.{name}"
    if not isinstance(table, dict):
        raise UsageError(f"{path}: {key}: must be a table ([{key}])")
    if not name.replace("-", "").replace("_", "").isalnum():
        raise UsageError(f"{path}: {key}: an arm's name names its run folders: letters, digits, - and _ only")
    own = {k: v for k, v in table.items() if k not in ARM_KEYS}
    for where in ("seed", "init", "env"):
        if where in own:
            raise UsageError(f"{path}: {key}.{where}: set by the experiment (seeds, init = ARM, env), not per arm")
    merged = merge_tables(dict(data.get("train", {})), own)
    merged |= {"env": env, "timesteps": own.get("timesteps", data.get("timesteps", merged.get("timesteps", 50_000)))}
    preset = table.get("preset", data.get("preset"))
    if "policies" in merged:
        merged["policy_overrides"] = merged.pop("policies")
    try:
        if preset:
            merged = apply_preset(merged, preset, flag="preset")
        cfg = TrainConfig.from_dict(merged)
        Plan(cfg)  # every check a training makes before it writes anything
    except UsageError as e:
        raise UsageError(f"{path}: {key}: {e}") from None
    return Arm(name, cfg, str(table.get("init", "")))


def _check_defaults(path: Path, arms: tuple[Arm, ...]) -> None:
    """Every arm takes its unset settings from one set of defaults: runs of two sets are not one comparison."""
    first = arms[0]
    for arm in arms[1:]:
        if arm.train.defaults != first.train.defaults:
            raise UsageError(
                f"{path}: arms.{arm.name}.defaults: {arm.train.defaults!r}, where arms.{first.name} takes "
                f"{first.train.defaults!r}; one comparison takes one set of defaults (set [train] defaults once)"
            )


def _check_inits(path: Path, arms: tuple[Arm, ...]) -> None:
    """Every ``init`` names another arm of the file, no chain loops, and the networks fit."""

    by_name = {a.name: a for a in arms}
    for arm in arms:
        if not arm.init:
            continue
        source, _, step = arm.init.partition("@")
        key = f"{path}: arms.{arm.name}.init"
        if source not in by_name:
            raise UsageError(f"{key}: no arm {source!r} in the file (arms: {', '.join(by_name)})")
        if step and not step.isdigit():
            raise UsageError(f"{key}: expected ARM or ARM@STEP, got {arm.init!r}")
        seen, at = {arm.name}, source
        while by_name[at].init:
            at = by_name[at].init.partition("@")[0]
            if at in seen:
                raise UsageError(f"{key}: the init chain loops back to {at!r}")
            seen.add(at)
        theirs, mine = Plan(by_name[source].train).policy_records, Plan(arm.train).policy_records
        init_sources(theirs, mine, f"{key}: arm {source!r}")


def _tournament_table(path: Path, table: Any, env: str, env_options: dict[str, Any]) -> dict[str, Any]:
    """The tournament's settings; the anchors (default: every scripted player that can play these games) are
    checked against the first arm's game."""

    if not isinstance(table, dict):
        raise UsageError(f"{path}: tournament: must be a table ([tournament])")
    names = {f.name for f in dataclasses.fields(TournamentConfig)} - {"runs", "out"}
    unknown = sorted(set(table) - names)
    if unknown:
        raise UsageError(f"{path}: tournament.{unknown[0]}: unknown key; valid: {', '.join(sorted(names))}")

    entry = get_env(env)
    game = entry.make(**env_options)
    values = TOURNAMENT_DEFAULTS | {"anchors": tuple(playable_scripted(entry, game, entry.scripted)[0])} | dict(table)
    values["anchors"] = tuple(values["anchors"])
    for name in values["anchors"]:
        try:
            scripted_player(name)
            check_scripted(entry, game, name)
        except UsageError as e:
            raise UsageError(f"{path}: tournament.anchors: {e}") from None
    if values.get("anchor") is not None:
        values["anchor"] = tuple(values["anchor"])
    try:
        TournamentConfig(runs=(), **values).validate()
    except (UsageError, TypeError) as e:
        raise UsageError(f"{path}: tournament: {e}") from None
    return values


def _study_table(path: Path, table: Any, seeds: tuple[int, ...]) -> Study:
    """The ``[study]`` table; UsageError for an unknown key, a wrong type, or tuning seeds among the reported ones."""
    names = {f.name for f in dataclasses.fields(Study)}
    if not isinstance(table, dict) or set(table) - names:
        bad = sorted(set(table) - names)[0] if isinstance(table, dict) else "study"
        raise UsageError(f"{path}: study.{bad}: unknown key; valid: {', '.join(sorted(names))}")
    for key in ("hypothesis", "primary_metric"):
        if not isinstance(table.get(key, ""), str):
            raise UsageError(f"{path}: study.{key}: needs a string")
    tuning = table.get("tuning_seeds", [])
    if not isinstance(tuning, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in tuning):
        raise UsageError(f"{path}: study.tuning_seeds: needs a list of integers, got {tuning!r}")
    if not isinstance(table.get("tuning_seeds_overlap", False), bool):
        raise UsageError(f"{path}: study.tuning_seeds_overlap: needs true or false")
    study = Study(**(table | {"tuning_seeds": tuple(tuning)}))
    shared = study.overlap(seeds)
    if shared and not study.tuning_seeds_overlap:
        raise UsageError(
            f"{path}: study: the reported seeds {shared} are tuning seeds too; report other seeds, or set "
            "study.tuning_seeds_overlap = true to report them anyway (the report will say so)"
        )
    return study


# --- running it -----------------------------------------------------------------------------------------------


def default_jobs() -> int:
    """One training per core (each with one torch thread)."""
    return max(1, len(os.sched_getaffinity(0)))


def run_experiment(
    cfg: ExperimentConfig,
    jobs: int | None = None,
    progress: bool = True,
    device: str = "cpu",
    backend: str = "local",
    address: str | None = None,
) -> Path:
    """Train what is missing, rate every checkpoint, write the report; returns the report folder.

    :param cfg: the experiment, from :func:`load_experiment`
    :param jobs: trainings at once, at least 1; None: one per core with the local backend, no limit with Ray (the
        cluster's room decides). 1 with the local backend trains the runs one by one in this process
    :param progress: show progress bars (for the trainings, then the tournament)
    :param device: torch device of the policies, ``cpu`` or ``cuda`` (already resolved, not ``auto``)
    :param backend: ``local`` (worker processes on this machine) or ``ray``: every training and every chunk of
        tournament games is then a Ray task (:mod:`selfplay.cluster`)
    :param address: the Ray cluster's address, e.g. ``10.0.0.5:6379``, with ``backend="ray"`` only; None: the one
        ``ray start`` runs on this machine, else a new local one
    """

    check_backend(backend, address)
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    specs = cfg.runs()
    for spec in specs:
        if (spec.out / RUN_FILE).exists() and not holds_config(spec.out, spec.cfg):
            raise UsageError(
                f"{spec.out} holds a run of another config than {cfg.file} arms.{spec.arm}; "
                "move it away, or give the experiment another out"
            )
    with connected(address) if backend == "ray" else contextlib.nullcontext(), sole_writer(cfg.out, "experiment"):
        done = {s.out for s in specs if _finished(s)}
        todo = [s for s in specs if s.out not in done]
        print(f"experiment {cfg.file}: {len(specs)} runs in {cfg.out}, {len(done)} finished, {len(todo)} to train")
        for spec in specs:
            if spec.out in done:
                _log(cfg.out, spec, "found finished")
        if todo:
            _train_all(cfg.out, todo, done, jobs, progress, device, backend)
        return _rate_and_report(cfg, specs, progress, device, backend)


def _finished(spec: RunSpec) -> bool:

    return (spec.out / RUN_FILE).exists() and RunRecord.load(spec.out).status == "finished"


def _log(out: Path, spec: RunSpec, event: str) -> None:
    line = json.dumps({"time": round(time.time(), 3), "run": spec.name, "arm": spec.arm, "event": event})
    with open(out / LOG_FILE, "a") as f:  # one short append per line: lines never interleave
        f.write(line + "\n")


def _train_all(
    out: Path, todo: list[RunSpec], done: set[Path], jobs: int | None, progress: bool, device: str, backend: str
) -> None:
    """Train ``todo``, ``jobs`` at a time in worker processes or Ray tasks (or here, one by one, when ``jobs`` is 1
    and the backend local). The cores go to the runs: each trains its PPO updates in its own process
    (``--workers 1``)."""
    jobs = jobs or (default_jobs() if backend == "local" else len(todo))  # Ray: the cluster's room decides
    if jobs == 1 and backend == "local":
        for i, spec in enumerate(todo, 1):
            print(f"run {i}/{len(todo)}: {spec.out}", flush=True)
            _log(out, spec, "resumed" if (spec.out / RUN_FILE).exists() else "started")
            train(spec.cfg, out=spec.out, progress=progress, device=device, workers=1)
            _log(out, spec, "finished")
        return

    with (
        RunsProgress([(s.name, s.cfg.timesteps) for s in todo], enabled=progress) as bar,
        _executor(backend, jobs, device) as (pool, queue, shipped),
    ):
        _schedule(out, todo, set(done), jobs, device, bar, pool, queue, shipped)


@contextlib.contextmanager
def _executor(backend: str, jobs: int, device: str):
    """``(pool, progress queue, whether jobs get the queue as an argument)``: ``jobs`` worker processes that
    watch this one, or Ray tasks of one CPU (and one GPU on cuda) each."""
    if backend == "ray":
        from ray.util.queue import Queue  # deferred: Ray is an optional extra

        with RayExecutor(require_ray(), device) as tasks:
            yield tasks, Queue(actor_options={"num_cpus": 0}), True
        return

    progress = worker_context().Queue()
    with job_pool(jobs, _job_started, (progress,)) as pool:
        yield pool, progress, False


def job_pool(jobs: int, initializer: Callable[..., None] | None = None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """``jobs`` worker processes for trainings (:mod:`selfplay.processes`), each ending itself when this process dies.

    A worker orphaned by a killed parent would go on training a run that the next invocation resumes too: two
    writers on one folder. So every worker watches this process (:func:`watch_parent`) before ``initializer``.

    :param jobs: worker processes.
    :param initializer: called in each worker after the watch starts, with ``initargs``.
    :param initargs: positional arguments of ``initializer``
    """
    return ProcessPoolExecutor(
        jobs, mp_context=worker_context(__name__), initializer=_watched, initargs=(initializer, initargs)
    )


def _watched(initializer: Callable[..., None] | None, initargs: tuple) -> None:
    watch_parent()
    if initializer is not None:
        initializer(*initargs)


def _schedule(
    out: Path, todo: list[RunSpec], done: set[Path], jobs: int, device: str, bar, pool, queue, shipped: bool
) -> None:

    pending: list[RunSpec] = list(todo)
    running: dict[Any, RunSpec] = {}
    try:
        while pending or running:
            for spec in [s for s in pending if s.after is None or s.after in done][: jobs - len(running)]:
                pending.remove(spec)
                _log(out, spec, "resumed" if (spec.out / RUN_FILE).exists() else "started")
                args = (spec.cfg.to_dict(), str(spec.out), device, queue if shipped else None)
                running[pool.submit(_train_job, *args)] = spec
            finished, _ = wait(running, timeout=0.5, return_when=FIRST_COMPLETED)
            _drain(queue, bar)
            for future in finished:
                spec = running.pop(future)
                task_result(future)  # a failed training stops the experiment with its error
                done.add(spec.out)
                _log(out, spec, "finished")
                bar.finish(spec.name)
    except BaseException:
        for future in running:
            future.cancel()
        raise


def _drain(queue, bar) -> None:

    with contextlib.suppress(queues.Empty):
        while True:
            name, steps = queue.get_nowait()
            bar.update(name, steps)


_PROGRESS_QUEUE = None


def _job_started(queue) -> None:
    """A worker's start: keep the progress queue."""
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = queue


def watch_parent() -> None:
    """End this worker process (exit status 1) as soon as the process that started it dies.

    The worker's OS parent is the forkserver, which outlives a killed caller while any of its workers lives; the
    caller itself is ``multiprocessing.parent_process()``, whose sentinel closes when it dies.
    """
    parent = mp.parent_process()
    assert parent is not None, "watch_parent runs in a worker process"

    def watch() -> None:
        parent.join()
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _train_job(cfg_data: dict[str, Any], out: str, device: str, queue=None) -> str:
    """One training in a worker process or Ray task; its progress goes to ``queue`` (Ray) or to the queue the
    process pool gave the worker (local)."""

    name, calls, queue = Path(out).name, [0], queue if queue is not None else _PROGRESS_QUEUE

    def report(engine) -> None:
        calls[0] += 1
        if calls[0] % UPDATE_EVERY == 0 and queue is not None:
            queue.put((name, engine.state.env_steps))

    with contextlib.redirect_stdout(sys.stderr):  # keep the experiment's own output readable
        cfg = TrainConfig.from_dict(cfg_data)
        train(cfg, out=Path(out), progress=False, device=device, workers=1, hooks={"on_step": [report]})
    return out


def _rate_and_report(cfg: ExperimentConfig, specs: list[RunSpec], progress: bool, device: str, backend: str) -> Path:
    # The report's stack (matplotlib, scipy, scikit-learn) would cost every training worker seconds at its start:
    # a Ray task or a job pool process imports this module for _train_job, and needs none of it.
    from selfplay.commands.reports.experiment import build_experiment_report  # deferred: see above

    tcfg = TournamentConfig(runs=tuple(s.out for s in specs), out=cfg.out / "tournament", **cfg.tournament)
    result = run_tournament(tcfg, progress=progress, device=device, backend=backend)  # on the connection made above
    print(f"tournament: {result.played} games played, {result.reused} reused, in {result.folder}")
    return build_experiment_report(cfg, specs, result)
