"""HSL skills (seed 001): one skill with zero weights is PPO; the selector acts every k steps and afresh at each
episode; r_m's closed form; the discriminator tells forced skills apart; checkpoints load without unpickling and
play; bad settings are refused in one line."""

import math

import numpy as np
import pandas as pd
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger

from selfplay import sb3_internals
from selfplay.commands.cli import main
from selfplay.learners import SkillLearner, make_learner, train_with_rng
from selfplay.policies import placeholder_vec_env
from selfplay.skills import SkillActor, SkillPolicy, SkillPPO, SkillTrack, skill_observation_space, skill_view
from tests.conftest import run_json

SEAT = spaces.Box(-1, 1, (6,), np.float32)
SKILL = ["--set", "ppo.policy=SkillPolicy", "--set", "ppo.skills=3", "--set", "ppo.skill_period=5"]


def skill_model(skills: int, action_space: spaces.Space, n_envs: int = 2, **kwargs) -> SkillPPO:
    """A seeded SkillPPO on :data:`SEAT`'s view, rollouts of 16 steps per copy."""
    env = placeholder_vec_env(skill_observation_space(SEAT, skills), action_space, n_envs)
    policy_kwargs = {"skills": skills, "period": 4, "net_arch": [16]} | kwargs.pop("policy_kwargs", {})
    return SkillPPO(
        SkillPolicy, env, n_steps=16, batch_size=8, n_epochs=2, seed=3, policy_kwargs=policy_kwargs, **kwargs
    )


def fill_rollout(learner, rng: np.random.Generator) -> list[np.ndarray]:
    """One rollout of random observations and rewards through ``learner`` (a copy's episode ends at step 9)."""
    rewards = []
    learner.begin(rng.uniform(-1, 1, (learner.n_envs, 6)).astype(np.float32))
    for t in range(16):
        learner.act()
        rewards.append(rng.normal(size=learner.n_envs).astype(np.float32))
        ended = [t == 9] + [False] * (learner.n_envs - 1)
        nxt = rng.uniform(-1, 1, (learner.n_envs, 6)).astype(np.float32)
        full = learner.record(nxt, rewards[-1], ended, [False] * learner.n_envs, [None] * learner.n_envs)
    assert full
    return rewards


def test_one_skill_with_zero_weights_stores_the_games_rewards_and_updates_as_sb3s_ppo():
    mine = skill_model(1, spaces.Discrete(3), skill_beta_m=0.0, skill_beta_s=0.0)
    plain = PPO(SkillPolicy, mine.env, n_steps=16, batch_size=8, n_epochs=2, seed=3, policy_kwargs=mine.policy_kwargs)
    plain.policy.load_state_dict(mine.policy.state_dict())
    before = {k: v.clone() for k, v in mine.policy.state_dict().items()}
    learner = make_learner("x", mine, 2, 1000, seed=1)
    assert isinstance(learner, SkillLearner)
    rewards = fill_rollout(learner, np.random.default_rng(0))
    buffer = mine.rollout_buffer
    assert np.array_equal(buffer.rewards, np.stack(rewards))  # no intrinsic reward at zero weights
    with torch.no_grad():  # the stored log-probability is the actor's: log pi_sel of one skill is 0
        views = torch.as_tensor(buffer.observations.reshape(32, -1))
        actor = mine.policy.get_distribution(views).log_prob(torch.as_tensor(buffer.actions.reshape(-1)))
    assert torch.allclose(actor, torch.as_tensor(buffer.log_probs.reshape(-1)), atol=1e-6)
    learner.prepare_update()
    for key, value in vars(buffer).items():
        if isinstance(value, np.ndarray):
            setattr(plain.rollout_buffer, key, value.copy())
    plain.rollout_buffer.full, plain.rollout_buffer.generator_ready = True, False
    sb3_internals.set_progress_remaining(plain, sb3_internals.progress_remaining(mine))
    plain.set_logger(Logger(None, []))
    train_with_rng(mine, learner.rng_state)
    train_with_rng(plain, learner.rng_state)
    ours, theirs = mine.policy.state_dict(), plain.policy.state_dict()
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)
    assert not all(torch.equal(ours[k], before[k]) for k in ours)  # it did learn


def test_the_selector_chooses_only_every_k_steps_and_afresh_at_each_episode(monkeypatch):
    policy = skill_model(3, spaces.Discrete(3)).policy
    asked = []
    select = policy.select
    monkeypatch.setattr(policy, "select", lambda obs, det: asked.append(len(obs)) or select(obs, det))
    track, rng = SkillTrack(policy.period), np.random.default_rng(1)
    deciding, skills = [], []
    for t in range(12):
        if t == 6:
            track.start([1])  # stream 1's episode ends after its sixth step
        view = track.choose(policy, rng.uniform(-1, 1, (2, 6)), [0, 1], deterministic=False)
        deciding.append(view[:, -1].tolist())
        skills.append(view[:, 6:9].argmax(axis=1).tolist())
    decisions = np.array(deciding)
    assert np.flatnonzero(decisions[:, 0]).tolist() == [0, 4, 8]
    assert np.flatnonzero(decisions[:, 1]).tolist() == [0, 4, 6, 10]
    assert asked == [2, 2, 1, 1, 1]  # the selector ran for the streams whose choice was due, and only then
    for stream, starts in ((0, [0, 4, 8]), (1, [0, 4, 6, 10])):
        for a, b in zip(starts, [*starts[1:], 12]):
            assert len({skills[t][stream] for t in range(a, b)}) == 1  # a skill holds until the next choice


def test_a_learner_chooses_every_k_steps_of_each_episode_and_stores_the_skill_with_every_sample():
    learner = make_learner("x", skill_model(3, spaces.Discrete(3)), 2, 1000, seed=1)
    fill_rollout(learner, np.random.default_rng(7))  # copy 0's episode ends after its tenth step
    views = learner.model.rollout_buffer.observations  # (16 steps, 2 copies, 6 + 3 + 1)
    assert np.flatnonzero(views[:, 0, -1]).tolist() == [0, 4, 8, 10, 14]
    assert np.flatnonzero(views[:, 1, -1]).tolist() == [0, 4, 8, 12]
    skills = views[:, 1, 6:9].argmax(axis=1)
    assert all(len(set(skills[a : a + 4])) == 1 for a in (0, 4, 8, 12))
    assert (views[:, :, 6:9].sum(axis=2) == 1).all()  # one skill in force on every sample


@pytest.mark.parametrize("action_space", [spaces.Discrete(3), spaces.Box(-1, 1, (2,), np.float32)])
def test_the_rollout_stores_the_log_probabilities_and_values_the_update_recomputes(action_space):
    """On-policy with M > 1: every stored sample's joint log-probability and value are what evaluate_actions
    gives for it, decision steps (the selector's part) and a finished episode included."""
    learner = make_learner("x", skill_model(3, action_space), 2, 1000, seed=1)
    fill_rollout(learner, np.random.default_rng(8))
    buffer = learner.model.rollout_buffer
    views = torch.as_tensor(buffer.observations.reshape(32, -1))
    actions = torch.as_tensor(buffer.actions.reshape(32, -1))
    if isinstance(action_space, spaces.Discrete):
        actions = actions[:, 0].long()
    with torch.no_grad():
        values, log_prob, _ = learner.model.policy.evaluate_actions(views, actions)
    assert torch.allclose(log_prob, torch.as_tensor(buffer.log_probs.reshape(-1)), atol=1e-5)
    assert torch.allclose(values.flatten(), torch.as_tensor(buffer.values.reshape(-1)), atol=1e-5)
    assert views[:, -1].sum() >= 8  # decision steps are among them


def test_the_joint_log_probability_is_the_selectors_and_the_actors_at_decision_steps():
    policy = skill_model(3, spaces.Discrete(3)).policy
    rng = np.random.default_rng(2)
    view = torch.as_tensor(skill_view(rng.uniform(-1, 1, (4, 6)), np.array([0, 1, 2, 1]), np.array([1, 0, 1, 0]), 3))
    actions = torch.tensor([0, 2, 1, 1])
    _, joint, _ = policy.evaluate_actions(view, actions)
    actor = policy.get_distribution(view).log_prob(actions)
    chosen = torch.tensor([0, 1, 2, 1])
    selector = torch.log_softmax(policy.selector_logits(view[:, :6]), dim=1)[torch.arange(4), chosen]
    assert torch.allclose(joint, actor + torch.tensor([1.0, 0, 1, 0]) * selector)
    values = policy.predict_values(view)  # the critic ignores the skill chosen at a decision step...
    other = view.clone()
    other[:, 6:9] = torch.eye(3)[[2, 0, 0, 2]]
    changed = policy.predict_values(other)
    assert torch.allclose(values[[0, 2]], changed[[0, 2]]) and not torch.allclose(values[[1, 3]], changed[[1, 3]])


def _set_head(layer: torch.nn.Linear, bias) -> None:
    with torch.no_grad():
        layer.weight.zero_()
        layer.bias.copy_(torch.as_tensor(bias, dtype=torch.float32))


@pytest.mark.parametrize("action_space", [spaces.Discrete(2), spaces.Box(-1, 1, (2,), np.float32)])
def test_r_m_and_r_s_match_their_closed_form_on_a_toy_distribution(action_space):
    policy = skill_model(3, action_space).policy
    _set_head(policy.discriminator[-1], np.log([0.7, 0.2, 0.1]))  # q(z|o,a) = (0.7, 0.2, 0.1) everywhere
    _set_head(policy.selector[-1], np.zeros(16))  # the selector: uniform over the 3 skills
    if isinstance(action_space, spaces.Discrete):
        _set_head(policy.action_net, np.log([0.6, 0.4]))  # pi(a|o,z) = (0.6, 0.4)
        actions, log_pi = torch.tensor([1, 0]), np.log([0.4, 0.6])
    else:
        _set_head(policy.action_net, np.zeros(2))  # N(0, 1) per dimension (log_std starts at 0)
        actions = torch.tensor([[0.5, -1.0], [0.0, 0.0]])
        log_pi = (-(actions**2) / 2 - 0.5 * math.log(2 * math.pi)).sum(dim=1).numpy()
    view = torch.as_tensor(skill_view(np.zeros((2, 6)), np.array([0, 2]), np.array([1, 0]), 3))
    r_m, r_s = policy.intrinsic_rewards(view, actions)
    expected = np.log([0.7, 0.1]) - log_pi + math.log(3)
    assert r_m.detach().numpy() == pytest.approx(expected, abs=1e-5)
    assert r_s.detach().numpy() == pytest.approx([math.log(3), 0.0], abs=1e-5)  # -log(1/3) at the decision only


def test_the_discriminator_beats_chance_where_the_skills_force_the_actions():
    """Actions that are the skills themselves: q(z|o,a) learns to read them (held-out accuracy, chance 1/4)."""
    model = skill_model(4, spaces.Discrete(4), n_envs=8)
    sb3_internals.setup_learn(model, 10_000)
    rng = np.random.default_rng(3)

    def samples(n: int):
        skills = rng.integers(4, size=n)
        return skill_view(rng.uniform(-1, 1, (n, 6)), skills, rng.integers(2, size=n), 4), skills

    buffer = model.rollout_buffer
    for _ in range(10):
        buffer.reset()
        for _ in range(16):
            view, skills = samples(8)
            zeros = torch.zeros(8)
            buffer.add(view, skills[:, None], np.zeros(8), np.zeros(8), zeros, zeros)
        buffer.compute_returns_and_advantage(torch.zeros(8), np.zeros(8))
        model.train()
    view, skills = samples(512)
    with torch.no_grad():
        logits = model.policy.discriminator_logits(torch.as_tensor(view), torch.as_tensor(skills))
    assert (logits.argmax(dim=1).numpy() == skills).mean() > 0.9
    assert model.logger.name_to_value["train/skill_discriminator_accuracy"] > 0.5


def test_random_skill_draws_uniformly_seeded_by_the_observation_and_has_no_selector_gradient():
    policy = skill_model(4, spaces.Discrete(3), policy_kwargs={"random_skill": True}).policy
    obs = torch.as_tensor(np.random.default_rng(4).uniform(-1, 1, (400, 6)), dtype=torch.float32)
    greedy = policy.select(obs, deterministic=True)
    assert torch.equal(greedy, policy.select(obs, deterministic=True))  # the same observation, the same skill
    order = torch.randperm(400, generator=torch.Generator().manual_seed(0))
    assert torch.equal(greedy[order], policy.select(obs[order], deterministic=True))  # whatever the batching
    assert np.bincount(greedy.numpy(), minlength=4).min() > 60  # near 100 each
    view = torch.as_tensor(skill_view(obs.numpy(), greedy.numpy(), np.ones(400), 4))
    assert torch.equal(policy.selection_log_prob(view), torch.zeros(400))


def test_skill_checkpoints_record_their_settings_load_without_unpickling_and_play(tmp_path, tiny):
    from selfplay.checkpoints import load_policy
    from selfplay.run import RunRecord

    out = tmp_path / "hsl"
    argv = ["train", "--paradigm", "sct", "--timesteps", "128", "--n-envs", "2", "--out", str(out)]
    assert main([*argv, *SKILL, "--set", "ppo.skill_beta_m=0.1", *tiny]) == 0
    recorded = run_json(out)["policies"]["red_attacker"]
    assert (recorded["algo"], recorded["skills"], recorded["skill_period"]) == ("skill_ppo", 3, 5)
    assert (recorded["skill_beta_m"], recorded["skill_beta_s"], recorded["random_skill"]) == (0.1, 0.01, False)
    logs = pd.read_csv(out / "logs" / "red_attacker" / "progress.csv")
    shares = logs[[f"skills/share_{z}" for z in range(3)]].sum(axis=1)
    assert shares.to_numpy() == pytest.approx(1.0) and np.isfinite(logs["train/skill_discriminator_loss"]).all()
    zip_path = out / "checkpoints" / "128" / "red_attacker.zip"
    safe = load_policy(zip_path, RunRecord.load(out).policies["red_attacker"])
    trusted = SkillPPO.load(zip_path, device="cpu").policy
    assert isinstance(safe, SkillPolicy) and (safe.skills, safe.period) == (3, 5)
    mine, theirs = safe.state_dict(), trusted.state_dict()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)
    actor = SkillActor(safe)
    obs = np.random.default_rng(5).uniform(-1, 1, (4, safe.features_extractor.obs_dim)).astype(np.float32)
    assert actor.predict(obs, deterministic=True)[0].shape == (4,) and set(actor.skills_of(range(4))) <= {0, 1, 2}
    assert main(["play", "--players", str(out), "heuristic", "--no-gif", "--out", str(tmp_path / "p.gif")]) == 0


def test_skill_policies_train_the_same_in_a_worker_process(tmp_path, tiny):
    found = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        argv = ["train", "--paradigm", "sct", "--timesteps", "128", *tiny, "--workers", workers, "--out", str(out)]
        assert main([*argv, *SKILL]) == 0
        found.append(SkillPPO.load(out / "checkpoints" / "128" / "red_descender.zip", device="cpu").policy)
    ours, theirs = found[0].state_dict(), found[1].state_dict()
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)


@pytest.mark.parametrize(
    "sets, message",
    [
        (["ppo.skills=1"], "skills must be at least 2"),
        (["ppo.skill_period=0"], "skill_period at least 1"),
        (["ppo.skill_beta_s=-0.1"], "skill_beta_m and skill_beta_s must be >= 0"),
        (["ppo.epsilon=0.1"], "exploration settings need MlpPolicy or CnnPolicy, not SkillPolicy"),
        (["env_options.obs_type=pixels"], "SkillPolicy reads vector observations"),
    ],
)
def test_bad_skill_settings_are_refused_in_one_line(tmp_path, capsys, sets, message):
    out = tmp_path / "x"
    extra = [a for s in sets for a in ("--set", s)]
    argv = ["train", "--env", "racing", "--paradigm", "sct", "--out", str(out), "--no-progress", *SKILL, *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_a_skill_policy_starts_from_an_mlp_clone_acting_as_it_whatever_the_skill(tmp_path, tiny):
    clone, out = tmp_path / "clone", tmp_path / "hsl"
    settings = ["--set", "imitate_rounds=2", "--set", "ppo.net_arch=16", "--no-progress", "--workers", "1"]
    assert main(["train", "--paradigm", "imitate", "--timesteps", "600", "--out", str(clone), *settings]) == 0
    argv = ["train", "--paradigm", "sct", "--timesteps", "64", "--init", str(clone), "--out", str(out)]
    assert main([*argv, *SKILL, *tiny]) == 0  # paying its KL to the clone, which sees the observations alone
    theirs = PPO.load(clone / "checkpoints" / "600" / "attacker.zip", device="cpu").policy
    mine = SkillPPO.load(out / "checkpoints" / "0" / "red_attacker.zip", device="cpu").policy
    obs = np.random.default_rng(6).uniform(-1, 1, (8, mine.features_extractor.obs_dim)).astype(np.float32)
    expected = theirs.get_distribution(torch.as_tensor(obs)).distribution.probs
    for z in range(3):
        for deciding in (0, 1):
            view = torch.as_tensor(skill_view(obs, np.full(8, z), np.full(8, deciding), 3))
            assert torch.allclose(mine.get_distribution(view).distribution.probs, expected, atol=1e-6)
    first = pd.read_csv(out / "logs" / "red_attacker" / "progress.csv")["clone/kl"].iloc[0]
    assert abs(first) < 1e-5  # the first rollout acts as the clone: no KL, whatever the selector's choices


def test_a_skill_policy_started_from_an_mlp_run_keeps_its_adam_moments(tmp_path, tiny):
    from stable_baselines3.common.save_util import load_from_zip_file

    source, out = tmp_path / "mlp", tmp_path / "hsl"
    assert main(["train", "--paradigm", "sct", "--timesteps", "64", "--out", str(source), *tiny]) == 0
    argv = ["train", "--paradigm", "sct", "--timesteps", "64", "--init", str(source), "--out", str(out)]
    assert main([*argv, *SKILL, *tiny]) == 0
    _, mine, _ = load_from_zip_file(out / "checkpoints" / "0" / "red_attacker.zip", load_data=False)
    _, theirs, _ = load_from_zip_file(source / "checkpoints" / "64" / "red_attacker.zip", load_data=False)
    policy = SkillPPO.load(out / "checkpoints" / "0" / "red_attacker.zip", device="cpu").policy
    names = [n for n, _ in policy.named_parameters()]
    for layer in ("mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight", "action_net.weight"):
        moments = mine["policy.optimizer"]["state"][names.index(layer)]
        their_moments = theirs["policy.optimizer"]["state"][list(theirs["policy"]).index(layer)]
        width = their_moments["exp_avg_sq"].shape[1]
        assert torch.equal(moments["exp_avg_sq"][:, :width], their_moments["exp_avg_sq"])
        assert not moments["exp_avg_sq"][:, width:].any() and float(moments["step"]) == float(their_moments["step"])
    assert names.index("selector.0.weight") not in mine["policy.optimizer"]["state"]  # the new parts start fresh
