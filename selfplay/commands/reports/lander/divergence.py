"""Counterfactual policy divergence (seed 004, Fig. 5 A-B): how much a policy reads another agent.

For policy a and agent b::

    CPD(a, b) = E_{s ~ D, s' ~ R_b(s)} KL( pi_a(. | s) || pi_a(. | s') )

D is the states seen in evaluation and R_b(s) replaces only b's (x, y) in s
by a position b had in another state drawn from D. A policy that ignores b
has CPD 0 exactly; one that reads b's position has CPD > 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import numpy as np
import pandas as pd
import torch

from envs.registry import ObsLayout
from selfplay.commands.reports.lander.representations import obs_columns
from selfplay.commands.reports.network import kl_divergence

CPD_POINTS = 2000  # states per (policy, agent)
AGENTS_SEEN_BY = {  # role of the policy -> the other agents' blocks in its canonical observation
    "descender": {
        "teammate": "own_attacker",
        "opponent_descender": "opponent_descender",
        "opponent_attacker": "opponent_attacker",
    },
    "attacker": {
        "teammate": "own_descender",
        "opponent_descender": "opponent_descender",
        "opponent_attacker": "opponent_attacker",
    },
}


class HasDistribution(Protocol):
    """Anything that gives a policy's action distribution for a batch of observations
    (:class:`~selfplay.commands.reports.network.PolicyNetwork`)."""

    def distribution(self, obs: np.ndarray) -> torch.distributions.Distribution:
        """The action distribution for ``obs`` (B, D).

        :param obs: a batch of B flat observations of D floats
        """
        ...


def counterfactual_divergence(
    network: HasDistribution, obs: np.ndarray, position: int, rng: np.random.Generator
) -> float:
    """Mean KL between the action distributions on ``obs`` (N, D) and on ``obs`` with the agent's (x, y), the
    columns ``position`` and ``position + 1``, swapped for those of randomly drawn rows of ``obs``.

    :param network: the policy, e.g. a :class:`~selfplay.commands.reports.network.PolicyNetwork`
    :param obs: (N, D) observations the policy saw; the replacement positions are drawn from them, with
        replacement
    :param position: index of the agent's x in the observation (its y follows), e.g. ``layout.offset(block, "x")``
    :param rng: draws the rows the positions come from
    :return: the mean KL in nats (0: the policy ignores that agent's position)
    """
    obs = np.asarray(obs, dtype=np.float32)
    moved = obs.copy()
    cols = slice(position, position + 2)
    moved[:, cols] = obs[rng.integers(len(obs), size=len(obs)), cols]
    return float(np.mean(kl_divergence(network.distribution(obs), network.distribution(moved))))


def cpd_table(
    records: pd.DataFrame,
    networks: Mapping[tuple[str, str], HasDistribution],
    layout: ObsLayout,
    seed: int = 0,
    points: int = CPD_POINTS,
) -> pd.DataFrame:
    """CPD of every (contender, role) network in ``networks`` for each other agent, on its own states.

    Columns: contender, group, role, agent (teammate / opponent_descender /
    opponent_attacker), cpd (nats), n.

    :param records: records table with observation columns; each network's states are the rows of its contender
        and role
    :param networks: (contender label, role) -> that network; networks without rows are skipped
    :param layout: the game's observation layout: where each agent's block lies
    :param seed: seed of the state sample and of the resampled positions
    :param points: states per network, sampled without replacement (all when fewer)
    """
    rng = np.random.default_rng(seed)
    cols = obs_columns(records)
    rows = []
    for (contender, rl), net in networks.items():
        part = records[(records["contender"] == contender) & (records["role"] == rl)]
        if part.empty:
            continue
        obs = part[cols].to_numpy(np.float32)
        obs = obs[rng.choice(len(obs), size=min(points, len(obs)), replace=False)]
        for agent, name in AGENTS_SEEN_BY[rl].items():
            rows.append(
                {
                    "contender": contender,
                    "group": part["group"].iat[0],
                    "role": rl,
                    "agent": agent,
                    "cpd": counterfactual_divergence(net, obs, layout.offset(name, "x"), rng),
                    "n": len(obs),
                }
            )
    return pd.DataFrame(rows)
