"""Do trained agents learn the games' tasks? Training over seeds, judged against the scripted anchors.

    python benchmarks/learning.py --game lander        # a descender alone, red and blue seat, 3 seeds
    python benchmarks/learning.py --game lander-sct    # SCT 2v2, 3 seeds (--pretrain 300000: from each role alone)
    python benchmarks/learning.py --game racing        # a single racing car, 3 seeds

Seeds 1, 2 and 3 by default: the defaults were tuned on seed 0, which the
benchmark refuses unless told (``--tuning-seeds-overlap``); docs/learning.md's
figures came from seeds 0-2, before that rule (issue 27).

Every run trains through selfplay's engine with the default settings (``--set
ppo.KEY=VALUE`` to override) for ``--timesteps`` env steps, then plays
deterministic games on held-out seeds. Each finished run's figures are
written to ``--out`` (one JSON per run) and reused, and the SCT and racing
runs are ordinary run folders that ``selfplay train --resume`` continues,
so a killed benchmark picks up where it stopped. Prints per run, then the
``RATIO`` lines the learning issue sets its bars on:

- lander: ``(ppo - noop) / (heuristic - noop)`` of the descender's own
  return, the landed share (both legs on the pad at the end) and the mean
  final pad distance; ``RATIO descender_ppo_vs_heuristic`` (median of the
  runs) and ``RATIO descender_worst`` (minimum).
- lander-sct: each final team's win rate against the noop, random and
  heuristic teams (colours swapped) and red's wins over blue;
  ``RATIO sct_vs_random`` (median over teams and seeds).
- racing: the lap completion share and ``RATIO racer_ppo_vs_heuristic``
  (median of ``(ppo - noop) / (heuristic - noop)`` on the car's return).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from envs.multilander import multilander as ml
from envs.registry import get_env
from selfplay.commands.train import Plan, train
from selfplay.config import TrainConfig, apply_sets
from selfplay.engine import Engine
from selfplay.paradigms import seat_alone
from selfplay.policies import load_model, make_model
from selfplay.run import RUN_FILE, RunRecord, checkpoint_dir, checkpoint_steps, write_json

EVAL_SEED = 10_000  # held-out game seeds start here (training draws its own from the run seed)
TUNING_SEEDS = (0,)  # gamma 0.995 and the lander's reward terms were tuned on seed 0 (docs/learning.md)


def scripted(env_name: str, kind: str, env, agent: str, rng: np.random.Generator):
    return get_env(env_name).scripted[kind](agent, env.observation_space(agent), env.action_space(agent), rng)


def play(env, drivers: dict, seed: int, after_step=None) -> tuple[dict[str, float], dict]:
    """One deterministic game; returns every agent's summed reward and the last infos (``after_step(env)`` is
    called after every step)."""
    obs, infos = env.reset(seed=seed)
    totals = dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        predicted = {a: np.asarray(drivers[a].predict(obs[a], deterministic=True)[0]) for a in env.agents}
        actions = {a: int(v) if v.ndim == 0 else v for a, v in predicted.items()}
        obs, rewards, _, _, infos = env.step(actions)
        for a, r in rewards.items():
            totals[a] += r
        if after_step is not None:
            after_step(env)
    return totals, infos


# --- lander: a descender alone ----------------------------------------------------
def descender_alone(env_name: str, seat: str, controller, episodes: int) -> dict[str, float]:
    """The descender on ``seat`` flies with ``controller``, every other lander noops, on its own reward."""
    env = get_env(env_name).make(reward="own")
    rng = np.random.default_rng(0)
    index = env.possible_agents.index(seat)
    returns, landed, distance, out = [], [], [], []
    for k in range(episodes):
        drivers = {a: scripted(env_name, "noop", env, a, rng) for a in env.possible_agents} | {seat: controller}
        left_arena = [False]

        def watch(game, left_arena=left_arena) -> None:
            left_arena[0] |= bool(game.unwrapped.out_of_bounds()[index])

        totals, _ = play(env, drivers, EVAL_SEED + k, watch)
        out.append(left_arena[0])
        x, y, *_, left, right = env.unwrapped.lander_states[index]
        returns.append(totals[seat])
        landed.append(bool(left and right and abs(x) * ml.X_SCALE < ml.HELIPAD_HALF_W))
        distance.append(float(np.hypot(x * ml.X_SCALE, y * ml.Y_SCALE)))
    return {
        "return": float(np.mean(returns)),
        "landed": float(np.mean(landed)),
        "pad_distance": float(np.mean(distance)),
        "left_arena": float(np.mean(out)),
    }


def train_descender(seat: str, cfg: TrainConfig):
    """PPO on one descender seat, the other landers noop, own reward: the engine with a one-slot paradigm."""
    plan = Plan(cfg)
    lander = get_env("lander")
    paradigm = seat_alone(list(lander.make().possible_agents), seat, "descender", cfg.timesteps, lander.alone_options)
    model = make_model(cfg.ppo, *plan.spaces["descender"], cfg.n_envs, seed=cfg.seed)
    with tempfile.TemporaryDirectory() as tmp:
        from selfplay.logs import policy_logger

        model.set_logger(policy_logger(Path(tmp), tensorboard=False))
        Engine(
            "lander",
            paradigm,
            {"descender": model},
            cfg.n_envs,
            seed=cfg.seed,
            env_options=dict(cfg.env_options),
            normalize_reward={"descender": cfg.ppo.normalize_reward},
        ).run()
    return model


def bench_lander(args, base: dict) -> None:
    env = get_env("lander").make()
    rows = []
    for seed in args.seeds:
        for seat in ("red_descender", "blue_descender"):

            def run(seed=seed, seat=seat):
                cfg = TrainConfig.from_dict(base | {"paradigm": "single", "seed": seed})
                start = time.perf_counter()
                model = train_descender(seat, cfg)
                (args.out / "lander").mkdir(parents=True, exist_ok=True)
                model.save(args.out / "lander" / f"{seat}_s{seed}.zip")  # plain SB3 zip: PPO.load it to look
                return {"train_s": time.perf_counter() - start} | descender_alone("lander", seat, model, args.episodes)

            result = cached(args.out / "lander" / f"{seat}_s{seed}.json", run, base)
            rng = np.random.default_rng(0)
            heuristic, noop = (
                descender_alone("lander", seat, scripted("lander", kind, env, seat, rng), args.episodes)
                for kind in ("heuristic", "noop")
            )
            rows.append(
                print_anchored(
                    f"seed {seed} {seat:15s}",
                    result,
                    heuristic,
                    noop,
                    f"landed {result['landed']:.2f}  pad distance {result['pad_distance']:5.2f} m  "
                    f"left the arena {result.get('left_arena', float('nan')):.2f}",
                )
            )
    print(f"RATIO descender_ppo_vs_heuristic={np.median(rows):.2f}")
    print(f"RATIO descender_worst={np.min(rows):.2f}")


# --- lander: SCT 2v2 --------------------------------------------------------------------
def run_models(run_dir: Path) -> tuple[dict, RunRecord]:
    """The final checkpoint's models of a run, by policy name, and its run.json."""
    info = RunRecord.load(run_dir)
    cfg = info.train_config()
    plan = Plan(cfg)
    folder = checkpoint_dir(run_dir, checkpoint_steps(run_dir)[-1])
    models = {n: load_model(folder / f"{n}.zip", cfg.ppo_for(n), *plan.spaces[n], cfg.n_envs) for n in plan.spaces}
    return models, info


def trained_run(path: Path, data: dict) -> Path:
    """Train the run at ``path`` or resume it; a finished one is reused, one with other settings replaced."""
    cfg = TrainConfig.from_dict(data)
    if (path / RUN_FILE).exists() and RunRecord.load(path).config == json.loads(json.dumps(cfg.to_dict())):
        return train(resume=path, progress=False)
    return train(cfg, out=path, force=True, progress=False)


def team_drivers(env, side: str, team: dict | str, rng) -> dict:
    """Drivers of one colour: a trained team (role -> model) or a scripted kind."""
    seats = [a for a in env.possible_agents if a.startswith(side)]
    if isinstance(team, str):
        return {s: scripted("lander", team, env, s, rng) for s in seats}
    return {s: team[s.split("_", 1)[1]] for s in seats}


def lander_games(a, b, games: int, options: dict | None = None) -> list[float]:
    """Net rewards of team ``a`` over ``games`` games against ``b``, colours swapped every other game."""
    env = get_env("lander").make(**(options or {}))  # the game the run trained in, scored on its net reward
    nets = []
    for k in range(games):
        rng = np.random.default_rng(k)
        red, blue = (a, b) if k % 2 == 0 else (b, a)
        drivers = team_drivers(env, "red", red, rng) | team_drivers(env, "blue", blue, rng)
        totals, _ = play(env, drivers, EVAL_SEED + k // 2)
        nets.append(totals["red_descender"] if k % 2 == 0 else totals["blue_descender"])
    return nets


def bench_lander_sct(args, base: dict) -> None:
    band = get_env("lander").make().draw_band
    folder = args.out / ("lander-sct" if not args.pretrain else f"lander-sct-pretrain{args.pretrain}")
    rates = []
    for seed in args.seeds:

        def run(seed=seed):
            start = time.perf_counter()
            sct = base | {"paradigm": "sct", "seed": seed}
            if args.pretrain:  # seed 004's start: each role first learns alone (the curriculum's isolation phase)
                alone = trained_run(
                    folder / f"single_s{seed}", base | {"paradigm": "single", "seed": seed, "timesteps": args.pretrain}
                )
                sct |= {"init": str(alone)}
            run_dir = trained_run(folder / f"s{seed}", sct)
            models, info = run_models(run_dir)
            options = {k: v for k, v in info.env_options.items() if k != "reward"}
            teams = {side: {r: models[f"{side}_{r}"] for r in ("descender", "attacker")} for side in ("red", "blue")}
            out = {"train_s": time.perf_counter() - start}
            for side, team in teams.items():
                for anchor in ("noop", "random", "heuristic"):
                    nets = lander_games(team, anchor, args.games, options)
                    out[f"{side}_vs_{anchor}"] = float(np.mean([n > band for n in nets]))
            nets = lander_games(teams["red"], teams["blue"], args.games, options)
            out["red_over_blue"] = int(sum(n > band for n in nets))
            out["blue_over_red"] = int(sum(n < -band for n in nets))
            return out

        r = cached(folder / f"s{seed}.json", run, base | {"games": args.games, "pretrain": args.pretrain})
        for side in ("red", "blue"):
            print(
                f"seed {seed} {side:4s} win rate vs noop {r[f'{side}_vs_noop']:.2f}  random "
                f"{r[f'{side}_vs_random']:.2f}  heuristic {r[f'{side}_vs_heuristic']:.2f}",
                flush=True,
            )
            rates.append(r[f"{side}_vs_random"])
        print(
            f"seed {seed} red beats blue in {r['red_over_blue']} of {args.games} games, blue red in "
            f"{r['blue_over_red']} ({r['train_s']:.0f} s)",
            flush=True,
        )
    print(f"RATIO sct_vs_random={np.median(rates):.2f}")


# --- racing: a single car -------------------------------------------------------------
def racing_alone(options: dict, controller_for, episodes: int) -> dict[str, float]:
    env = get_env("racing").make(**options)
    returns, laps = [], []
    for k in range(episodes):
        rng = np.random.default_rng(k)
        drivers = {a: controller_for(env, a, rng) for a in env.possible_agents}
        totals, infos = play(env, drivers, EVAL_SEED + k)
        car = env.possible_agents[0]
        returns.append(totals[car])
        laps.append(bool(infos[car].get("finished")))
    return {"return": float(np.mean(returns)), "laps": float(np.mean(laps))}


def bench_racing(args, base: dict) -> None:
    ratios = []
    for seed in args.seeds:
        data = base | {"env": "racing", "paradigm": "single", "seed": seed}
        run_dir = args.out / "racing" / f"s{seed}"

        def run(run_dir=run_dir, data=data):
            start = time.perf_counter()
            trained_run(run_dir, data)
            models, info = run_models(run_dir)
            options = info.env_options | info.schedule["phases"][0]["env_options"]
            result = racing_alone(options, lambda env, a, rng: models["car"], args.episodes)
            return {"train_s": time.perf_counter() - start, "options": options} | result

        r = cached(args.out / "racing" / f"s{seed}.json", run, base)
        options = r["options"]
        heuristic, noop = (
            racing_alone(options, lambda env, a, rng, k=kind: scripted("racing", k, env, a, rng), args.episodes)
            for kind in ("heuristic", "noop")
        )
        ratios.append(
            print_anchored(
                f"seed {seed}",
                r,
                heuristic,
                noop,
                f"laps completed: ppo {r['laps']:.2f} heuristic {heuristic['laps']:.2f}",
            )
        )
    print(f"RATIO racer_ppo_vs_heuristic={np.median(ratios):.2f}")


def print_anchored(label: str, ppo: dict, heuristic: dict, noop: dict, extra: str) -> float:
    """Print and return ``(ppo - noop) / (heuristic - noop)`` of the mean episode return (0 noop, 1 the heuristic)."""
    ratio = (ppo["return"] - noop["return"]) / (heuristic["return"] - noop["return"])
    print(
        f"{label} ratio {ratio:5.2f}  return ppo {ppo['return']:7.1f} heuristic {heuristic['return']:7.1f} "
        f"noop {noop['return']:7.1f}  {extra}  ({ppo['train_s']:.0f} s)",
        flush=True,
    )
    return ratio


def cached(path: Path, compute, settings: dict) -> dict:
    """``compute()``'s figures, stored at ``path`` (atomically) and reused by a call with the same ``settings``."""
    if path.exists():
        stored = json.loads(path.read_text())
        if stored.get("settings") == settings:
            return stored
    result = compute() | {"settings": settings}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, result)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--game", choices=("lander", "lander-sct", "racing"), required=True)
    parser.add_argument("--timesteps", type=int, default=300_000)
    parser.add_argument(
        "--seeds",
        type=lambda s: [int(x) for x in s.split(",")],
        default=[1, 2, 3],
        help=f"training seeds, comma-separated (not the tuning seeds {TUNING_SEEDS} unless --tuning-seeds-overlap)",
    )
    parser.add_argument("--tuning-seeds-overlap", action="store_true", help="report tuning seeds anyway")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes (lander, racing)")
    parser.add_argument("--games", type=int, default=40, help="games per pairing, colours swapped (lander-sct)")
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument(
        "--pretrain",
        type=int,
        default=0,
        metavar="STEPS",
        help="lander-sct: first train a `single` run (descender, then attacker, each alone) for STEPS "
        "env steps and start SCT from its policies (--init), as seed 004 starts SCT from its "
        "curriculum; 0 (default): SCT from scratch",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/benchmarks/learning"))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    args = parser.parse_args()
    overlap = sorted(set(args.seeds) & set(TUNING_SEEDS))
    if overlap and not args.tuning_seeds_overlap:
        parser.error(f"--seeds {overlap} were tuned on; pass --tuning-seeds-overlap to report them anyway")
    import torch

    torch.set_num_threads(1)
    base = apply_sets({"timesteps": args.timesteps, "n_envs": args.n_envs}, args.set)
    {"lander": bench_lander, "lander-sct": bench_lander_sct, "racing": bench_racing}[args.game](args, base)


if __name__ == "__main__":
    main()
