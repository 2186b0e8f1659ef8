"""Seed 001's heterogeneous skills (HSL) on PPO seats, compared over seeds: ``experiments/lander_skills.toml``.

    python benchmarks/skills.py train --until 75000  # the clones, then every arm to 75k (resumable)
    python benchmarks/skills.py table                # per-seed table and the RATIO lines
    python benchmarks/skills.py figure               # every arm's curve: docs/figures/skills_curves.png
    python benchmarks/skills.py report               # once every run is finished: the experiment's tournament
                                                     # and report, and its head-to-head
    selfplay report runs/experiments/lander_skills/hsl_s0  # one run's report: its Skills section
    python benchmarks/skills.py carry                # keep the judgements and restart points in the repository

The runs are the experiment file's own (``OUT/ARM_sSEED``, its config exactly). A seed's clone is the exploration
study's (``experiments/lander_exploration.toml``) where that study holds a finished clone of the same config,
copied rather than trained again (training is deterministic: the same config gives the same clone). Every arm
checkpoint is judged against the heuristic team (the curves, :mod:`studies`); each finished arm's final
checkpoint also against the held-out strategies (:data:`HELD_OUT`), and each finished skill arm's policies for
their discriminator's accuracy (:data:`IDENTIFY_GAMES` held-out seeds of greedy games against the heuristic team,
each in both colours: the skill in force against ``argmax q(z | o, a)``, balanced over the skills in force), all
cached under ``OUT/judged``.

Metrics (fixed in the experiment file before it ran): per run, the final checkpoint's score against each
strategy (the mean of the red and the blue team's; 20 held-out seeds x 2 colours each), its overall score the mean
over the heuristic and the held-out strategies. ``RATIO hsl_vs_ppo`` is, per seed, hsl's overall score over
ppo's, ``RATIO hsl_vs_random_skill`` hsl's over hsl_random_skill's, ``RATIO skill_identifiability`` the hsl
discriminators' accuracy over chance (1/M; the mean of the four policies): each the mean over seeds with its t
95% interval (3 seeds: 4.3 standard errors each side).
"""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import studies
import torch
from carry import CARRIED
from competence import EVAL_SEED, interval, judged

from envs.registry import get_env
from selfplay.commands.experiment import ExperimentConfig, RunSpec, load_experiment
from selfplay.commands.reports.skills import balanced_accuracy
from selfplay.commands.train import holds_config
from selfplay.run import RunRecord, checkpoint_player, scripted_player, write_json
from selfplay.skills import SkillActor, skill_view
from tournaments.competence import YARDSTICK
from tournaments.matches import Game, MatchSpec, PolicyCache

STUDY = Path(__file__).parent.parent / "experiments" / "lander_skills.toml"
EXPLORATION = Path(__file__).parent.parent / "experiments" / "lander_exploration.toml"
FIGURE = Path(__file__).parent.parent / "docs" / "figures" / "skills_curves.png"
GAMES, SIDES, BASE_ARMS = studies.GAMES, studies.SIDES, studies.BASE_ARMS
HELD_OUT = ("rammer", "sniper", "camper")  # the lander's strategies the teams never met in training
IDENTIFY_GAMES = 10  # held-out seeds of greedy games, each played in both colours, for the discriminators' accuracy
TITLE = f"Heterogeneous skills (seed 001), lander SCT: {GAMES} seeds x 2 colours x 2 teams a point"
RATIOS = {"hsl_vs_ppo": ("hsl", "ppo"), "hsl_vs_random_skill": ("hsl", "hsl_random_skill")}


def adopt_clone(spec: RunSpec) -> None:
    """Copy the exploration study's finished clone of the seed into ``spec.out`` where it is the same config
    (from that study's folder, else from what it carried); otherwise the clone trains as usual."""
    if spec.out.exists():
        return
    exploration = load_experiment(EXPLORATION)
    for source in (exploration.out / spec.out.name, CARRIED / "exploration" / spec.out.name):
        if holds_config(source, spec.cfg) and RunRecord.load(source).status == "finished":
            shutil.copytree(source, spec.out)
            print(f"{spec.out}: the exploration study's clone of the same config, from {source}", flush=True)
            return


def train_seed(study_file: Path, seed: int, until: int | None) -> int:
    """Train the seed's runs (its clone adopted or trained, each arm up to ``until`` env steps this time), judge
    every arm checkpoint against the heuristic, and each finished arm's final checkpoint as the metrics say."""
    study = load_experiment(study_file)
    for spec in studies.seed_runs(study, seed):
        if spec.arm in BASE_ARMS:
            adopt_clone(spec)
    studies.train_and_judge(study_file, seed, until)
    for spec in studies.seed_runs(study, seed):
        if spec.arm not in BASE_ARMS and RunRecord.load(spec.out).status == "finished":
            final = spec.cfg.timesteps  # a finished run's last checkpoint
            for opponent in HELD_OUT:
                for side in SIDES:
                    judged(spec.out, final, side, opponent, GAMES)
            if spec.cfg.ppo.skilled:
                identified(spec.out, final)
    return seed


def identified(run: Path, step: int) -> dict[str, dict[str, float]]:
    """Each skill policy's discriminator accuracy at checkpoint ``step`` (``{seat: {accuracy, chance, steps}}``):
    greedy games of each side against the heuristic team on held-out seeds, every step's skill in force against
    ``argmax q(z | o, a)`` of its observation and action (cached as ``OUT/judged/identified-RUN@STEP.json``)."""
    path = run.parent / "judged" / f"identified-{run.name}@{step}.json"
    if path.exists():
        return json.loads(path.read_text())
    info = RunRecord.load(run)
    entry = get_env(info.env)
    cache = PolicyCache({str(run): info.policies})
    seen: dict[str, list] = {}
    for side in info.learning_sides():
        (player,) = checkpoint_player(f"{run}@{step}:{side}")
        for k in range(IDENTIFY_GAMES):
            for leg in (0, 1):
                spec = MatchSpec((player, scripted_player(YARDSTICK)), seed=EVAL_SEED + k, leg=leg)
                _record_skills(Game(spec, entry.make(**info.env_options), entry, cache, False), side, seen)
    result = {}
    for seat, steps in seen.items():
        policy = steps[0][0]
        obs = np.stack([o for _, o, _, _ in steps])
        actions = torch.as_tensor(np.array([a for _, _, a, _ in steps]))
        skills = np.array([z for _, _, _, z in steps])
        with torch.no_grad():
            view = torch.as_tensor(skill_view(obs, skills, np.zeros(len(skills)), policy.skills))
            named = policy.discriminator_logits(view, actions).argmax(dim=1).numpy()
        accuracy, chance = balanced_accuracy(named, skills)
        result[seat] = {"accuracy": accuracy, "chance": chance, "steps": len(skills)}
    write_json(path, result)
    return result


def _record_skills(game: Game, side: str, seen: dict[str, list]) -> None:
    """Play ``game`` out, keeping (policy, observation, action, skill in force) for every skill-driven seat under
    its policy's name (``SIDE_ROLE``: the judged side's role, wherever the game seats it)."""
    while game.env.agents:
        before = {seat: game.obs[seat] for seat in game.env.agents}
        actions = game.act()
        for seat, driver in game.drivers.items():
            if isinstance(driver, SkillActor) and seat in before:
                name = f"{side}_{game.entry.role(seat)}"
                (skill,) = driver.skills_of([(game.slot, seat)])
                seen.setdefault(name, []).append((driver.policy, before[seat], actions[seat], skill))
        game.step(actions)


def final_scores(study: ExperimentConfig) -> pd.DataFrame:
    """One row per finished arm run: ``arm``, ``seed``, its final checkpoint's team-mean score against the
    heuristic and each held-out strategy, ``held_out`` (their mean) and ``overall`` (the mean of all four)."""
    rows = []
    for spec in study.runs():
        if spec.arm in BASE_ARMS or not spec.out.exists() or RunRecord.load(spec.out).status != "finished":
            continue
        final = spec.cfg.timesteps  # a finished run's last checkpoint (carried as its judgements)
        score = {
            opponent: float(np.mean([judged(spec.out, final, side, opponent, GAMES)["score"] for side in SIDES]))
            for opponent in (YARDSTICK, *HELD_OUT)
        }
        held_out = float(np.mean([score[o] for o in HELD_OUT]))
        rows.append({"arm": spec.arm, "seed": spec.seed} | score | {"held_out": held_out})
        rows[-1]["overall"] = float(np.mean(list(score.values())))
    return pd.DataFrame(rows)


def identifiability(study: ExperimentConfig) -> pd.DataFrame:
    """One row per finished skill arm run: ``arm``, ``seed``, ``accuracy`` (balanced) and ``over_chance`` (the
    means over its skill policies)."""
    rows = []
    for spec in study.runs():
        if not spec.cfg.ppo.skilled or not spec.out.exists() or RunRecord.load(spec.out).status != "finished":
            continue
        found = identified(spec.out, spec.cfg.timesteps).values()
        accuracy = float(np.mean([f["accuracy"] for f in found]))
        over = float(np.mean([f["accuracy"] / f["chance"] for f in found]))
        rows.append({"arm": spec.arm, "seed": spec.seed, "accuracy": accuracy, "over_chance": over})
    return pd.DataFrame(rows)


def ratio_lines(finals: pd.DataFrame, seeds: list[int]) -> dict[str, list[float]]:
    """RATIO line -> its per-seed ratios of overall scores, for the lines whose two arms finished every seed.

    :param finals: as :func:`final_scores` gives them
    :param seeds: the study's seeds, in order
    """
    overall = finals.pivot(index="arm", columns="seed", values="overall")
    lines = {}
    for name, (a, b) in RATIOS.items():
        known = {a, b} <= set(overall.index) and set(seeds) <= set(overall.columns)
        if known and overall.loc[[a, b], seeds].notna().all(axis=None):
            num, den = overall.loc[a, seeds].to_numpy(float), overall.loc[b, seeds].to_numpy(float)
            lines[name] = np.divide(num, den, out=np.full(len(seeds), np.nan), where=den > 0).tolist()
    return lines


def case_train(args) -> None:
    studies.train_seeds(args, train_seed)
    case_table(args)


def case_table(args) -> None:
    experiment = studies.restored(args)
    scores = studies.curves(experiment)
    if not scores.empty:
        team = scores.groupby(["arm", "seed", "step"])["score"].mean().unstack("step")
        print(f"score against the heuristic team (mean of red and blue, {GAMES} seeds x 2 colours each), by step:")
        print(team.round(2).to_string())
    finals = final_scores(experiment)
    if finals.empty:
        print("\nno arm has finished: the final scores and the RATIO lines come once every arm reaches its budget")
        return
    print(f"\nfinal checkpoints, score against each strategy ({GAMES} seeds x 2 colours x 2 teams):")
    print(finals.round(2).to_string(index=False))
    overall = finals.pivot(index="arm", columns="seed", values="overall")
    overall["mean [95% t interval]"] = [interval(list(row.dropna())) for _, row in overall.iterrows()]
    print(f"\noverall score (mean over {YARDSTICK} and {', '.join(HELD_OUT)}):\n{overall.round(3).to_string()}")
    seeds = list(experiment.seeds)
    for name, ratios in ratio_lines(finals, seeds).items():
        print(studies.ratio_line(name, ratios))
    identity = identifiability(experiment)
    if not identity.empty:
        games = f"{IDENTIFY_GAMES} seeds x 2 colours of greedy games, balanced over the skills in force"
        print(f"\ndiscriminator accuracy ({games}):\n{identity.round(3).to_string()}")
        hsl = identity[identity["arm"] == "hsl"].sort_values("seed")
        if len(hsl) == len(seeds):
            print(studies.ratio_line("skill_identifiability", hsl["over_chance"].tolist(), "; chance is 1"))


CASES: dict[str, studies.Case] = {
    "train": case_train,
    "table": case_table,
    "figure": functools.partial(studies.case_figure, title=TITLE),
    "report": studies.case_report,
    "carry": studies.case_carry,
}


def main() -> None:
    studies.main(__doc__, CASES, STUDY, "skills", BASE_ARMS, FIGURE)


if __name__ == "__main__":
    main()
