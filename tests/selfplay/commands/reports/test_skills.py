"""The report's skill tables and timeline (seed 001), and the records' skill column."""

import numpy as np
import pandas as pd
import pytest

from selfplay.commands.cli import main
from selfplay.commands.reports import figures, skills
from tests.conftest import TINY


def records_of(skill_rows: dict[str, list[int]], episode: int = 0) -> pd.DataFrame:
    """A records table of one game: seat -> its skill per step."""
    frames = []
    for seat, per_step in skill_rows.items():
        role = seat.split("_")[1]
        frames.append(
            pd.DataFrame(
                {"episode": episode, "contender": "hsl:red", "group": "hsl", "seat": seat, "role": role}
                | {"t": np.arange(len(per_step)), "skill": per_step}
            )
        )
    return pd.concat(frames, ignore_index=True)


def test_shares_switches_and_metrics_by_skill():
    records = records_of({"red_descender": [0, 0, 0, 1, 1, 1, 0, 0], "red_attacker": [2, 2, 2, 2, 2, 2, 2, 2]})
    shares = skills.skill_shares(records).set_index(["role", "skill"])["share"]
    assert shares.to_dict() == {("attacker", 2): 1.0, ("descender", 0): 0.625, ("descender", 1): 0.375}
    switching = skills.switches(records).set_index("role")
    assert switching.loc["descender", "switches_per_100_steps"] == 25.0  # 2 changes in 8 steps
    assert switching.loc["attacker", "distinct_per_game"] == 1
    steps = records.assign(height=np.arange(16.0))
    means = skills.by_skill(steps, ["height"]).set_index(["role", "skill"])
    assert means.loc[("descender", 1), "height"] == 4.0 and means.loc[("descender", 1), "steps"] == 3


def test_nmi_is_one_where_the_skill_is_the_label_and_near_zero_where_it_is_unrelated():
    rng = np.random.default_rng(0)
    skill = rng.integers(2, size=2000).tolist()
    records = records_of({"red_descender": skill})
    labels = pd.DataFrame(
        {"same": np.array(skill) == 1, "unrelated": rng.random(2000) < 0.5, "never": np.zeros(2000, bool)},
        index=records.index,
    )
    nmi = skills.skill_label_nmi(records, labels).set_index("label")["nmi"]
    assert nmi["same"] == pytest.approx(1.0) and nmi["unrelated"] < 0.01 and np.isnan(nmi["never"])


def test_the_timeline_draws_every_skill_seat_and_rows_without_skills_are_left_out(tmp_path):
    records = records_of({"red_descender": [0, 0, 1, 1, 3], "red_attacker": [2, 2, 2, 0, 0]})
    records = pd.concat([records, records_of({"blue_descender": [-1] * 5})], ignore_index=True)
    assert set(skills.skill_rows(records)["seat"]) == {"red_descender", "red_attacker"}
    path = figures.skill_timelines(records, tmp_path / "timeline.png", step_seconds=0.04)
    assert path.stat().st_size > 5000


def test_evaluation_records_the_skill_each_seat_acted_with(tmp_path):
    from envs.registry import get_env
    from selfplay.commands.reports.evaluation import skills_in_force
    from selfplay.run import RunRecord, checkpoint_player, scripted_player
    from tournaments.matches import Game, MatchSpec, PolicyCache

    out = tmp_path / "hsl"
    sets = ["--set", "ppo.policy=SkillPolicy", "--set", "ppo.skill_period=3"]
    assert main(["train", "--paradigm", "selfplay", "--timesteps", "64", "--out", str(out), *sets, *TINY]) == 0
    entry = get_env("lander")
    cache = PolicyCache({str(out): RunRecord.load(out).policies})
    (player,) = checkpoint_player(str(out))
    game = Game(MatchSpec((player, scripted_player("heuristic")), seed=3, leg=0), entry.make(), entry, cache, False)
    seats = list(game.env.possible_agents)
    assert (skills_in_force(game, seats) == -1).all()  # before the first step no skill is chosen yet
    seen = []
    for _ in range(7):
        game.step(game.act())
        seen.append(skills_in_force(game, seats))
    mine = [seats.index(s) for s in game.seats[0]]
    theirs = [seats.index(s) for s in game.seats[1]]
    found = np.stack(seen)
    assert (found[:, theirs] == -1).all() and (found[:, mine] >= 0).all() and (found[:, mine] < 4).all()
    for k in mine:  # chosen at steps 0, 3 and 6, held in between
        assert len(set(found[0:3, k])) == 1 and len(set(found[3:6, k])) == 1


def test_identifiability_is_balanced_over_the_skills_in_force_so_a_constant_guess_scores_chance():
    import torch
    from gymnasium import spaces

    from selfplay.policies import placeholder_vec_env
    from selfplay.skills import SkillPolicy, SkillPPO, skill_observation_space

    seat = spaces.Box(-1, 1, (3,), np.float32)
    env = placeholder_vec_env(skill_observation_space(seat, 4), spaces.Discrete(2), 1)
    policy = SkillPPO(SkillPolicy, env, n_steps=8, batch_size=4, policy_kwargs={"skills": 4}).policy
    head = policy.discriminator[-1]
    with torch.no_grad():  # it always names skill 1, the skill of 5 steps in 8
        head.weight.zero_()
        head.bias.copy_(torch.tensor([0.0, 5.0, 0.0, 0.0]))
    records = records_of({"red_descender": [1, 1, 1, 0, 2, 1, 3, 1]})
    records = records.assign(obs_0=0.1, obs_1=0.2, obs_2=0.3, action=0)
    found = skills.identifiability(records, {("hsl:red", "descender"): policy}).iloc[0]
    assert (found["accuracy"], found["chance"], found["over_chance"], found["steps"]) == (0.25, 0.25, 1.0, 8)
    named, skill = np.array([0, 0, 1, 1, 1, 2]), np.array([0, 1, 1, 1, 1, 2])
    assert skills.balanced_accuracy(named, skill) == pytest.approx(((1 + 0.75 + 1) / 3, 1 / 3))
