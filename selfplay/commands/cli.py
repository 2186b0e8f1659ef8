"""The ``selfplay`` command line: one ``main(argv) -> int`` dispatching to subcommands.

Only light modules are imported here, so help and usage errors answer at once; each
command imports torch, SB3 and pandas when it runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import sys
from pathlib import Path
from typing import Any

from envs.defaults import DEFAULT_ENV
from selfplay import __version__
from selfplay.cluster import BACKENDS
from selfplay.config import PPOConfig, TrainConfig, apply_preset, apply_sets, field_docs, load_toml
from selfplay.devices import DEVICE_HELP, resolve_device
from selfplay.errors import UsageError
from selfplay.paradigms import ALL_PARADIGMS

SEED_004 = 'seed 004 ("From Static to Adaptive", SCT vs FOT)'
PAPERS = (
    'Papers: seed 002 is "Emergent Autonomous Racing via Multi-Agent Proximal Policy Optimization" '
    '(Elo ratings); seed 004 is "From Static to Adaptive: A Performance and Representational Analysis of '
    'Competitive MARL Training Paradigms" (SCT vs FOT). See docs/references.md.'
)
TOURNAMENT_DEFAULTS = {
    "checkpoints": "last",
    "cars": 2,
    "seeds": 4,
    "anchor_seeds": 0,
    "base_seed": 0,
    "workers": None,
    "learning_only": False,
    "rounds": 200,
    "k": 32.0,
    "initial": 0.0,
    "bootstrap": 200,
}
REPORT_DEFAULTS = {"episodes": 20, "seed": 0, "opponent": "heuristic"}
EXPLOIT_DEFAULTS = {"timesteps": 20_000, "seeds": 3, "games": 20}
"""Defaults of ``TournamentConfig``, ``ReportConfig`` and ``ExploitConfig`` fields, repeated so that help imports
none of their modules (they load pandas and torch); only help shows them, and a test checks them against the
fields."""
NO_PROGRESS = "no progress bar (without a terminal: no plain progress lines)"


def _play(args: argparse.Namespace) -> int:
    import numpy as np  # deferred: importing the CLI imports nothing heavy
    from rich.console import Console
    from rich.table import Table

    from selfplay.commands.play import REPLAY_FORMATS, frame_skip_for, play_episode, save_replay
    from selfplay.players import checkpoint_options, resolve_player
    from tournaments.matches import PolicyCache

    entry = _env_entry(args.env)
    if args.episodes <= 0:
        raise UsageError(f"--episodes must be positive, got {args.episodes}")
    out = args.out if args.out is not None else Path("runs") / "play" / f"{entry.name}.gif"
    if out.suffix.lower() not in REPLAY_FORMATS:
        raise UsageError(f"--out must end in {' or '.join(REPLAY_FORMATS)}, got {out.name!r}")
    render = not args.no_gif
    options = checkpoint_options(entry, args.players)
    if entry.players_option:
        options[entry.players_option] = len(args.players)
    try:
        env = entry.make(render_mode="rgb_array" if render else None, **options)
    except ValueError as e:
        raise UsageError(str(e)) from None
    sides = list(entry.teams(env))
    if len(args.players) != len(sides):
        raise UsageError(f"env {entry.name} needs {len(sides)} players ({', '.join(sides)}), got {len(args.players)}")
    players, records = [], {}
    for name, side in zip(args.players, sides):
        player, policies = resolve_player(entry, env, name, entry.teams(env)[side])
        players.append(player)
        if policies:
            records[player.run] = policies
    cache = PolicyCache(records, resolve_device(args.device))

    console = Console()
    table = Table(title=f"{entry.name}: " + " vs ".join(f"{n} ({s})" for n, s in zip(args.players, sides)))
    table.add_column("episode")
    table.add_column("seed")
    for side in sides:
        table.add_column(f"{side} return", justify="right")
    frames = []
    skip = frame_skip_for(env.metadata["render_fps"]) if render else 0
    for episode in range(args.episodes):
        result = play_episode(env, entry, players, cache, seed=args.seed + episode, frame_every=skip)
        frames += result.frames
        side_returns = [np.mean([result.returns[a] for a in entry.teams(env)[s]]) for s in sides]
        table.add_row(str(episode), str(result.seed), *(f"{r:.1f}" for r in side_returns))
    env.close()
    console.print(table)
    if render:
        path = save_replay(frames, out)
        console.print(f"wrote {path} ({len(frames)} frames)")
    return 0


def _train(args: argparse.Namespace) -> int:
    cfg = None if args.resume is not None else _train_config(args)
    from selfplay.processes import start_worker_server  # deferred: only a training starts workers

    start_worker_server()  # its imports run on another core while this process imports torch
    from selfplay.commands.train import train  # deferred: importing the CLI imports nothing heavy
    from selfplay.summary import print_run_summary  # torch and pandas: after the config's cheap checks

    runtime = {"progress": not args.no_progress, "device": args.device, "workers": args.workers}
    if cfg is None:
        run_dir = train(resume=args.resume, **runtime)
    else:
        run_dir = train(cfg, out=args.out, force=args.force, **runtime)
    print_run_summary(run_dir)
    return 0


def _train_config(args: argparse.Namespace) -> TrainConfig:
    data = load_toml(args.config) if args.config else {}
    if args.preset:
        data = apply_preset(data, args.preset)
    data |= _given(args, TrainConfig)
    if args.algo:
        data.setdefault("ppo", {})["algo"] = args.algo
    return TrainConfig.from_dict(apply_sets(data, args.set))


def _experiment(args: argparse.Namespace) -> int:
    from selfplay.commands.experiment import (  # deferred: importing the CLI imports nothing heavy
        load_experiment,
        run_experiment,
    )

    cfg = load_experiment(args.file)  # every key checked before anything starts
    out = run_experiment(
        cfg,
        jobs=args.jobs,
        progress=not args.no_progress,
        device=resolve_device(args.device),
        backend=args.backend,
        address=args.address,
    )
    print(f"wrote {out}/report.md, {out}/report.html, tables/*.csv, figures/*.png")
    return 0


def _tournament(args: argparse.Namespace) -> int:
    from tournaments.tournament import (  # deferred: importing the CLI imports nothing heavy
        print_ratings,
        run_tournament,
    )

    cfg = _tournament_config(args)
    device, backend = resolve_device(args.device), args.backend
    result = run_tournament(cfg, progress=not args.no_progress, device=device, backend=backend, address=args.address)
    print_ratings(result)
    print(f"wrote {result.folder}/ratings.csv, crossplay.csv, crossplay.png, matches.csv")
    return 0


def _tournament_config(args: argparse.Namespace):
    from tournaments.tournament import TournamentConfig  # deferred: importing the CLI imports nothing heavy

    runs = tuple(Path(r) for r in _expand_runs(args.runs, "tournament"))
    anchors = tuple(a for a in args.anchors.split(",") if a) if args.anchors else ()
    anchor = None
    if args.anchor:
        name, sep, value = args.anchor.partition("=")
        try:
            anchor = (name, float(value)) if sep else None
        except ValueError:
            anchor = None
        if anchor is None:
            raise UsageError(f"--anchor expects PLAYER=RATING, got {args.anchor!r}")
    return TournamentConfig(**_given(args, TournamentConfig) | {"runs": runs, "anchors": anchors, "anchor": anchor})


def _report(args: argparse.Namespace) -> int:
    from selfplay.commands.reports.report import build_report  # deferred: importing the CLI imports nothing heavy

    cfg = _report_config(args)
    out = build_report(cfg, progress=not args.no_progress, device=resolve_device(args.device))
    print(f"wrote {out}/report.md, {out}/report.html, records.parquet, tables/*.csv, figures/*.png")
    return 0


def _report_config(args: argparse.Namespace):
    from selfplay.commands.reports.report import ReportConfig  # deferred: importing the CLI imports nothing heavy

    given = _given(args, ReportConfig) | {"runs": tuple(_expand_runs(args.runs, "report"))}
    return ReportConfig(**given | ({"exploits": tuple(given["exploits"])} if "exploits" in given else {}))


def _exploit(args: argparse.Namespace) -> int:
    from selfplay.commands.exploit import plan_exploit, run_exploit, summary_lines  # deferred: torch and pandas

    cfg = _exploit_config(args)
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
    plan = plan_exploit(cfg)  # every check before anything is written
    record = run_exploit(plan, args.out, progress=not args.no_progress, jobs=args.jobs or 1)
    print("\n".join(summary_lines(record)))
    print(f"wrote {args.out}/exploit.json, curves.csv, exploitability.png")
    return 0


def _exploit_config(args: argparse.Namespace):
    from selfplay.commands.exploit import ExploitConfig  # deferred: importing the CLI imports nothing heavy

    given = _given(args, ExploitConfig) | {"sets": tuple(args.set)}
    if "weights" in given:
        try:
            given["weights"] = tuple(float(w) for w in given["weights"].split(","))
        except ValueError:
            raise UsageError(f"--weights must be comma-separated numbers, got {given['weights']!r}") from None
    return ExploitConfig(**given)


def _given(args: argparse.Namespace, config: type) -> dict[str, Any]:
    """The flags given on the command line for fields of ``config``: the others are None and keep its defaults."""
    names = {f.name for f in dataclasses.fields(config)}
    return {name: value for name, value in vars(args).items() if name in names and value is not None}


def _expand_runs(patterns: list[str], command: str) -> list[str]:
    """Runs from the command line, ``RUN[@STEP][:SIDE]`` each, all of one env.

    The shell expands ``runs/*`` into every folder there, so a given path that exists but is not a run
    (a tournament or report folder, a file) is skipped with a note, as long as a run remains; a path that
    does not exist is left for the command to refuse. Quoted globs expand here, to run folders only.
    """

    from selfplay.run import (  # deferred: importing the CLI imports nothing heavy
        RUN_FILE,
        RunRecord,
        RunRef,
        split_side,
    )

    refs: list[str] = []
    skipped: list[str] = []
    for pattern in patterns:
        path, side = split_side(pattern)
        if any(c in path for c in "*?["):
            matches = [m for m in sorted(glob.glob(path)) if (Path(m) / RUN_FILE).exists()]
            if not matches:
                raise UsageError(f"no runs match {path!r}")
            refs += [m + (":" + side if side else "") for m in matches]
        elif Path(path).exists() and not (Path(path) / RUN_FILE).exists():
            skipped.append(path)
        else:
            refs.append(pattern)
    if skipped and not refs:
        raise UsageError(
            f"{', '.join(skipped)}: not a selfplay run (no {RUN_FILE})"
            if len(skipped) > 1
            else f"{skipped[0]} is not a selfplay run (no {RUN_FILE})"
        )
    if skipped:
        print(f"selfplay: skipping {', '.join(skipped)}: not a run (no {RUN_FILE})", file=sys.stderr)

    by_env: dict[str, list[Path]] = {}
    for ref in refs:
        run_dir = RunRef.parse(split_side(ref)[0]).run_dir
        if (run_dir / RUN_FILE).exists():  # a missing one is refused by the command, in its own words
            by_env.setdefault(RunRecord.load(run_dir).env, []).append(run_dir)
    if len(by_env) > 1:
        env, runs = next(iter(by_env.items()))
        parents = {r.parent for r in runs}
        if len(parents) == 1 and all(r.name.startswith(f"{env}_") for r in runs):
            example = str(parents.pop() / f"{env}_*")
        else:
            example = " ".join(map(str, runs))
        raise UsageError(
            f"runs of {' and '.join(by_env)}: run one {command} per env, e.g. selfplay {command} {example}"
        )
    return refs


def _env_entry(name: str):
    from envs.registry import get_env  # deferred: importing the CLI imports none of the games

    try:
        return get_env(name)
    except ValueError as e:
        raise UsageError(str(e)) from None


class _Fields:
    """Flags that set fields of a config: the help is the field's docstring (its first paragraph) and the
    default it shows is the field's; the flag's own default is None, so an omitted flag keeps the config's."""

    def __init__(self, parser: argparse.ArgumentParser, module: str, config: str, defaults: dict[str, Any]):
        self.parser, self.docs, self.defaults = parser, field_docs(module, config), defaults

    def add(self, flag: str, field: str | None = None, note: str = "", **kwargs) -> argparse.Action:
        """``flag`` for ``field`` (by default the flag's name); ``note`` follows the docstring."""
        field = field or flag.removeprefix("--").replace("-", "_")
        text = self.docs[field].split("\n\n")[0] + note
        default = kwargs.setdefault("default", None)
        default = self.defaults.get(field) if default is None else default
        if default not in (None, "", ()) and kwargs.get("action") != "store_true":
            text = f"{text if text.endswith('.') else text + '.'} Default: {default}."
        return self.parser.add_argument(flag, dest=field, help=text.replace("%", "%%"), **kwargs)


def build_parser() -> argparse.ArgumentParser:
    """The ``selfplay`` argument parser and its commands (play, train, tournament, report, experiment, exploit)."""
    parser = argparse.ArgumentParser(
        prog="selfplay",
        description="Competitive multi-agent RL on Stable-Baselines3: PettingZoo games, "
        f"training paradigms ({', '.join(ALL_PARADIGMS)}), tournaments that rate checkpoints, and reports.",
        epilog=PAPERS,
    )
    parser.add_argument("--version", action="version", version=f"selfplay {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_play(sub)
    _add_train(sub)
    _add_tournament(sub)
    _add_report(sub)
    _add_experiment(sub)
    _add_exploit(sub)
    return parser


def _add_play(sub) -> None:
    play = sub.add_parser("play", help="play scripted players or checkpoints against each other and record a replay")
    play.add_argument("--env", default=DEFAULT_ENV, help=f"game (default {DEFAULT_ENV}; an unknown one lists them)")
    play.add_argument(
        "--players",
        nargs="+",
        default=["heuristic", "heuristic"],
        help="one player per side, in the game's side order: a scripted player (heuristic, random, noop or one of "
        "the game's strategies; an unknown name lists them) or a checkpoint RUN[@STEP][:SIDE]",
    )
    play.add_argument("--episodes", type=int, default=1, help="episodes to play (default 1)")
    play.add_argument("--seed", type=int, default=0, help="seed of the first episode; episode i uses seed + i")
    play.add_argument("--out", type=Path, default=None, help="replay .gif or .mp4 (default runs/play/ENV.gif)")
    play.add_argument("--no-gif", action="store_true", help="play without rendering a replay")
    play.add_argument("--device", default="auto", help=DEVICE_HELP)
    play.set_defaults(func=_play)


def _add_train(sub) -> None:
    tr = sub.add_parser("train", help=f"train policies under a paradigm ({', '.join(ALL_PARADIGMS)})", epilog=PAPERS)
    train = _Fields(tr, "selfplay.config", "TrainConfig", dataclasses.asdict(TrainConfig()))
    train.add("--env")
    train.add("--paradigm")
    train.add("--timesteps", type=int)
    train.add("--seed", type=int)
    train.add("--n-envs", type=int)
    train.add("--vec")
    train.add("--rotation")
    train.add("--rotation-steps", type=int)
    train.add("--checkpoints", note=" Comma-separated.")
    train.add("--checkpoint-every", type=int)
    train.add("--init")
    _Fields(tr, "selfplay.config", "PPOConfig", dataclasses.asdict(PPOConfig())).add("--algo")
    tr.add_argument("--config", type=Path, help="TOML file: config keys, [ppo] and [policies.NAME] tables")
    tr.add_argument(
        "--preset",
        metavar="NAME",
        help=f"named settings under --config and --set: seed004 (Table 1 of {SEED_004}: SB3's defaults, "
        "checkpoints at 0/4/9/15/21 of 21 parts), seed002 (seed 002's adaptive-KL PPO, Monte Carlo returns), "
        "seed002_pixels (that PPO on a CNN-LSTM over pixels)",
    )
    tr.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key: timesteps=1000, ppo.n_steps=32, red_attacker.learning_rate=1e-4",
    )
    tr.add_argument(
        "--out",
        type=Path,
        help="run folder (default runs/ENV_PARADIGM_sSEED); the same config "
        "into it again reuses its finished run, or resumes an unfinished one",
    )
    tr.add_argument("--resume", type=Path, metavar="RUN", help="continue RUN from its last checkpoint")
    tr.add_argument("--force", action="store_true", help="replace a run already in --out")
    tr.add_argument("--device", default="auto", help=DEVICE_HELP)
    tr.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="processes that train the PPO updates side by side (default: one per core, up to the learning "
        "policies; 1 on a GPU); the results are the same for any N",
    )
    tr.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    tr.set_defaults(func=_train)


def _add_tournament(sub) -> None:
    to = sub.add_parser("tournament", help="play saved checkpoints against each other and rate them", epilog=PAPERS)
    to.add_argument(
        "runs", nargs="+", metavar="RUN", help="run folders of one env (runs/*: folders that are not runs are skipped)"
    )
    tournament = _Fields(to, "tournaments.tournament", "TournamentConfig", TOURNAMENT_DEFAULTS)
    tournament.add("--checkpoints")
    tournament.add("--anchors", note=" Comma-separated, e.g. heuristic,random.")
    tournament.add("--learning-only", action="store_true")
    tournament.add("--cars", type=int, note=" 2 to 4.")
    tournament.add("--seeds", type=int)
    tournament.add("--anchor-seeds", type=int)
    tournament.add("--seed", "base_seed", type=int, metavar="SEED")
    tournament.add("--stochastic", action="store_true")
    tournament.add("--workers", type=int)
    tournament.add("--rounds", type=int)
    tournament.add("--k", type=float)
    tournament.add("--initial", type=float)
    tournament.add("--anchor", metavar="PLAYER=RATING", note=" On the command line: random=0.")
    tournament.add("--bootstrap", type=int)
    tournament.add("--out", type=Path)
    to.add_argument("--device", default="auto", help=DEVICE_HELP)
    _add_backend(to, "chunks of games")
    to.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    to.set_defaults(func=_tournament)


def _add_backend(parser: argparse.ArgumentParser, tasks: str) -> None:
    parser.add_argument(
        "--backend",
        default="local",
        choices=BACKENDS,
        help=f"local: processes on this machine (default); ray: {tasks} as Ray tasks (pip install 'selfplay[ray]'; "
        "every node must see the run folders at the same path)",
    )
    parser.add_argument(
        "--address",
        help="the Ray cluster to use with --backend ray, e.g. 10.0.0.5:6379 (default: the one `ray start` runs "
        "on this machine, else a new local one)",
    )


def _add_report(sub) -> None:
    rp = sub.add_parser(
        "report", help="evaluate runs head to head and write tables, figures, report.md/html", epilog=PAPERS
    )
    rp.add_argument(
        "runs",
        nargs="+",
        metavar="RUN[:SIDE]",
        help="runs of one env to compare (runs/*: folders that are not runs are skipped); "
        "SIDE picks the judged player (default: the learning side)",
    )
    report = _Fields(rp, "selfplay.commands.reports.report", "ReportConfig", REPORT_DEFAULTS)
    report.add("--tournament", type=Path)
    report.add("--episodes", type=int)
    report.add("--opponent")
    report.add("--seed", type=int)
    report.add("--exploit", field="exploits", type=Path, nargs="+", metavar="DIR")
    report.add("--out", type=Path, default=Path("runs") / "report")  # the config has no default folder
    rp.add_argument("--device", default="auto", help=DEVICE_HELP)
    rp.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    rp.set_defaults(func=_report)


def _add_experiment(sub) -> None:
    ex = sub.add_parser(
        "experiment",
        help="compare training configs over seeds: train every run, one tournament, one report",
        description="Train every (arm, seed) run of FILE (skipping finished runs, resuming unfinished ones), "
        "rate every checkpoint in one tournament and write a report that compares the arms over seeds. "
        "Killed and run again, it finishes the work without redoing finished runs or played games. "
        "See experiments/quickstart.toml and selfplay/commands/experiment.py for the file's keys.",
        epilog=PAPERS,
    )
    ex.add_argument("file", type=Path, metavar="FILE.toml", help="the experiment file")
    ex.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="trainings at once (default: one per core, one torch thread each; with --backend ray, as many as the "
        "cluster has CPUs for)",
    )
    ex.add_argument("--device", default="auto", help=DEVICE_HELP)
    _add_backend(ex, "every training (1 CPU, and 1 GPU with --device cuda) and chunk of tournament games")
    ex.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    ex.set_defaults(func=_experiment)


def _add_exploit(sub) -> None:
    ex = sub.add_parser(
        "exploit",
        help="train fresh best responses against a frozen player and estimate how far it can be exploited",
        description="Train --seeds fresh PPO learners against the frozen TARGET (each for --timesteps env steps), "
        "judge every checkpoint against it, and estimate its exploitability: the best learner's score against it "
        "on fresh games minus 0.5, with its interval. Run again with the same settings, it trains and plays "
        "nothing. See selfplay/commands/exploit.py.",
        epilog=PAPERS,
    )
    exploit = _Fields(ex, "selfplay.commands.exploit", "ExploitConfig", EXPLOIT_DEFAULTS)
    ex.add_argument(
        "target",
        metavar="TARGET",
        help="the frozen player: a checkpoint RUN[@STEP][:SIDE], a league member RUN/league/PLAYER@STEP or a "
        "scripted player of --env (heuristic, ...); several, comma-separated, are a mixture (see --weights)",
    )
    exploit.add("--env", note=f" E.g. {DEFAULT_ENV}.")
    exploit.add("--timesteps", type=int)
    exploit.add("--seeds", type=int)
    exploit.add("--games", type=int)
    exploit.add("--weights", metavar="W,W,...")
    ex.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a learner's training setting, as selfplay train --set takes it: ppo.n_steps=512, ppo.learning_rate=1e-3",
    )
    ex.add_argument("--out", type=Path, required=True, help="the exploit's folder (the same settings again reuse it)")
    ex.add_argument("--jobs", type=int, metavar="N", help="learners trained at once, in worker processes (default 1)")
    ex.add_argument("--no-progress", action="store_true", help=NO_PROGRESS)
    ex.set_defaults(func=_exploit)


def main(argv: list[str] | None = None) -> int:
    """Run ``selfplay`` with ``argv`` (default the command line); returns the exit status: 0, or 2 with a one-line error
    for bad input.

    :param argv: the arguments after the program name, e.g. ``["train", "--paradigm", "sct"]``; None reads
        ``sys.argv[1:]``
    :return: 0 on success (and for ``--help`` / ``--version``), 2 for bad usage or a
        :class:`~selfplay.errors.UsageError`, 130 when interrupted with Ctrl-C
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse exits 2 on bad usage and 0 on --help/--version
        return int(e.code or 0)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"selfplay: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("selfplay: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
