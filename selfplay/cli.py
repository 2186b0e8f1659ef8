"""The ``selfplay`` command line: one ``main(argv) -> int`` dispatching to subcommands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from selfplay import __version__
from selfplay.errors import UsageError


def _play(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from envs.registry import get_env
    from selfplay.play import frame_skip_for, play_episode, save_gif
    from selfplay.players import scripted_player

    entry = _env_entry(args.env)
    if args.episodes <= 0:
        raise UsageError(f"--episodes must be positive, got {args.episodes}")
    out = args.out if args.out is not None else Path("runs") / "play" / f"{entry.name}.gif"
    render = not args.no_gif
    env = entry.make(render_mode="rgb_array" if render else None)
    sides = list(entry.teams(env))
    if len(args.players) != len(sides):
        raise UsageError(f"env {entry.name} needs {len(sides)} players ({', '.join(sides)}), got {len(args.players)}")
    rng = np.random.default_rng(args.seed)
    controllers: dict = {}
    for name, side in zip(args.players, sides):
        controllers |= scripted_player(entry, env, name, side, rng)

    console = Console()
    table = Table(title=f"{entry.name}: " + " vs ".join(f"{n} ({s})" for n, s in zip(args.players, sides)))
    table.add_column("episode")
    table.add_column("seed")
    for side in sides:
        table.add_column(f"{side} return", justify="right")
    frames = []
    skip = frame_skip_for(env.metadata["render_fps"]) if render else 0
    for episode in range(args.episodes):
        result = play_episode(env, controllers, seed=args.seed + episode, frame_every=skip)
        frames += result.frames
        side_returns = [np.mean([result.returns[a] for a in entry.teams(env)[s]]) for s in sides]
        table.add_row(str(episode), str(result.seed), *(f"{r:.1f}" for r in side_returns))
    env.close()
    console.print(table)
    if render:
        path = save_gif(frames, out)
        console.print(f"wrote {path} ({len(frames)} frames)")
    return 0


def _env_entry(name: str):
    from envs.registry import get_env

    try:
        return get_env(name)
    except ValueError as e:
        raise UsageError(str(e)) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="selfplay",
        description="Competitive multi-agent RL on Stable-Baselines3: envs, training paradigms, tournaments.",
    )
    parser.add_argument("--version", action="version", version=f"selfplay {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    play = sub.add_parser("play", help="play scripted players against each other and record a GIF")
    play.add_argument("--env", default="lander", help="game: lander (default)")
    play.add_argument(
        "--players",
        nargs="+",
        default=["heuristic", "heuristic"],
        help="one player per side (lander: red then blue): heuristic, random, noop",
    )
    play.add_argument("--episodes", type=int, default=1, help="episodes to play (default 1)")
    play.add_argument("--seed", type=int, default=0, help="seed of the first episode; episode i uses seed + i")
    play.add_argument("--out", type=Path, default=None, help="replay GIF path (default runs/play/ENV.gif)")
    play.add_argument("--no-gif", action="store_true", help="play without rendering a replay")
    play.set_defaults(func=_play)
    return parser


def main(argv: list[str] | None = None) -> int:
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
