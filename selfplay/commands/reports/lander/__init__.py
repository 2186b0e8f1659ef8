"""The lander's report sections (seed 004's analyses): behaviour, representations, counterfactual policy divergence.

The lander's registry entry names this package (``EnvEntry.report``); :mod:`selfplay.commands.reports.report` adds its
:func:`sections` to every lander report. The analyses are pure functions in its modules :mod:`.behaviour`,
:mod:`.representations` and :mod:`.divergence`.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from selfplay.commands.reports import figures, skills, stats
from selfplay.commands.reports.document import Section, Table
from selfplay.commands.reports.game_sections import GameInputs
from selfplay.commands.reports.lander import behaviour, divergence, representations
from selfplay.commands.reports.network import PolicyNetwork


def sections(report: GameInputs) -> list[Section]:
    """Seed 004's analyses of the judged sides against the opponent: behaviour, representations, CPD (for
    games whose observations carry the landers' blocks and were recorded: vector observations).

    :param report: what the report evaluated (:class:`~selfplay.commands.reports.game_sections.GameInputs`)
    :return: the behaviour, representations and counterfactual policy divergence sections; none for other games
    """
    records, entry, fig = report.records, report.entry, report.figures
    if not behaviour.supports(entry.obs_layout) or "obs_0" not in records:
        return []
    own = records[(records["opponent_group"] == report.opponent) & records["group"].isin(report.groups)]
    last = own["session"].max()
    final = own[own["session"] == last]
    found = [
        _behaviour_section(own, entry, fig),
        _representations_section(final, entry.obs_layout, report.seed, fig),
        _cpd_section(final, report.cands, report.cache, last, entry.obs_layout, report.seed, fig),
    ]
    if not skills.skill_rows(final).empty:
        found.insert(1, _skills_section(final, entry))
    return found


def _skills_section(final: pd.DataFrame, entry) -> Section:
    """What each skill of a skill policy does in the lander, and how much it tells of the tactical labels."""
    layout = entry.obs_layout
    fire = entry.action_names["attacker"].index("fire")
    steps = behaviour.skill_steps(skills.skill_rows(final), layout, fire)
    metrics = ["pad_distance", "attacker_range", "fire_share"]
    labels = representations.tactical_labels(final, layout)
    nmi = skills.skill_label_nmi(final, labels)
    nmi = nmi[nmi["label"].map(representations.LABELS) == nmi["role"]]  # each label of the role it describes
    section = Section(
        "Skills in the lander",
        [
            "Per skill at the last checkpoint: the descender's distance to the pad, the attacker's distance to the "
            "opposing descender (its range) and its share of steps firing (normalised distances). NMI is the "
            "normalised mutual information between the skill in force and each tactical label of the "
            "representations section (0: the skill says nothing of it; 1: the skill is the label).",
        ],
    )
    section.tables += [
        Table("skill_behaviour", skills.by_skill(steps, metrics), "Behaviour per skill, contender and role"),
        Table("skill_label_nmi", nmi, "NMI between skill and tactical label"),
    ]
    return section


def _behaviour_section(own: pd.DataFrame, entry, fig: Path) -> Section:
    """Behaviour metrics compared between groups, action shares and positional heatmaps."""
    layout = entry.obs_layout
    table = behaviour.behaviour_table(own, layout)
    comparison = stats.compare_groups(table, list(behaviour.METRICS))
    sec = Section(
        "Behaviour",
        [
            "Per episode: attacker accuracy (cosine of its nose to the opponent descender) and aggression (inverse "
            "distance to it); descender recovery steps (from |angle| > 0.6 back below, above y 0.1), distance to the "
            "pad and speed (lower = more stable). Cohen's d and Welch's t-test between groups (seed 004, Fig. 6).",
        ],
    )
    sec.tables += [
        Table("behaviour", table, "Behaviour metrics per episode", show=False),
        Table(
            "behaviour_comparison",
            comparison,
            "Group comparison per session and metric",
            empty="a comparison needs two groups; this report has one",
        ),
    ]
    sec.figures.append(
        (
            "Behaviour metrics per session (95% CIs)",
            figures.metric_by_session(table, list(behaviour.METRICS), fig / "behaviour.png", log=("aggression",)),
        )
    )
    actions = behaviour.action_distribution(own)
    sec.tables.append(Table("actions", actions, "Action shares per session, group and role", show=False))
    sec.figures.append(
        (
            "Action distribution at the last session",
            figures.action_histograms(actions, fig / "actions.png", lambda rl: list(entry.action_names[rl])),
        )
    )
    first_last = sorted({own["session"].min(), own["session"].max()})
    pos = behaviour.positions(own[own["session"].isin(first_last)])
    sec.tables.append(Table("positions", pos, "Position densities (first and last session)", show=False))
    sec.figures.append(
        (
            "Positional heatmaps (side-canonical: every team seen as red; + = pad)",
            figures.position_heatmaps(pos, fig / "positions.png"),
        )
    )
    return sec


def _representations_section(final: pd.DataFrame, layout, seed: int, fig: Path) -> Section:
    """What the actors' latent features encode at the last checkpoint: t-SNE maps, selective neurons, probes."""
    rep = Section(
        "Representations",
        [
            "Latent features (the actor's last hidden layer) at the last checkpoint. Labels are true when a "
            f"normalised distance is below {representations.NEAR}. Probes are trained on 70% of the episodes and "
            "tested on the rest; base_rate is the majority-class accuracy (seed 004, Fig. 9).",
        ],
    )
    latents = representations.with_latents(final)
    if representations.latent_columns(final) and not latents.empty:
        _add_representations(rep, latents, layout, seed, fig)
    return rep


def _add_representations(rep: Section, latents: pd.DataFrame, layout, seed: int, fig: Path) -> None:
    tsne = representations.tsne_embedding(latents, layout, seed=seed)
    neurons = representations.selective_neurons(latents, layout)
    probes = representations.probe_accuracies(latents, layout, seed=seed)
    labels = representations.tactical_labels(latents, layout)
    constant = neurons[(neurons["positives"] == 0) | (neurons["positives"] == neurons["n"])]
    rep.text += [
        f"{r['label'].replace('_', ' ')} is {'never' if r['positives'] == 0 else 'always'} true in "
        f"{r['contender']}'s {r['n']} {r['role']} steps: no neuron or probe can separate it, so it has no panel."
        for _, r in constant.iterrows()
    ]
    rep.text.append(
        f"Each network (contender and role) is analysed on its own. The t-SNE maps embed up to "
        f"{representations.TSNE_POINTS} sampled steps per network; "
        "the neuron and probe tables use every step (n, positives)."
    )
    rep.tables += [
        Table("tsne", tsne, "t-SNE coordinates", show=False),
        Table("selective_neurons", neurons, "Most selective neuron per label (ranked by |AUC - 0.5|)"),
        Table("probes", probes, "Probe accuracies"),
    ]
    _add_representation_figures(rep, latents, tsne, neurons, probes, labels, fig)


def _add_representation_figures(rep: Section, latents, tsne, neurons, probes, labels, fig: Path) -> None:
    if not tsne.empty:
        rep.figures.append(
            (
                "t-SNE of latents, label-true points in red",
                figures.tsne_maps(tsne, representations.LABELS, fig / "tsne.png"),
            )
        )
    if (neurons["neuron"] >= 0).any():
        rep.figures.append(
            (
                "Activation of each label's most selective neuron",
                figures.neuron_densities(latents, neurons, labels, fig / "neurons.png"),
            )
        )
    measured = probes[probes["accuracy"].notna()]
    if len(measured):
        rep.figures.append(
            (
                "Probe test accuracies; black lines: the base rate (majority-class accuracy)",
                figures.grouped_bars(
                    measured,
                    "probe",
                    "contender",
                    "accuracy",
                    "label",
                    fig / "probes.png",
                    "test accuracy",
                    reference="base_rate",
                ),
            )
        )


def _cpd_section(final: pd.DataFrame, cands, cache, session: int, layout, seed: int, fig: Path) -> Section:
    """How much each policy's actions depend on each other agent's position (policies of more than the observation
    skipped)."""
    networks, skipped = {}, []
    for c in cands:
        player = c.players[session]
        for rl in player.policies:
            policy = cache.get(player, rl)
            if PolicyNetwork.supports(policy):
                networks[(c.label, rl)] = PolicyNetwork(policy)
            else:
                skipped.append(f"{c.label} {rl}")
    cpd = divergence.cpd_table(final, networks, layout, seed=seed)
    cp = Section(
        "Counterfactual policy divergence",
        [
            "Mean KL between a policy's action distribution on real states and on states where only one other "
            "agent's position is resampled from positions seen (seed 004, Fig. 5 A-B). "
            "0 = the policy ignores that agent.",
        ]
        + (
            [
                "Not measured for policies whose action depends on more than the observation (an LSTM state, a LOSI "
                f"window, a skill): {', '.join(skipped)}."
            ]
            if skipped
            else []
        ),
    )
    cp.tables.append(Table("cpd", cpd, "Counterfactual policy divergence (nats)"))
    if not cpd.empty:
        cp.figures.append(
            (
                "Counterfactual policy divergence",
                figures.grouped_bars(cpd, "agent", "contender", "cpd", "role", fig / "cpd.png", "KL (nats)"),
            )
        )
    return cp
