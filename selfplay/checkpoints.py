"""Load a policy from an SB3 checkpoint zip without unpickling anything from it.

SB3's ``PPO.load`` unpickles (cloudpickle) the ``:serialized:`` entries of the
zip's ``data`` file, so a downloaded checkpoint could run code. Here the
weights come from ``policy.pth`` through ``torch.load(weights_only=True)``
and the architecture from the run's ``run.json`` (plain JSON) and our own
code; ``data`` is never read. MlpPolicy, CnnPolicy, LosiPolicy and SkillPolicy (PPO, PPOKLPenalty, their LOSI
and HSL variants)
and sb3-contrib's MlpLstmPolicy and CnnLstmPolicy (RecurrentPPO) load this way.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from selfplay.config import CONTEXT_ENCODERS, POLICY_TYPES, PPOConfig
from selfplay.errors import UsageError
from selfplay.observations import policy_observation_space
from selfplay.policies import ACTIVATIONS, POLICY_CLASSES, algo_key, losi_sizes, network_kwargs, skill_settings
from selfplay.run import PolicyRecord
from selfplay.skills import skill_observation_space
from selfplay.space_signatures import space_from_signature

ALGOS_OF = {p: tuple(algo_key(PPOConfig(algo=a, policy=p)) for a in ("ppo", "ppo_klpen")) for p in POLICY_TYPES}
"""policy_class -> the algorithms (run.json ``algo``) whose checkpoints hold it."""


def zip_weights(path: Path) -> dict[str, torch.Tensor]:
    """The policy weights of the SB3 zip ``path`` (its ``policy.pth``, read as tensors only); UsageError if the zip
    is damaged or holds anything else.

    :param path: an SB3 checkpoint zip
    """
    try:
        with zipfile.ZipFile(path) as z:
            if "policy.pth" not in z.namelist():
                raise UsageError(f"{path} is corrupt or truncated, or not an SB3 checkpoint: no policy.pth")
            raw = z.read("policy.pth")
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise UsageError(f"{path} is corrupt or truncated: {e}") from None
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - the unpickler refuses anything but tensors; any failure means reject
        raise UsageError(f"{path}: refusing policy.pth that is not plain weights ({type(e).__name__})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UsageError(f"{path}: policy.pth does not hold a state dict of tensors")
    return state


def load_policy(path: Path, record: PolicyRecord) -> ActorCriticPolicy:
    """The policy stored at ``path``, built from its ``run.json`` ``record``; UsageError if anything is off.

    :param path: an SB3 checkpoint zip (a run's ``checkpoints/STEP/NAME.zip``); only its ``policy.pth`` is read
    :param record: the policy's entry in the run's ``run.json``: its algorithm, policy class, spaces and network
        sizes, which the weights must fit exactly
    :return: the policy on the CPU, in evaluation mode (``set_training_mode(False)``)
    """
    path = Path(path)
    if not path.exists():
        raise UsageError(f"checkpoint missing: {path}")
    policy_class = record.policy_class
    if policy_class not in ALGOS_OF or record.algo not in ALGOS_OF[policy_class]:
        raise UsageError(f"{path}: unsupported policy {record.algo}/{policy_class}")
    if record.activation not in ACTIVATIONS:
        raise UsageError(f"{path}: unsupported activation {record.activation!r} in run.json")
    frame_stack = record.frame_stack
    if not isinstance(frame_stack, int) or frame_stack < 1:
        raise UsageError(f"{path}: bad frame_stack {frame_stack!r} in run.json")
    state = zip_weights(path)
    seat_space, action_space = space_from_signature(record.observation_space), space_from_signature(record.action_space)
    losi = None
    if policy_class == "LosiPolicy":
        window, prototypes = record.context_window, record.losi_prototypes
        if not isinstance(window, int) or window < 2 or not isinstance(prototypes, int) or prototypes < 2:
            raise UsageError(f"{path}: bad LOSI sizes {window!r}, {prototypes!r} in run.json")
        if record.encoder not in CONTEXT_ENCODERS:
            raise UsageError(f"{path}: bad LOSI context encoder {record.encoder!r} in run.json")
        losi = losi_sizes(seat_space, window, prototypes, record.encoder)
    obs_space = policy_observation_space(seat_space, frame_stack, (losi["window"], action_space) if losi else None)
    skills = None
    if policy_class == "SkillPolicy":
        skills = _skill_settings(path, record)
        obs_space = skill_observation_space(seat_space, skills["skills"])
    kwargs = network_kwargs(
        policy_class, list(record.net_arch), record.activation, record.lstm_hidden_size, losi, skills
    )
    policy = POLICY_CLASSES[policy_class](obs_space, action_space, lambda _: 0.0, **kwargs)
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()[0]
        raise UsageError(f"{path}: weights do not fit the network in run.json ({first})") from None
    policy.set_training_mode(False)
    return policy


def _skill_settings(path: Path, record: PolicyRecord) -> dict:
    """SkillPolicy's constructor arguments from run.json; UsageError where they are missing or out of range."""
    skills, period, random_skill = record.skills, record.skill_period, record.random_skill
    if not isinstance(skills, int) or skills < 1 or not isinstance(period, int) or period < 1:
        raise UsageError(f"{path}: bad skill sizes {skills!r}, {period!r} in run.json")
    if not isinstance(random_skill, bool):
        raise UsageError(f"{path}: bad random_skill {random_skill!r} in run.json")
    return skill_settings(skills, period, random_skill)
