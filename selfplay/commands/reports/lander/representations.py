"""What the policy networks encode (seed 004, Fig. 9): t-SNE, selective neurons and probes.

Inputs are the records table's latent columns (``z_*``, from evaluations run
with latents) and its observation columns. Three tactical labels, true when a
normalised distance is below :data:`NEAR`:

* ``descender_near_pad``: the descender's own distance to the pad;
* ``descender_near_opponent_attacker``: the descender to the opposing attacker;
* ``attacker_near_opponent_descender``: the attacker to the opposing descender.

The first two are read from descender networks, the third from attacker networks.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd

from envs.registry import ObsLayout
from selfplay.commands.reports.lander.behaviour import block, distance

NEAR = 0.4  # normalised distance below which a label is true (seed 004)
TSNE_PERPLEXITY = 30.0
TSNE_POINTS = 1000  # rows embedded per (contender, role): about 10 s each on one core
TSNE_ITERATIONS = 1000  # scikit-learn's default; its first 250 are the early exaggeration
PROBE_TEST_SHARE = 0.3  # held out, grouped by episode (seed 004: 70/30)
PROBE_ITERATIONS = 200  # seed 004: 200 iterations
PROBE_HIDDEN = 64  # seed 004: an MLP with 64 hidden units
LABELS = {
    "descender_near_pad": "descender",
    "descender_near_opponent_attacker": "descender",
    "attacker_near_opponent_descender": "attacker",
}
"""label -> the role whose network is probed for it."""


def latent_columns(records: pd.DataFrame) -> list[str]:
    """The records' latent columns ``z_0..``, in unit order.

    :param records: records table (or any frame with its columns)
    """
    return sorted((c for c in records.columns if c.startswith("z_")), key=lambda c: int(c[2:]))


def obs_columns(records: pd.DataFrame) -> list[str]:
    """The records' observation columns ``obs_0..``, in order.

    :param records: records table (or any frame with its columns)
    """
    return sorted((c for c in records.columns if c.startswith("obs_")), key=lambda c: int(c[4:]))


def tactical_labels(records: pd.DataFrame, layout: ObsLayout) -> pd.DataFrame:
    """The three labels (bool columns) for every row; a label is False for rows of the other role.

    :param records: rows with the observation columns and ``role``
    :param layout: the game's observation layout (the four lander blocks)
    :return: one column per key of :data:`LABELS`, indexed like ``records``
    """
    own_d, own_a = block(records, layout, "own_descender"), block(records, layout, "own_attacker")
    opp_d, opp_a = block(records, layout, "opponent_descender"), block(records, layout, "opponent_attacker")
    is_desc = (records["role"] == "descender").to_numpy()
    return pd.DataFrame(
        {
            "descender_near_pad": is_desc & (np.hypot(own_d[:, 0], own_d[:, 1]) < NEAR),
            "descender_near_opponent_attacker": is_desc & (distance(own_d, opp_a) < NEAR),
            "attacker_near_opponent_descender": ~is_desc & (distance(own_a, opp_d) < NEAR),
        },
        index=records.index,
    )


def with_latents(records: pd.DataFrame) -> pd.DataFrame:
    """Rows that carry latents (networks of different widths leave the others' extra columns NaN).

    :param records: records table; without ``z_*`` columns the result is empty
    """
    cols = latent_columns(records)
    return records[records[cols].notna().any(axis=1)] if cols else records.iloc[0:0]


def latents_of(part: pd.DataFrame) -> list[str]:
    """The latent columns every row of ``part`` (one network's rows) fills.

    :param part: the rows of one network (one contender and role)
    """
    return [c for c in latent_columns(part) if part[c].notna().all()]


def tsne_embedding(
    records: pd.DataFrame,
    layout: ObsLayout,
    seed: int = 0,
    points: int | None = None,
    perplexity: float = TSNE_PERPLEXITY,
) -> pd.DataFrame:
    """2-D t-SNE of the latents per (contender, role), i.e. per network, on up to ``points`` (default
    TSNE_POINTS) rows each.

    Columns: contender, group, role, episode, tsne_x, tsne_y and the three label columns.

    :param records: records table with latents; networks with fewer than 5 rows are skipped
    :param layout: the game's observation layout, for the labels
    :param seed: seed of the row sample and of t-SNE
    :param points: rows embedded per network, sampled without replacement; None: :data:`TSNE_POINTS`
    :param perplexity: t-SNE's perplexity, capped at (rows - 1) / 3 for small networks
    """
    from sklearn.manifold import TSNE  # deferred: scikit-learn is slow to import

    points = TSNE_POINTS if points is None else points
    data = with_latents(records)
    out = []
    rng = np.random.default_rng(seed)
    for (contender, rl), d in data.groupby(["contender", "role"]):
        cols = latents_of(d)
        if len(d) < 5 or not cols:
            continue
        d = d.iloc[np.sort(rng.choice(len(d), size=min(points, len(d)), replace=False))]
        emb = TSNE(
            n_components=2,
            perplexity=min(perplexity, (len(d) - 1) / 3),
            random_state=seed,
            init="pca",
            max_iter=TSNE_ITERATIONS,
        ).fit_transform(d[cols].to_numpy(np.float64))
        labels = tactical_labels(d, layout)
        out.append(
            pd.DataFrame(
                {
                    "contender": contender,
                    "group": d["group"].iat[0],
                    "role": rl,
                    "episode": d["episode"].to_numpy(),
                    "tsne_x": emb[:, 0],
                    "tsne_y": emb[:, 1],
                }
            ).join(labels.reset_index(drop=True))
        )
    return pd.concat(out, ignore_index=True) if out else pd.DataFrame()


def _labelled(records: pd.DataFrame, layout: ObsLayout):
    """Per network (contender and role) and label: (the network's contender and group, label, role, its rows,
    its latent columns, the label per row). Networks are never pooled: their units mean different things."""
    for contender, d in with_latents(records).groupby("contender"):
        for label, rl in LABELS.items():
            part = d[d["role"] == rl]
            group = {"contender": contender, "group": d["group"].iat[0]}
            yield group, label, rl, part, latents_of(part), tactical_labels(part, layout)[label].to_numpy()


def selective_neurons(records: pd.DataFrame, layout: ObsLayout) -> pd.DataFrame:
    """Per (contender, label): the hidden unit whose activation best separates the label, by ROC AUC.

    Units are ranked by ``selectivity`` = |AUC - 0.5| (0: chance, 0.5: perfect);
    ``auc`` is the chosen unit's raw ROC AUC (below 0.5: it fires less when the
    label holds). NaN when the label never or always holds.

    :param records: records table with latents (the rows of :func:`with_latents`)
    :param layout: the game's observation layout, for the labels
    :return: one row per (contender, label): contender, group, label, role, n, positives, neuron (-1 when none is
        chosen), auc, selectivity
    """
    from sklearn.metrics import roc_auc_score  # deferred: scikit-learn is slow to import

    rows = []
    for group, label, rl, part, cols, y in _labelled(records, layout):
        row = group | {
            "label": label,
            "role": rl,
            "n": len(y),
            "positives": int(y.sum()),
            "neuron": -1,
            "auc": np.nan,
            "selectivity": np.nan,
        }
        if 0 < y.sum() < len(y) and cols:
            aucs = np.array([roc_auc_score(y, part[c].to_numpy()) for c in cols])
            k = int(np.argmax(np.abs(aucs - 0.5)))
            row |= {"neuron": int(cols[k][2:]), "auc": float(aucs[k]), "selectivity": float(abs(aucs[k] - 0.5))}
        rows.append(row)
    return pd.DataFrame(rows)


def probe_accuracies(records: pd.DataFrame, layout: ObsLayout, seed: int = 0) -> pd.DataFrame:
    """Test accuracy of three probes per (contender, label), trained on 70% of the episodes.

    Probes: ``lr_obs`` (logistic regression on the raw observation),
    ``lr_latent`` (on the latents) and ``mlp_latent`` (an MLP, 64 hidden units,
    on the latents). ``base_rate`` is the majority-class accuracy of the test
    split: a probe is informative only above it. NaN when either split lacks a class.

    :param records: records table with latents and observation columns
    :param layout: the game's observation layout, for the labels
    :param seed: seed of the episode split and of the MLP
    :return: one row per (contender, label, probe): contender, group, label, n, positives, probe, accuracy,
        base_rate
    """
    from sklearn.exceptions import ConvergenceWarning  # deferred: scikit-learn is slow to import
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import GroupShuffleSplit
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    ocols = obs_columns(records)
    rows = []
    for group, label, _rl, part, zcols, y in _labelled(records, layout):
        base = group | {"label": label, "n": len(y), "positives": int(y.sum())}
        if part["episode"].nunique() < 2 or not 0 < y.sum() < len(y) or not zcols:
            rows += [
                base | {"probe": p, "accuracy": np.nan, "base_rate": np.nan}
                for p in ("lr_obs", "lr_latent", "mlp_latent")
            ]
            continue
        split = GroupShuffleSplit(n_splits=1, test_size=PROBE_TEST_SHARE, random_state=seed)
        train, test = next(split.split(part, y, groups=part["episode"]))
        probes = {
            "lr_obs": (ocols, make_pipeline(StandardScaler(), LogisticRegression(max_iter=PROBE_ITERATIONS))),
            "lr_latent": (zcols, make_pipeline(StandardScaler(), LogisticRegression(max_iter=PROBE_ITERATIONS))),
            "mlp_latent": (
                zcols,
                make_pipeline(
                    StandardScaler(),
                    MLPClassifier(hidden_layer_sizes=(PROBE_HIDDEN,), max_iter=PROBE_ITERATIONS, random_state=seed),
                ),
            ),
        }
        y_test = y[test]
        base_rate = max(y_test.mean(), 1 - y_test.mean()) if len(np.unique(y_test)) == 2 else np.nan
        for name, (cols, model) in probes.items():
            acc = np.nan
            if len(np.unique(y[train])) == 2 and len(np.unique(y_test)) == 2:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ConvergenceWarning)
                    model.fit(part[cols].to_numpy(np.float64)[train], y[train])
                acc = float(model.score(part[cols].to_numpy(np.float64)[test], y_test))
            rows.append(base | {"probe": name, "accuracy": acc, "base_rate": base_rate})
    return pd.DataFrame(rows)
