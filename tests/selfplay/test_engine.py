"""The engine's Learner must do exactly what SB3's own PPO.learn does on the same data."""

import json

import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv

from envs import multilander_v0
from envs.controllers import NoopController
from envs.registry import get_env
from envs.seat_env import SeatEnv
from selfplay.config import PPOConfig, TrainConfig
from selfplay.engine import Engine, RewardScaler
from selfplay.paradigms import (
    Paradigm,
    Phase,
    PolicyDriver,
    ScriptedDriver,
    Slot,
    SnapshotDriver,
    build_paradigm,
    parse_driver,
    seat_alone,
)
from selfplay.policies import make_model, snapshot
from selfplay.updates import UpdatePool

SEAT = "red_descender"
PPO_TINY = PPOConfig(n_steps=64, batch_size=32, n_epochs=2, net_arch=(16,))


def seat_env():
    env = multilander_v0.parallel_env(reward="own", max_cycles=100)  # short episodes: truncations inside the test
    ctrl = {a: NoopController(env.observation_space(a), env.action_space(a)) for a in env.possible_agents if a != SEAT}
    return SeatEnv(lambda render_mode=None: multilander_v0.parallel_env(reward="own", max_cycles=100), SEAT, ctrl)


def seat_model(ppo: PPOConfig):
    """A fresh seeded model of the red descender's seat and the seeded one-copy vec env it plays (others noop)."""
    vec = DummyVecEnv([seat_env])
    vec.seed(1)
    probe = multilander_v0.parallel_env()
    model = make_model(ppo, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=1)
    model.set_logger(configure(None, []))
    set_random_seed(5)
    return vec, model


def train_params(
    use_learner: bool, steps: int = 256, ppo: PPOConfig = PPO_TINY, workers: int = 1
) -> dict[str, torch.Tensor]:
    """Parameters after ``steps`` of our learner (``make_learner``; its updates in a worker process when
    ``workers`` > 1) or of the SB3 model's own ``learn``."""
    from selfplay.engine import make_learner

    vec, model = seat_model(ppo)
    if use_learner:
        learner = make_learner("d", model, 1, steps)
        obs = vec.reset()
        learner.begin(obs)
        with UpdatePool([learner], workers) as pool:
            for _ in range(steps):
                obs, r, dones, infos = vec.step(learner.act())
                truncated = [bool(i.get("TimeLimit.truncated")) for i in infos]
                if learner.record(obs, r, dones, truncated, [i.get("terminal_observation") for i in infos]):
                    pool.update([learner])
    else:
        model.set_env(vec)
        model.learn(steps)
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("workers", [1, 2], ids=["updates here", "updates in a worker process"])
def test_learner_reproduces_sb3_learn(workers):
    ours, sb3 = train_params(True, workers=workers), train_params(False)
    initial = train_params(True, steps=0)
    for key in sb3:
        torch.testing.assert_close(ours[key], sb3[key], atol=1e-6, rtol=1e-5)
    assert any(not torch.equal(initial[k], sb3[k]) for k in sb3)  # and training did change them


def test_reward_scaler_matches_running_return_std():
    scaler = RewardScaler(n_envs=1, gamma=0.9)
    rewards = np.random.default_rng(0).normal(size=200)
    returns, seen = 0.0, []
    for r in rewards:
        out = scaler(np.array([r]), [False])
        returns = returns * 0.9 + r
        seen.append(returns)
        np.testing.assert_allclose(out[0], np.clip(r / np.sqrt(np.var(seen) + 1e-8), -10, 10), rtol=0.2)
    assert scaler.state()["count"] > 199


def test_snapshot_is_a_frozen_deep_copy():
    probe = multilander_v0.parallel_env()
    model = make_model(PPO_TINY, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=0)
    frozen = snapshot(model.policy)
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(1.0)
    after = frozen.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert all(not p.requires_grad for p in frozen.parameters())
    obs = np.zeros((3, 32), np.float32)
    actions, _ = frozen.predict(obs, deterministic=True)
    assert actions.shape == (3,)


PPO_LSTM = PPOConfig(policy="MlpLstmPolicy", lstm_hidden_size=8, n_steps=64, batch_size=32, n_epochs=2, net_arch=(16,))


@pytest.mark.parametrize("workers", [1, 2], ids=["updates here", "updates in a worker process"])
def test_recurrent_learner_reproduces_recurrent_ppo_learn(workers):
    ours, contrib = train_params(True, 192, PPO_LSTM, workers), train_params(False, 192, PPO_LSTM)
    initial = train_params(True, 0, PPO_LSTM)
    for key in contrib:
        torch.testing.assert_close(ours[key], contrib[key], atol=1e-6, rtol=1e-5)
    assert any(not torch.equal(initial[k], contrib[k]) for k in contrib)
    assert any("lstm" in k for k in contrib)


def test_recurrent_snapshot_is_a_frozen_deep_copy_with_its_lstm():
    probe = multilander_v0.parallel_env()
    model = make_model(PPO_LSTM, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=0)
    frozen = snapshot(model.policy)
    assert frozen.lstm_actor.hidden_size == 8
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(1.0)
    assert all(torch.equal(before[k], v) for k, v in frozen.state_dict().items())


def test_drivers_round_trip_through_their_text():
    for driver in (
        PolicyDriver("red_descender"),
        SnapshotDriver("car"),
        ScriptedDriver("noop"),
        ScriptedDriver("heuristic"),
    ):
        assert parse_driver(str(driver)) == driver
    assert (str(PolicyDriver("car")), str(SnapshotDriver("car")), str(ScriptedDriver("random"))) == (
        "policy:car",
        "snapshot:car",
        "random",
    )
    for text in ("", "policy:", "snapshot:", "league:car"):
        with pytest.raises(ValueError, match="unknown driver"):
            parse_driver(text)


STORED_SCHEDULE = json.loads("""{"frozen": [], "name": "selfplay", "phases": [{"deterministic_opponents": true,
  "env_options": {}, "name": "selfplay", "rotation_rollouts": 1, "slots": [
  {"drivers": {"car_0": "policy:car", "car_1": "snapshot:car"}, "learners": ["car"], "pool_drivers": {}},
  {"drivers": {"car_0": "snapshot:car", "car_1": "policy:car"}, "learners": ["car"], "pool_drivers": {}}],
  "steps": 50000}], "players": {"car": {"car": "car"}}, "policies": {"car": "car_0"}, "rotation": "round_robin"}""")
"""run.json's "schedule" of a racing selfplay run, as written before drivers were typed."""


def test_a_stored_schedule_loads_and_is_written_back_the_same():
    paradigm = Paradigm.from_dict(STORED_SCHEDULE)
    assert paradigm.phases[0].slots[1].drivers == {"car_0": SnapshotDriver("car"), "car_1": PolicyDriver("car")}
    assert paradigm.phases[0].deterministic_opponents and paradigm.policies == {"car": "car_0"}
    assert json.loads(json.dumps(paradigm.to_dict())) == STORED_SCHEDULE


@pytest.mark.parametrize(
    "env, name",
    [("lander", p) for p in ("single", "sct", "fot", "selfplay", "foundation")]
    + [("racing", p) for p in ("single", "sct", "fot", "selfplay", "alternating")],
)
def test_every_paradigm_round_trips_through_run_json(env, name):
    cfg = TrainConfig.from_dict(
        {"env": env, "paradigm": name, "pool": "history" if name in ("fot", "selfplay") else "latest"}
    )
    paradigm = build_paradigm(cfg, get_env(env), get_env(env).make())
    stored = json.loads(json.dumps(paradigm.to_dict()))
    drivers = [d for phase in stored["phases"] for slot in phase["slots"] for d in slot["drivers"].values()]
    assert all(isinstance(d, str) for d in drivers)  # run.json keeps the driver text
    assert Paradigm.from_dict(stored) == paradigm


def test_engine_sets_every_attribute_in_init_and_refuses_what_is_not_a_driver():
    probe = multilander_v0.parallel_env()
    model = make_model(PPO_TINY, probe.observation_space(SEAT), probe.action_space(SEAT), 1, seed=0)
    model.set_logger(configure(None, []))
    paradigm = seat_alone(list(probe.possible_agents), SEAT, "d", 64, {"reward": "own"})
    engine = Engine("lander", paradigm, {"d": model}, 1, seed=0, env_options={"max_cycles": 40})
    attributes = set(vars(engine))
    engine.run()
    assert set(vars(engine)) == attributes and engine.state.env_steps == 64
    assert engine.learner_seat == {"d": SEAT} and set(engine.drivers) == set(probe.possible_agents) - {SEAT}
    text_driver = Phase("old", 64, (Slot({SEAT: "policy:d"}, ("d",)),))  # a string where a driver belongs
    bad = Paradigm("single", "simultaneous", {"d": SEAT}, (), (text_driver,), {})
    with pytest.raises(TypeError, match="not a driver"):
        Engine("lander", bad, {"d": model}, 1, seed=0).run()


def _filled_learners(seeds, ppo: PPOConfig, n_envs: int = 2):
    """Learners of one network shape with a complete rollout each, of the same random data."""
    from selfplay.engine import make_learner

    probe = multilander_v0.parallel_env()
    learners = []
    for s in seeds:
        model = make_model(ppo, probe.observation_space(SEAT), probe.action_space(SEAT), n_envs, seed=s)
        model.set_logger(configure(None, []))
        learners.append(make_learner(f"p{s}", model, n_envs, 10**5, seed=s))
    rng = np.random.default_rng(0)
    for lrn in learners:
        lrn.begin(rng.normal(size=(n_envs, 32)).astype(np.float32))
    while True:
        full = []
        obs, r, ended = rng.normal(size=(n_envs, 32)).astype(np.float32), rng.normal(size=n_envs), rng.random(n_envs)
        for lrn in learners:
            lrn.act()
            full.append(lrn.record(obs, r, ended < 0.02, [False] * n_envs, [None] * n_envs))
        if all(full):
            return learners


def test_fused_updates_reproduce_each_models_own_train():
    """Three same-shaped policies trained as one stacked computation end where SB3's train() of each leaves them:
    parameters, Adam states, minibatch streams and the logged losses."""
    from selfplay.fused_ppo import fusion_key
    from selfplay.updates import train_unit

    ppo = PPOConfig(n_steps=128, batch_size=32, n_epochs=3, net_arch=(16, 16))
    if True:
        torch.manual_seed(0)
        own = _filled_learners((0, 1, 2), ppo)
        torch.manual_seed(0)
        fused = _filled_learners((0, 1, 2), ppo)
        assert len({fusion_key(lrn.model) for lrn in fused}) == 1 and fusion_key(fused[0].model) is not None
        for lrn in own:
            lrn.update()
        for lrn in fused:
            lrn.prepare_update()
        states = train_unit([lrn.model for lrn in fused], [lrn.rng_state for lrn in fused])
        for a, b, state in zip(own, fused, states):
            b.rng_state = state
            b.finish_update()
            for key, value in a.model.policy.state_dict().items():
                torch.testing.assert_close(b.model.policy.state_dict()[key], value, atol=1e-6, rtol=1e-5)
            adam_a, adam_b = a.model.policy.optimizer.state_dict(), b.model.policy.optimizer.state_dict()
            for i, st in adam_a["state"].items():
                torch.testing.assert_close(adam_b["state"][i]["exp_avg_sq"], st["exp_avg_sq"], atol=1e-8, rtol=1e-4)
                assert float(adam_b["state"][i]["step"]) == float(st["step"]) == ppo.n_epochs * 128 * 2 // 32
            assert np.array_equal(a.rng_state["state"]["key"], b.rng_state["state"]["key"])
            logs_a, logs_b = a.model.logger.name_to_value, b.model.logger.name_to_value
            assert logs_a.keys() == logs_b.keys()
            for key in logs_a:
                assert logs_b[key] == pytest.approx(logs_a[key], rel=1e-4, abs=1e-6), key


def test_stacked_acting_draws_what_each_policy_draws():
    from selfplay.fused_ppo import FusedActor

    probe = multilander_v0.parallel_env()
    policies = [
        make_model(PPO_TINY, probe.observation_space(SEAT), probe.action_space(SEAT), 4, s).policy for s in (0, 1)
    ]
    obs = [np.random.default_rng(s).normal(size=(4, 32)).astype(np.float32) for s in (0, 1)]
    actor = FusedActor()
    torch.manual_seed(3)
    stacked = actor(policies, obs)
    torch.manual_seed(3)
    with torch.no_grad():
        own = [p(torch.as_tensor(o)) for p, o in zip(policies, obs)]
    for (a, v, lp), (a2, v2, lp2) in zip(stacked, own):
        assert torch.equal(a, a2)
        torch.testing.assert_close(v, v2)
        torch.testing.assert_close(lp, lp2)
    with torch.no_grad():  # a changed policy is seen after clear(): the stacked weights follow its parameters
        policies[1].action_net.bias.add_(torch.arange(6.0)[: policies[1].action_net.bias.numel()])
    actor.clear()
    torch.manual_seed(3)
    after = actor(policies, obs)
    assert torch.equal(after[0][2], stacked[0][2]) and not torch.equal(after[1][2], stacked[1][2])
