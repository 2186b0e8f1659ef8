"""Telling scripted strategies apart from how they play: per-episode features and a nearest-centroid check."""

from __future__ import annotations

import numpy as np


def leave_one_out_accuracy(features: dict[str, np.ndarray]) -> tuple[float, dict[str, float]]:
    """How often an episode's nearest strategy centroid (standardized features, its own episode left out) is its
    own strategy: overall and per strategy. ``features``: strategy -> (episodes, features)."""
    names = list(features)
    rows = np.concatenate([features[n] for n in names])
    labels = np.concatenate([[i] * len(features[n]) for i, n in enumerate(names)])
    scale = rows.std(axis=0)
    z = (rows - rows.mean(axis=0)) / np.where(scale > 0, scale, 1.0)
    hits = np.zeros(len(z), dtype=bool)
    for k in range(len(z)):
        keep = np.arange(len(z)) != k
        centroids = np.stack([z[keep & (labels == i)].mean(axis=0) for i in range(len(names))])
        hits[k] = np.argmin(((centroids - z[k]) ** 2).sum(axis=1)) == labels[k]
    return float(hits.mean()), {n: float(hits[labels == i].mean()) for i, n in enumerate(names)}
