"""League training against SCT and self-play, by exploitability: ``experiments/lander_league.toml``.

    python benchmarks/league.py train --until 90000    # the clones, then every arm to 90k (resumable)
    python benchmarks/league.py exploit                # selfplay exploit on every finished arm's final agent
    python benchmarks/league.py table                  # per-seed table and the RATIO lines
    python benchmarks/league.py report                 # the experiment's tournament and report (runs reused)
    python benchmarks/league.py carry                  # keep the restart points and results in the repository

The runs are the experiment file's own (``OUT/ARM_sSEED``, its config exactly). An arm's final agent is its
first learning side at its last checkpoint (the league's ``main_agent_0``, SCT's red team, self-play's team).
``exploit`` runs :mod:`selfplay.commands.exploit` on each one at the budget fixed in the experiment file before
it ran (:data:`EXPLOIT`: 3 fresh learners from the same seed's clone, 40k env steps each, 20 game seeds), in
``OUT/exploit/ARM_sSEED/``, and keeps its record as ``OUT/judged/exploit-ARM_sSEED.json`` (both carried: an
exploit stopped between sessions resumes its learners); each final agent is also judged against the heuristic
team (20 seeds x 2 colours, the competence benchmark's judgement).

``RATIO league_vs_selfplay_exploitability`` is, per seed, the best responder's score against self-play's agent
over its score against the league's (1 win, 0.5 draw, 0 loss; > 1: the league's agent is harder to exploit);
``RATIO league_vs_sct_exploitability`` the same against SCT's: the mean of the per-seed ratios with its t 95%
interval over the seeds (3 seeds: 4.3 standard errors each side).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import studies
from competence import interval, judged

from selfplay.commands.experiment import ExperimentConfig, RunSpec, job_pool, load_experiment
from selfplay.commands.exploit import ExploitConfig, plan_exploit, run_exploit
from selfplay.config import PPOConfig
from selfplay.run import RunRecord, write_json
from tournaments.competence import YARDSTICK

STUDY = Path(__file__).parent.parent / "experiments" / "lander_league.toml"
GAMES, BASE_ARMS = studies.GAMES, studies.BASE_ARMS  # the judgement against the heuristic; arms never exploited
EXPLOIT = {"timesteps": 40_000, "seeds": 3, "games": 20}
"""``selfplay exploit``'s budget, fixed in the experiment file before any run."""
RATIOS = {"league_vs_selfplay_exploitability": "selfplay", "league_vs_sct_exploitability": "sct"}
"""RATIO line -> the arm whose best responder's score is divided by the league's."""


def final_side(run: Path) -> str:
    """The run's first learning side: the player the arm is judged and exploited as."""
    return RunRecord.load(run).learning_sides()[0]


def clone_of(study: ExperimentConfig, spec: RunSpec) -> Path:
    """The folder of the clone ``spec`` starts from (its seed's)."""
    return next(s.out for s in study.runs() if s.arm in BASE_ARMS and s.seed == spec.seed)


def ppo_sets(ppo: PPOConfig) -> list[str]:
    """``ppo.KEY=VALUE`` for every PPO setting of an arm that is not the default: the exploiting learners train
    with the arms' PPO (and so the clone's network)."""
    changed = {f.name: getattr(ppo, f.name) for f in dataclasses.fields(ppo) if getattr(ppo, f.name) != f.default}
    return [f"ppo.{k}={','.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in changed.items()]


def _exploit_path(study: ExperimentConfig, spec: RunSpec) -> Path:
    return study.out / "judged" / f"exploit-{spec.name}.json"


def exploit_arm(study_file: Path, name: str) -> str:
    """``selfplay exploit`` on the finished arm run ``name``'s final agent, and its judgement against the
    heuristic; both cached under ``OUT/judged``."""
    study = load_experiment(study_file)
    spec = next(s for s in study.runs() if s.name == name)
    side = final_side(spec.out)
    judged(spec.out, spec.cfg.timesteps, side, YARDSTICK, GAMES)  # its final checkpoint (carried as a judgement)
    path = _exploit_path(study, spec)
    if not path.exists():
        cfg = ExploitConfig(
            f"{spec.out}:{side}",
            timesteps=EXPLOIT["timesteps"],
            seeds=EXPLOIT["seeds"],
            games=EXPLOIT["games"],
            sets=(f"init={clone_of(study, spec)}", *ppo_sets(spec.cfg.ppo)),
        )
        record = run_exploit(plan_exploit(cfg), study.out / "exploit" / spec.name, progress=False)
        write_json(path, dataclasses.asdict(record))
    return name


def case_train(args) -> None:
    studies.train_seeds(args, functools.partial(studies.train_and_judge, judge=False))


def case_exploit(args) -> None:
    study = studies.restored(args)
    arms = [s for s in study.runs() if s.arm not in BASE_ARMS]
    ready = [s.name for s in arms if s.out.exists() and RunRecord.load(s.out).status == "finished"]
    if len(ready) < len(arms):
        print(f"not finished yet, not exploited: {', '.join(s.name for s in arms if s.name not in ready)}")
    if args.jobs == 1 or len(ready) <= 1:
        for name in ready:
            print(f"{exploit_arm(args.study, name)}: exploited", flush=True)
    else:
        with job_pool(min(args.jobs, len(ready))) as pool:  # its workers end with this process
            for name in pool.map(exploit_arm, [args.study] * len(ready), ready):
                print(f"{name}: exploited", flush=True)
    case_table(args)


def results(study: ExperimentConfig) -> pd.DataFrame:
    """One row per exploited arm run: ``arm``, ``seed``, ``responder`` (the best responder's score on fresh
    games), ``low``/``high`` (its Wilson 95% interval), ``vs_heuristic`` (the final agent's score)."""
    rows = []
    for spec in study.runs():
        path = _exploit_path(study, spec)
        if spec.arm in BASE_ARMS or not path.exists():
            continue
        record = json.loads(path.read_text())
        mine = judged(spec.out, spec.cfg.timesteps, final_side(spec.out), YARDSTICK, GAMES)  # exploited: finished
        best = record["best"]
        rows.append(
            {"arm": spec.arm, "seed": spec.seed, "responder": best["score"]}
            | {"low": best["score_low"], "high": best["score_high"], "vs_heuristic": mine["score"]}
        )
    return pd.DataFrame(rows)


def ratio_lines(table: pd.DataFrame) -> dict[str, list[float]]:
    """Per RATIO line (:data:`RATIOS`), the per-seed ratios of the best responders' scores, over the seeds that
    both arms have; lines without such a seed are left out.

    :param table: :func:`results`' rows (``arm``, ``seed``, ``responder``)
    """
    scores = table.pivot(index="arm", columns="seed", values="responder")
    lines = {}
    for name, arm in RATIOS.items():
        if arm in scores.index and "league" in scores.index:
            ratios = (scores.loc[arm] / scores.loc["league"]).dropna()
            ratios = ratios[np.isfinite(ratios)]  # a league agent no responder scored against: no ratio
            if len(ratios):
                lines[name] = [float(r) for r in ratios]
    return lines


def case_table(args) -> None:
    table = results(studies.restored(args))
    if table.empty:
        print("nothing exploited yet: run `train` to the budget, then `exploit`")
        return
    print(
        f"best responder's score against each arm's final agent ({EXPLOIT['seeds']} learners x "
        f"{EXPLOIT['timesteps']:,} env steps from the clone; {EXPLOIT['games']} fresh seeds x 2 colours, Wilson 95%):"
    )
    print(table.round(3).to_string(index=False))
    scores = table.pivot(index="arm", columns="seed", values="responder")
    print("\nmean over seeds: " + "; ".join(f"{arm} {interval(list(row.dropna()))}" for arm, row in scores.iterrows()))
    for name, ratios in ratio_lines(table).items():
        print(studies.ratio_line(name, ratios, f"; {len(ratios)} seeds"))


CASES = {
    "train": case_train,
    "exploit": case_exploit,
    "table": case_table,
    "report": studies.report,
    "carry": studies.case_carry,
}


def main() -> None:
    studies.main(__doc__, CASES, STUDY, "league", BASE_ARMS)


if __name__ == "__main__":
    main()
