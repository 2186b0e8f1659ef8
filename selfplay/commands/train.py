"""``selfplay train``: turn a config into a run folder, train it, resume it."""

from __future__ import annotations

import functools
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from envs.registry import get_env
from selfplay.atomic import read_arrays
from selfplay.checkpoints import load_policy
from selfplay.config import TrainConfig
from selfplay.devices import resolve_device
from selfplay.engine import ROLLOUT_SUFFIX, Acting, Engine
from selfplay.errors import UsageError
from selfplay.exploration import Explorer
from selfplay.imitation import Imitation, check_imitation
from selfplay.league import League, PayoffTable, league_players
from selfplay.learners import CloneAnchor
from selfplay.locks import LOCK_FILES, sole_writer
from selfplay.logs import policy_logger, truncate_progress
from selfplay.mixture import Mixture, parse_members
from selfplay.paradigms import Paradigm, build_paradigm
from selfplay.policies import (
    algo_key,
    load_model,
    make_model,
    raise_action_std,
    save_model,
    skill_record,
    start_skills_from,
)
from selfplay.pool import SNAPSHOT_POOLS, OpponentPool
from selfplay.processes import optimizers_without_dynamo
from selfplay.progress import TrainingProgress
from selfplay.run import (
    RUN_FILE,
    CheckpointState,
    EngineState,
    Player,
    PolicyRecord,
    RunRecord,
    RunRef,
    checkpoint_dir,
    checkpoint_steps,
    league_dir,
    log_dir,
    progress_csv,
    remove_stale_temp,
    set_aside_damaged,
    write_checkpoint,
)
from selfplay.space_signatures import space_signature
from selfplay.updates import default_workers


def default_out(cfg: TrainConfig) -> Path:
    """``runs/ENV_PARADIGM_sSEED``: where a run goes when ``--out`` is not given.

    :param cfg: the run's config (its env, paradigm and seed name the folder)
    :return: the folder, relative to the working directory
    """
    return Path("runs") / f"{cfg.env}_{cfg.paradigm}_s{cfg.seed}"


class Plan:
    """Everything a run needs, checked before anything is written.

    :param cfg: the run's config; UsageError in one line for anything it asks that cannot run (unknown env or
        policy override, env options the game refuses, an ``--init`` run that does not fit, bad mixture members)
    :param device: the torch device of the models, resolved: ``cpu`` or ``cuda``
    """

    def __init__(self, cfg: TrainConfig, device: str = "cpu"):
        cfg.validate()
        self.device = device
        """The torch device the models live on (resolved: cpu or cuda)."""
        try:
            self.entry = get_env(cfg.env)
        except ValueError as e:
            raise UsageError(str(e)) from None
        self.cfg = cfg
        try:
            probe = self.entry.make(**cfg.env_options)
        except (TypeError, ValueError) as e:
            raise UsageError(f"env_options {cfg.env_options}: {e}") from None
        self.paradigm: Paradigm = build_paradigm(cfg, self.entry, probe)
        first = self.entry.make(**(cfg.env_options | self.paradigm.phases[0].env_options))
        self.spaces = {
            name: (first.observation_space(seat), first.action_space(seat))
            for name, seat in self.paradigm.policies.items()
        }
        unknown = sorted(set(cfg.policy_overrides) - set(self.spaces))
        if unknown:
            raise UsageError(
                f"overrides for unknown policies {unknown}; {cfg.env} {cfg.paradigm} has {sorted(self.spaces)}"
            )
        for name in self.spaces:
            cfg.ppo_for(name).check_fits(self.spaces[name][0], f"policy {name}")
            cfg.ppo_for(name).check_actions(self.spaces[name][1], f"policy {name}")
        self.policy_records = {name: self._record(name, seat) for name, seat in self.paradigm.policies.items()}
        if self.paradigm.name == "imitate":
            check_imitation(cfg, self.entry, probe, {name: cfg.ppo_for(name) for name in self.spaces})
        self.init = self._check_init(cfg.init) if cfg.init else None
        self.mixture: tuple[Player, ...] = ()
        """The opponent strategies of ``pool = "mixture"``, checked against the game."""
        if cfg.pool == "mixture":
            self.mixture = parse_members(cfg.pool_mixture, self.entry, probe)

    def _record(self, name: str, seat: str) -> PolicyRecord:
        ppo = self.cfg.ppo_for(name)
        return PolicyRecord(
            seat=seat,
            role=self.entry.role(seat),
            frozen=name in self.paradigm.frozen,
            algo=algo_key(ppo),
            observation_space=space_signature(self.spaces[name][0]),
            action_space=space_signature(self.spaces[name][1]),
            net_arch=list(ppo.net_arch),
            activation=ppo.activation,
            policy_class=ppo.policy,
            frame_stack=ppo.frame_stack,
            lstm_hidden_size=ppo.lstm_hidden_size if ppo.recurrent else None,
            context_window=ppo.context_window if ppo.losi else None,
            losi_prototypes=ppo.losi_prototypes if ppo.losi else None,
            context_encoder=ppo.context_encoder if ppo.losi else None,
            **(skill_record(ppo) if ppo.skilled else {}),
        )

    def _check_init(self, text: str) -> dict[str, Any]:
        ref = RunRef.parse(text)
        info, step = ref.resolve()
        if info.env_id != self.entry.env_id:
            raise UsageError(f"--init {ref.run_dir} is from env {info.env_id}, this run is {self.entry.env_id}")
        sources = init_sources(info.policies, self.policy_records, f"--init {ref.run_dir}")
        return {"run": str(ref.run_dir), "step": step, "policies": sources, "paradigm": info.paradigm}

    @property
    def from_clone(self) -> bool:
        """Whether the run starts from an imitation run (a clone): then it keeps the clone's reward scaling and
        pays the KL towards it (``ppo.clone_kl``)."""
        return self.init is not None and self.init.get("paradigm") == "imitate"


def init_sources(theirs: dict[str, PolicyRecord], mine: dict[str, PolicyRecord], where: str) -> dict[str, str]:
    """Which of ``theirs`` starts each of ``mine``: the same name, else the same role (sct's red_descender ->
    selfplay's descender); UsageError (starting with ``where``) unless spaces and network match.

    :param theirs: the source run's policies, name -> record
    :param mine: the new run's policies, name -> record
    :param where: what the error messages name, e.g. ``--init runs/lander_foundation_s0``
    :return: each of ``mine``'s names -> the name in ``theirs`` it starts from
    """
    sources: dict[str, str] = {}
    for name, record in mine.items():
        source = name if name in theirs else next((p for p, r in theirs.items() if r.role == record.role), None)
        if source is None:
            raise UsageError(f"{where} has no policy for {name} (role {record.role})")
        for key in ("observation_space", "action_space"):
            if getattr(theirs[source], key) != getattr(record, key):
                raise UsageError(f"{where}: policy {source} has another {key.replace('_', ' ')} than {name}")
        if theirs[source].network() != record.network() and not _widens(theirs[source], record):
            raise UsageError(f"{where}: policy {source} has another network than {name}")
        sources[name] = source
    return sources


def _widens(theirs: PolicyRecord, mine: PolicyRecord) -> bool:
    """Whether ``mine``, a SkillPolicy, starts from ``theirs``, an MlpPolicy of the same hidden layers
    (:func:`~selfplay.policies.start_skills_from`)."""
    same = (list(theirs.net_arch), theirs.activation) == (list(mine.net_arch), mine.activation)
    return same and theirs.policy_class == "MlpPolicy" and mine.policy_class == "SkillPolicy"


@dataclass
class _Start:
    """A run ready to train: its plan and folder, run.json, and the models and state it starts from."""

    plan: Plan
    run_dir: Path
    info: RunRecord
    models: dict
    state: EngineState
    scalers: dict
    opponents: dict[str, Any]
    """The opponent pool's, the mixture's and the league's saved state (``state.json``'s "pool", "mixture",
    "league")."""
    rollouts: dict[str, Any]
    """Each learner's rollout in progress at the checkpoint resumed (``Engine.rollouts``)."""


def train(
    cfg: TrainConfig | None = None,
    out: Path | None = None,
    resume: Path | None = None,
    force: bool = False,
    progress: bool = True,
    hooks: dict[str, list] | None = None,
    device: str = "auto",
    workers: int | None = None,
) -> Path:
    """Train a new run into ``out``, or continue the run folder ``resume``. Returns the run folder.

    Neither ``device`` nor ``workers`` changes what a run learns.

    :param cfg: the new run's config; ignored with ``resume`` (the run folder's own config is used)
    :param out: the new run's folder, missing or empty; None: :func:`default_out`. A folder that already holds
        this very config is reused when finished and resumed when not
    :param resume: a run folder to continue from its newest intact checkpoint; a finished run is returned as is
    :param force: replace a run of another config (or retrain this one) in ``out``; never replaces a folder that
        holds no run
    :param progress: show a progress bar
    :param hooks: engine hook list name -> callables appended to it, e.g. ``{"on_step": [fn]}``, each ``fn``
        called with the engine after every env step
    :param device: ``auto``, ``cpu`` or ``cuda`` (:func:`~selfplay.devices.resolve_device`)
    :param workers: processes that train the PPO updates, at least 1 (None:
        :func:`~selfplay.updates.default_workers`)
    """
    device = resolve_device(device)
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    optimizers_without_dynamo()  # the models' optimizers are built here; only an update needs torch._dynamo
    if resume is not None:
        run_dir = Path(resume)
        RunRecord.load(run_dir)  # not a run: refused before anything is written, a lock file included
    else:
        assert cfg is not None
        plan = Plan(cfg, device)
        run_dir = Path(out) if out is not None else default_out(cfg)
        if run_dir.exists() and not run_dir.is_dir():
            raise UsageError(f"--out {run_dir} is a file; give a folder for the run")
    with sole_writer(run_dir, "run"):  # a second process on this run folder is refused, naming this one
        if resume is not None:
            start = _resumed(run_dir, device)
            if start is None:  # nothing left to train
                return run_dir
        else:
            assert cfg is not None
            if not force and holds_config(run_dir, cfg):  # the same command again: reuse or continue its run
                if RunRecord.load(run_dir).status == "finished":
                    print(
                        f"{run_dir} already holds this run, finished at {cfg.timesteps} env steps; reusing it "
                        "(--force retrains it)"
                    )
                    return run_dir
                print(f"{run_dir} holds this run, unfinished; resuming it", file=sys.stderr)
                return train(resume=run_dir, progress=progress, hooks=hooks, device=device, workers=workers)
            start = _fresh(plan, run_dir, force)
        _run(start, progress, hooks, device, workers)
    return start.run_dir


def _run(start: _Start, progress: bool, hooks: dict[str, list] | None, device: str, workers: int | None) -> None:
    """Train the run ``start`` holds from where it is to its end."""
    cfg, plan, models = start.plan.cfg, start.plan, start.models
    for name, model in models.items():
        if name not in plan.paradigm.frozen:
            model.set_logger(policy_logger(log_dir(start.run_dir, name)))
    engine: Engine | Imitation
    if plan.paradigm.name == "imitate":
        engine = Imitation(plan, models, start.state, start.run_dir, _checkpoint_saver(start), start.scalers)
    else:
        engine = _engine(start, _opponent_pool(start), _mixture(start), _checkpoint_saver(start))
        learning = len(models) - len(plan.paradigm.frozen)
        engine.workers = workers if workers is not None else default_workers(learning, device)
    for key, fns in (hooks or {}).items():
        getattr(engine, key).extend(fns)

    with TrainingProgress(engine, cfg.timesteps, enabled=progress) as bar:
        engine.on_step.append(bar.update)
        engine.run()
    for name, model in models.items():
        if name not in plan.paradigm.frozen:
            model.logger.close()


def _resumed(run_dir: Path, device: str) -> _Start | None:
    """The run at ``run_dir`` from its newest intact checkpoint; None if it is finished (run.json repaired if so)."""
    info = RunRecord.load(run_dir)
    cfg = info.train_config()
    if info.status == "finished":
        print(f"{run_dir} already finished at {cfg.timesteps} env steps; nothing to do")
        return None
    plan = Plan(cfg, device)
    for tmp in remove_stale_temp(run_dir):
        print(f"removed {tmp}, the temp folder of a killed writer", file=sys.stderr)
    models, state, scalers, opponents, rollouts = _models_and_state(plan, run_dir, True)  # may refuse: no change
    info.checkpoints = checkpoint_steps(run_dir)
    if state.env_steps >= cfg.timesteps:  # killed after the final checkpoint, before run.json said so
        info.status = "finished"
        info.save(run_dir)
        print(
            f"{run_dir}: its final checkpoint {state.env_steps} is on disk; run.json repaired to finished",
            file=sys.stderr,
        )
        return None
    return _Start(plan, run_dir, info, models, state, scalers, opponents, rollouts)


def _fresh(plan: Plan, run_dir: Path, force: bool) -> _Start:
    """A new run: its models first (which may refuse, before anything is written), then its folder and run.json."""
    cfg = plan.cfg
    _check_out(run_dir, force)
    models, state, scalers, opponents, rollouts = _models_and_state(plan, run_dir, False)  # may refuse: nothing written
    if plan.from_clone:
        scalers = clone_scalers(plan)
    if force and (run_dir / RUN_FILE).exists():
        for path in run_dir.iterdir():  # everything but this process's lock
            if path.name not in LOCK_FILES:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"cannot create --out {run_dir}: {e.strerror}") from None
    info = RunRecord.new(
        env=cfg.env,
        env_id=plan.entry.env_id,
        paradigm=cfg.paradigm,
        config=cfg.to_dict(),
        schedule=plan.paradigm.to_dict(),
        policies=plan.policy_records,
        players=plan.paradigm.players,
        init=plan.init,
    )
    info.save(run_dir)
    return _Start(plan, run_dir, info, models, state, scalers, opponents, rollouts)


def _checkpoint_saver(start: _Start) -> Callable[[Any], None]:
    """The engine's ``save_checkpoint``: the models and engine state (and an imitation run's dataset), then
    run.json's checkpoints and status."""
    run_dir, info, timesteps = start.run_dir, start.info, start.plan.cfg.timesteps

    def save(engine: Engine | Imitation) -> None:
        files: dict[str, Callable[[Path], None]] = {
            f"{name}.zip": functools.partial(save_model, m) for name, m in engine.models.items()
        }
        files |= engine.checkpoint_files()
        write_checkpoint(run_dir, engine.state.env_steps, files, engine.snapshot_state())
        info.checkpoints = checkpoint_steps(run_dir)
        if engine.state.env_steps >= timesteps:
            info.status = "finished"
        info.save(run_dir)

    return save


def clone_scalers(plan: Plan) -> dict[str, dict]:
    """The reward scaler statistics the clones' value heads were fitted under, for the policies they start.

    :param plan: a run that starts from an imitation run (``plan.init`` set)
    :return: this run's policy name -> the scaler state of the clone policy it starts from (those that have one)
    """
    assert plan.init is not None
    theirs = CheckpointState.load(checkpoint_dir(Path(plan.init["run"]), plan.init["step"])).reward_scalers
    return {name: theirs[source] for name, source in plan.init["policies"].items() if source in theirs}


def clone_anchors(plan: Plan, device: str) -> dict[str, Any]:
    """Each learner's clone (a frozen copy of the --init policy it starts from, loaded safely) with its KL weight
    schedule (``ppo.clone_kl``), for runs that start from an imitation run.

    :param plan: the run; empty unless it starts from a clone (:attr:`Plan.from_clone`), and learners without a
        KL weight get none
    :param device: the torch device the clones are loaded onto
    :return: learner name -> its :class:`~selfplay.learners.CloneAnchor`
    """

    if not plan.from_clone:
        return {}
    assert plan.init is not None
    info = RunRecord.load(plan.init["run"])
    folder = checkpoint_dir(Path(plan.init["run"]), plan.init["step"])
    anchors = {}
    for name, source in plan.init["policies"].items():
        ppo = plan.cfg.ppo_for(name)
        if name in plan.paradigm.frozen or not (ppo.clone_kl or ppo.clone_kl_end):
            continue
        policy = load_policy(folder / f"{source}.zip", info.policies[source]).to(device)
        raise_action_std(policy, ppo.clone_std_floor)  # the std its learner starts from (_fresh_models)
        for p in policy.parameters():
            p.requires_grad_(False)
        anchors[name] = CloneAnchor(policy, ppo.clone_kl, ppo.clone_kl_end, ppo.clone_kl_steps)
    return anchors


def explorers(plan: Plan) -> dict[str, Explorer]:
    """Each learner's exploration schedules and counts, for policies whose settings explore or schedule the entropy
    coefficient (:mod:`selfplay.exploration`).

    :param plan: the run; frozen policies and plain PPO ones get none
    :return: learner name -> its :class:`~selfplay.exploration.Explorer`
    """
    found = {}
    for name, (_, action_space) in plan.spaces.items():
        ppo = plan.cfg.ppo_for(name)
        if name not in plan.paradigm.frozen and (ppo.explores or ppo.exploration_steps > 0):
            found[name] = Explorer(ppo, action_space)
    return found


def _opponent_pool(start: _Start) -> OpponentPool | None:
    """The pool of past opponents, for paradigms that play snapshots or keep an anchor (none for ``latest``)."""
    cfg, slots = start.plan.cfg, [sl for ph in start.plan.paradigm.phases for sl in ph.slots]
    uses_snapshots = any(sl.snapshot_seats() for sl in slots)
    anchored = any(sl.pool_drivers for sl in slots)  # fot: the frozen team stays a candidate
    if not (uses_snapshots or anchored) or cfg.pool not in SNAPSHOT_POOLS:
        return None
    pool = OpponentPool(
        cfg.pool,
        start.run_dir / "pool",
        cfg.pool_save_steps,
        cfg.pool_swap_steps,
        cfg.pool_window,
        cfg.pool_latest_ratio,
        cfg.pool_recent_fraction,
        anchor=anchored,
    )
    if "pool" in start.opponents:
        pool.restore(start.opponents["pool"])
    return pool


def _league(start: _Start) -> League | None:
    """A league run's league: new (every player's starting weights kept, the main agents its first members) or as
    the checkpoint resumed left it."""
    cfg, paradigm = start.plan.cfg, start.plan.paradigm
    if paradigm.name != "league":
        return None
    league = League(
        league_dir(start.run_dir),
        tuple(next(iter(paradigm.players.values()))),
        league_players(cfg),
        threshold=cfg.league_threshold,
        min_steps=cfg.league_min_steps,
        max_steps=cfg.league_max_steps,
        reset_probability=cfg.league_reset_probability,
        payoff=PayoffTable(cfg.league_decay),
    )
    if "league" in start.opponents:
        league.restore(start.opponents["league"])
    else:
        league.start(start.models)
    return league


def _mixture(start: _Start) -> Mixture | None:
    """The mixture of opponent strategies (``pool = "mixture"``), with its scores from the checkpoint resumed."""
    if not start.plan.mixture:
        return None

    cfg = start.plan.cfg
    mixture = Mixture(start.plan.mixture, cfg.n_envs, cfg.seed, cfg.pool_mixture_weights)
    mixture.restore(start.opponents.get("mixture", {}))
    return mixture


def _mixture_policies(plan: Plan, device: str) -> dict[tuple[str, str], Acting]:
    """Every checkpoint member's policy for each role, loaded once (safely) for every seat and slot."""

    loaded = {}
    for member in plan.mixture:
        if not member.run:  # default or scripted
            continue
        info = RunRecord.load(member.run)
        for role, name in member.policies.items():
            record = info.policies[name]
            loaded[member.id, role] = Acting(load_policy(member.zip_for(role), record).to(device), record.steps_seen)
    return loaded


def _engine(
    start: _Start, pool: OpponentPool | None, mixture: Mixture | None, save: Callable[[Engine], None]
) -> Engine:
    cfg, models, state = start.plan.cfg, start.models, start.state
    return Engine(
        env_name=cfg.env,
        paradigm=start.plan.paradigm,
        models=models,
        n_envs=cfg.n_envs,
        seed=cfg.seed,
        env_options=dict(cfg.env_options),
        vec=cfg.vec,
        state=state,
        normalize_reward={name: cfg.ppo_for(name).normalize_reward for name in models},
        scaler_states=start.scalers,
        rollouts=start.rollouts,
        pool=pool,
        league=_league(start),
        mixture=mixture,
        mixture_policies=_mixture_policies(start.plan, device=start.plan.device) if mixture is not None else {},
        frame_stacks={name: cfg.ppo_for(name).steps_seen for name in models},
        anchors=clone_anchors(start.plan, start.plan.device),
        explorers=explorers(start.plan),
        checkpoint_steps=[s for s in cfg.checkpoint_steps() if s > state.env_steps or state.env_steps == 0],
        save_checkpoint=save,
    )


def _models_and_state(plan: Plan, run_dir: Path, resuming: bool):
    # First the run's torch threads, before any model is built or loaded: MKL's QR, behind the orthogonal
    # initialisation of layers of 64 units and more, returns other bits with other thread counts, and a process's
    # default (all cores locally, OMP_NUM_THREADS=1 in a Ray worker) would make the weights depend on where it runs.
    torch.set_num_threads(plan.cfg.torch_threads)
    if resuming:
        steps = checkpoint_steps(run_dir)
        if not steps:  # killed before the step-0 checkpoint: start over
            return _fresh_models(plan), EngineState(), {}, {}, {}
        damaged: dict[int, str] = {}
        for step in reversed(steps):
            try:
                models, saved, arrays = _load_checkpoint(plan, checkpoint_dir(run_dir, step))
                break
            except Exception as e:  # noqa: BLE001 - whatever the zip or state.json holds, the checkpoint is damaged
                damaged[step] = f"{type(e).__name__}: {e}".splitlines()[0]
        else:
            raise UsageError(
                f"--resume {run_dir}: no checkpoint is intact ({', '.join(f'{s}: {m}' for s, m in damaged.items())})"
            )
        for bad, why in damaged.items():  # newer than the one resumed: set aside so training writes them again
            target = set_aside_damaged(run_dir, bad)
            print(f"checkpoint {bad} of {run_dir} is damaged ({why}); moved to {target}", file=sys.stderr)
        if damaged:
            print(f"resuming {run_dir} from checkpoint {step}, the newest intact one", file=sys.stderr)
        opponents = {
            key: value
            for key, value in (("pool", saved.pool), ("mixture", saved.mixture), ("league", saved.league))
            if value is not None
        }
        counters = saved.learners or {}
        rollouts = {name: (arrays[name], counters[name]) for name in arrays if name in counters}
        for name in models:
            truncate_progress(progress_csv(run_dir, name), saved.progress.env_steps)
        return models, saved.progress, saved.reward_scalers, opponents, rollouts
    return _fresh_models(plan), EngineState(), {}, {}, {}


def _load_checkpoint(plan: Plan, folder: Path) -> tuple[dict, CheckpointState, dict]:
    """The models, the state and each learner's rollout arrays saved in one checkpoint folder; raises if any file
    is damaged."""
    cfg = plan.cfg
    saved = CheckpointState.load(folder)
    models = {
        name: load_model(folder / f"{name}.zip", cfg.ppo_for(name), *plan.spaces[name], cfg.n_envs, plan.device)
        for name in plan.paradigm.policies
    }
    arrays = {path.name: read_arrays(path) for path in folder.glob("*.npz")}  # every array file must read
    rollouts = {
        name: arrays[name + ROLLOUT_SUFFIX] for name in plan.paradigm.policies if name + ROLLOUT_SUFFIX in arrays
    }
    return models, saved, rollouts


def holds_config(run_dir: Path, cfg: TrainConfig) -> bool:
    """Whether ``run_dir`` holds a run of exactly this config (finished or not).

    :param run_dir: a folder, possibly missing; an unreadable ``run.json`` counts as another config
    :param cfg: the config to compare with the run's, field by field
    """
    if not (run_dir / RUN_FILE).is_file():
        return False
    try:
        return RunRecord.load(run_dir).train_config() == cfg
    except (UsageError, KeyError, TypeError, ValueError):  # unreadable or from another version: not the same
        return False


def _check_out(run_dir: Path, force: bool) -> None:
    """A new run goes into a missing or empty folder; ``force`` may replace a run folder, never anything else."""
    if run_dir.exists() and not run_dir.is_dir():
        raise UsageError(f"--out {run_dir} is a file; give a folder for the run")
    if (run_dir / RUN_FILE).exists():
        if not force:
            raise UsageError(
                f"{run_dir} already holds a run of another config; use --resume {run_dir} to continue it "
                "or --force to replace it"
            )
    elif run_dir.exists():
        unfinished = set(run_dir.glob(f".{RUN_FILE}.*"))  # the temp run.json of a run killed as it started
        if any(p not in unfinished and p.name not in LOCK_FILES for p in run_dir.iterdir()):
            raise UsageError(f"{run_dir} is not empty and holds no selfplay run; choose another --out")
        for leftover in unfinished:
            leftover.unlink(missing_ok=True)


def _fresh_models(plan: Plan) -> dict:
    cfg = plan.cfg
    models = {}
    for i, (name, (obs_space, act_space)) in enumerate(plan.spaces.items()):
        seed = cfg.seed * 1000 + i
        models[name] = make_model(cfg.ppo_for(name), obs_space, act_space, cfg.n_envs, seed, plan.device)
    if plan.init:
        src = Path(plan.init["run"])
        folder = checkpoint_dir(src, plan.init["step"])
        records = RunRecord.load(src).policies
        for name, source in plan.init["policies"].items():
            path = folder / f"{source}.zip"
            try:
                if _widens(records[source], plan.policy_records[name]):
                    start_skills_from(models[name], path, plan.device)
                else:
                    models[name].set_parameters(str(path), exact_match=True, device=plan.device)
            except Exception as e:  # noqa: BLE001 - any load failure is the checkpoint's fault
                raise UsageError(f"--init: cannot load {path}: {type(e).__name__}: {e}") from None
            if plan.from_clone:
                raise_action_std(models[name].policy, cfg.ppo_for(name).clone_std_floor)
    return models
