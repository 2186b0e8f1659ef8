"""Behavioural metrics of lander agents (seed 004, Fig. 6), as pure functions of the records table.

Positions and velocities are in the observation's normalised units (x / 20 m,
height above the pad / 13.33 m); headings are computed in metres so that
"pointing at" means the same in x and y. Every observation is side-canonical,
so red and blue agents are measured the same way.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from envs.registry import ObsLayout

TILT_ANGLE = 0.6  # rad: a descender is destabilised above this |angle| (seed 004)
TILT_MIN_Y = 0.1  # ... while higher than this (normalised) above the pad
AGGRESSION_EPS = 0.01  # normalised distance added before inverting, so contact is finite
BLOCKS = ("own_descender", "own_attacker", "opponent_descender", "opponent_attacker")
"""The observation blocks these analyses read (a game's ``EnvEntry.obs_layout`` must have them)."""
METRICS = ("accuracy", "aggression", "recovery_steps", "pad_distance", "speed")
"""Columns of :func:`behaviour_table`; lower is better for the last three."""


def supports(layout: ObsLayout | None) -> bool:
    """Whether a game's observations carry the blocks these analyses read (x, y, angle of each lander).

    :param layout: the game's ``EnvEntry.obs_layout``; None (no named blocks, e.g. pixels or racing) gives False
    """
    return layout is not None and set(BLOCKS) <= set(layout.blocks) and {"x", "y", "angle"} <= set(layout.fields)


def block(records: pd.DataFrame, layout: ObsLayout, name: str) -> np.ndarray:
    """Block ``name`` of each row's observation: (N, fields) = x, y, vx, vy, angle, omega, legs for the lander.

    :param records: rows with the observation columns ``obs_0..``
    :param layout: the game's observation layout
    :param name: one of ``layout.blocks``, e.g. ``opponent_descender``
    """
    cols = [f"obs_{layout.offset(name) + k}" for k in range(len(layout.fields))]
    return records[cols].to_numpy(dtype=np.float64)


def heading(angle: np.ndarray) -> np.ndarray:
    """Unit vector of a lander's nose (hull up axis) for ``angle`` in rad, counter-clockwise: (N, 2).

    :param angle: (N,) hull angles in radians, 0 upright
    """
    return np.stack([-np.sin(angle), np.cos(angle)], axis=-1)


def attacker_accuracy(attacker: np.ndarray, target: np.ndarray, metres: tuple[float, float]) -> np.ndarray:
    """Cosine between the attacker's nose and the direction to ``target`` (1 = pointing straight at it).

    :param attacker: (N, >=5) blocks of the attacker (x, y, vx, vy, angle, ...) in normalised units; column 4 is
        its angle in radians
    :param target: (N, >=2) blocks of the target (x, y first), in the same units
    :param metres: metres per unit of x and of y (``ObsLayout.metres``), so the direction is taken in metres
    :return: (N,) cosines in [-1, 1]; 0 where the two positions coincide
    """
    delta = np.stack(
        [(target[:, 0] - attacker[:, 0]) * metres[0], (target[:, 1] - attacker[:, 1]) * metres[1]], axis=-1
    )
    norm = np.linalg.norm(delta, axis=-1)
    cos = np.einsum("ij,ij->i", heading(attacker[:, 4]), delta) / np.where(norm > 0, norm, 1.0)
    return np.where(norm > 0, cos, 0.0)


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance of the (x, y) of two (N, >=2) blocks, normalised units.

    :param a: (N, >=2) blocks, x and y first
    :param b: (N, >=2) blocks, x and y first
    """
    return np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])


def recovery_times(angle: np.ndarray, y: np.ndarray) -> list[int]:
    """Steps each destabilisation of one episode took to recover.

    A destabilisation starts at the first step with ``|angle| > TILT_ANGLE`` and
    ``y > TILT_MIN_Y``; it ends at the first later step with ``|angle| <
    TILT_ANGLE`` (still above ``TILT_MIN_Y``), and its recovery time is the
    difference. One that never recovers (the episode ends, or the lander
    comes down below ``TILT_MIN_Y``) is left out: its duration is unknown.

    :param angle: (T,) the descender's hull angle per step, radians
    :param y: (T,) its normalised height above the pad per step
    :return: one recovery time (env steps) per recovered destabilisation, in order
    """
    times: list[int] = []
    start = None
    for t, (a, h) in enumerate(zip(np.abs(angle), y)):
        if h <= TILT_MIN_Y:
            start = None
        elif start is None and a > TILT_ANGLE:
            start = t
        elif start is not None and a < TILT_ANGLE:
            times.append(t - start)
            start = None
    return times


def behaviour_table(records: pd.DataFrame, layout: ObsLayout) -> pd.DataFrame:
    """One row per (episode, contender) with the episode means of every metric in :data:`METRICS`.

    accuracy and aggression are the attacker's (towards the opponent
    descender); recovery_steps (NaN if it never tilted), pad_distance and
    speed are the descender's.

    :param records: records table with observation and own-block columns
        (:mod:`~selfplay.commands.reports.evaluation`), rows of roles ``attacker`` and ``descender``
    :param layout: the game's observation layout (:func:`supports` it)
    """
    keys = ["episode", "contender", "session", "checkpoint_step", "paradigm", "group"]
    att = records[records["role"] == "attacker"]
    des = records[records["role"] == "descender"]
    own, target = block(att, layout, "own_attacker"), block(att, layout, "opponent_descender")
    att_rows = att[keys].assign(
        accuracy=attacker_accuracy(own, target, layout.metres),
        aggression=1.0 / (distance(own, target) + AGGRESSION_EPS),
    )
    des_rows = des[keys].assign(
        pad_distance=np.hypot(des["x"], des["y"]),
        speed=np.hypot(des["vx"], des["vy"]),
    )
    table = (
        att_rows.groupby(keys)[["accuracy", "aggression"]]
        .mean()
        .join(des_rows.groupby(keys)[["pad_distance", "speed"]].mean(), how="outer")
    )
    recovery = pd.Series(
        {
            k: np.mean(r) if (r := recovery_times(d["angle"].to_numpy(), d["y"].to_numpy())) else np.nan
            for k, d in des.groupby(keys)
        },
        dtype=float,
    )
    recovery.index = recovery.index.set_names(keys) if len(recovery) else pd.MultiIndex.from_tuples([], names=keys)
    table["recovery_steps"] = recovery
    return table.reset_index()[keys + list(METRICS)]


def skill_steps(records: pd.DataFrame, layout: ObsLayout, fire: int) -> pd.DataFrame:
    """Per step of skill-driven seats: ``contender``, ``group``, ``role``, ``skill`` and the metrics a skill is
    judged by: ``pad_distance`` (descenders), ``attacker_range`` (the attacker's distance to the opposing
    descender) and ``fire_share`` (1 where the attacker fired); NaN for the other role.

    :param records: records rows with a ``skill`` column (:func:`selfplay.commands.reports.skills.skill_rows`)
    :param layout: the game's observation layout (:func:`supports` it)
    :param fire: the attacker's fire action
    """
    is_att = (records["role"] == "attacker").to_numpy()
    attacker_range = distance(block(records, layout, "own_attacker"), block(records, layout, "opponent_descender"))
    return records[["contender", "group", "role", "skill"]].assign(
        pad_distance=np.where(is_att, np.nan, np.hypot(records["x"], records["y"])),
        attacker_range=np.where(is_att, attacker_range, np.nan),
        fire_share=np.where(is_att, (records["action"] == fire).astype(float), np.nan),
    )


def action_distribution(records: pd.DataFrame) -> pd.DataFrame:
    """Share of each discrete action per (session, group, role): rows sum to 1 (seed 004, Fig. 5 C-D).

    :param records: records table with a discrete ``action`` column
    :return: columns session, group, role, action, count, share
    """
    counts = records.groupby(["session", "group", "role", "action"]).size().rename("count").reset_index()
    counts["share"] = counts["count"] / counts.groupby(["session", "group", "role"])["count"].transform("sum")
    return counts


def positions(records: pd.DataFrame, bins: int = 40) -> pd.DataFrame:
    """Normalised 2-D histograms of agent positions per (session, group, role) (seed 004, Fig. 8).

    Long format: x and y bin centres (normalised units, x in [-1, 1], y in
    [-0.5, 1.7]) and ``density`` (each histogram sums to 1).

    :param records: records table with the own-block columns ``x`` and ``y``; positions outside the ranges above
        are not counted
    :param bins: cells per axis
    """
    x_edges, y_edges = np.linspace(-1.0, 1.0, bins + 1), np.linspace(-0.5, 1.7, bins + 1)
    out = []
    for (session, group, rl), d in records.groupby(["session", "group", "role"]):
        h, _, _ = np.histogram2d(d["x"], d["y"], bins=(x_edges, y_edges))
        h = h / max(h.sum(), 1.0)
        xs, ys = np.meshgrid((x_edges[:-1] + x_edges[1:]) / 2, (y_edges[:-1] + y_edges[1:]) / 2, indexing="ij")
        out.append(
            pd.DataFrame(
                {"session": session, "group": group, "role": rl, "x": xs.ravel(), "y": ys.ravel(), "density": h.ravel()}
            )
        )
    return (
        pd.concat(out, ignore_index=True)
        if out
        else pd.DataFrame(columns=["session", "group", "role", "x", "y", "density"])
    )
