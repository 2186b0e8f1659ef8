"""Seed 000's LOSI against plain PPO, and seed 004's strategy brittleness, on the 2v2 lander.

    python benchmarks/losi.py                    # 5 arms x 3 seeds, 100k env steps per run (70 min, 2 cores)
    python benchmarks/losi.py --view-radius 8    # the same where opponents beyond 8 m are hidden
    python benchmarks/losi.py --timesteps 20000 --seeds 0 --games 4    # a quick look

Five arms train the red team with ``fot`` for the same budget, 3 seeds each:

- ``ppo``: MlpPolicy against the mixture of the *seen* strategies (rammer, sniper),
  one drawn per episode, its identity hidden (``pool=mixture``);
- ``losi``: LosiPolicy (selfplay.losi) against the same mixture, with the same PPO;
- ``gru``: LosiPolicy with the InfoNCE weight at 0: the same GRU over the same
  window, trained by PPO's loss alone (a LOSI gain over it is the loss's);
- ``window_mlp``: LosiPolicy with an MLP encoder and the InfoNCE weight at 0:
  the same window without recurrence (a gain of ``gru`` over ``ppo`` that
  ``window_mlp`` shares is history's, not the GRU's);
- ``single``: MlpPolicy against the rammer alone: FOT against one frozen opponent.

The lander shows every lander to everyone, so the observation alone already
names the strategy; ``--view-radius M`` hides each opponent beyond M metres of
the observing lander (``env_options.view_radius``), seed 000's partially
observable setting, where only a memory can tell. The radius for that run, 8 m,
was chosen before any training, from scripted games only (the heuristic team
against each of the 6 strategies, game seeds 30000-30011, a linear probe on
the red attacker's observation, tested on held-out games): the strategy read
from one observation at 0.85 with everything in view, 0.47 at 8 m, 0.38 at
5 m (chance 0.17): 8 m hides about half of what one observation told, and
the sniper's 6 m stand-off still falls inside it.

Every final team then plays every scripted strategy of the lander, seen and
held out (camper, heuristic), plus noop and random, ``--games`` games each
(colours swapped), greedy actions. A game's score is 1 / 0.5 / 0 (draws
within the lander's draw band count half); a run's score against a strategy
is its mean, and each arm's is the mean over seeds with a t 95% interval
over seeds. Printed:

- per arm, the score against each strategy and pooled over the seen and the
  held-out ones; ``RATIO losi_vs_ppo_heldout`` (LOSI's held-out score over
  PPO's), and LOSI against each control on the held-out pool: the
  difference, Welch's t test over seeds, Holm-corrected over the three
  comparisons, and the smallest difference the test finds with 80% power;
- how well each window arm's embedding ``z`` names the strategy a team plays:
  the NMI of k-means clusters of ``z`` against the true strategy (``RATIO
  losi_identification_nmi``, LOSI's median over seeds and roles) and a linear
  probe's accuracy on held-out games (chance: one over the strategies), beside
  the probe on the observation alone;
- brittleness: ``single``'s score on the strategies it never met against the
  one it trained on, beside ``ppo``'s (trained against two).

The runs are ordinary run folders under ``--out`` (a killed benchmark resumes
them; finished ones are reused); ``--out``/report.md holds the tables and a
t-SNE of ``z`` coloured by strategy.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from scipy import stats

from envs.registry import get_env
from selfplay.commands.experiment import default_jobs, job_pool
from selfplay.commands.reports import answers
from selfplay.commands.reports.seeds import detectable, holm, t_interval
from selfplay.commands.train import train
from selfplay.config import TrainConfig
from selfplay.run import RunRecord, checkpoint_player, scripted_player
from tournaments.matches import MatchSpec, PolicyCache, play_batched
from tournaments.store import MatchRecord

SEEN = ("rammer", "sniper")
HELD_OUT = ("camper", "heuristic")
BASELINES = answers.BASELINES
NO_NCE = {"policy": "LosiPolicy", "losi_lambda_max": 0.0}
ARMS: dict[str, dict[str, Any]] = {
    "ppo": {"ppo": {"policy": "MlpPolicy"}, "pool_mixture": list(SEEN)},
    "losi": {"ppo": {"policy": "LosiPolicy"}, "pool_mixture": list(SEEN)},
    "gru": {"ppo": NO_NCE, "pool_mixture": list(SEEN)},
    "window_mlp": {"ppo": NO_NCE | {"context_encoder": "mlp"}, "pool_mixture": list(SEEN)},
    "single": {"ppo": {"policy": "MlpPolicy"}, "pool_mixture": [SEEN[0]]},
}
WINDOW_ARMS = ("losi", "gru", "window_mlp")  # LosiPolicy networks: their z is probed
CONTROLS = ("ppo", "gru", "window_mlp")  # what LOSI's held-out score is tested against
EVAL_SEED = 20_000  # evaluation games' seeds start here (training draws its own from the run seed)
Z_FROM_STEP = 10  # embeddings once the window holds real transitions only
TSNE_POINTS = 1500


def run_config(arm: str, seed: int, timesteps: int, env_options: dict[str, Any]) -> TrainConfig:
    settings = ARMS[arm]
    return TrainConfig.from_dict(
        {
            "env": "lander",
            "env_options": env_options,
            "paradigm": "fot",
            "timesteps": timesteps,
            "seed": seed,
            "n_envs": 4,
            "pool": "mixture",
            "pool_mixture": settings["pool_mixture"],
            "checkpoint_fractions": [0.0, 0.25, 0.5, 0.75, 1.0],  # restart points: a killed run loses little
            "ppo": settings["ppo"],
        }
    )


def evaluate(run_dir: Path, games: int, on_z=None) -> pd.DataFrame:
    """The run's final red team against every strategy: one row per game (strategy, score)."""
    entry, info = get_env("lander"), RunRecord.load(run_dir)
    (team,) = checkpoint_player(f"{run_dir}:red")
    cache = PolicyCache({str(run_dir): info.policies})
    strategies = (*SEEN, *HELD_OUT, *BASELINES)
    specs = [
        MatchSpec((team, scripted_player(name)), seed=EVAL_SEED + g // 2, leg=g % 2)
        for name in strategies
        for g in range(games)
    ]
    rows: list[dict] = []

    def result(game: MatchRecord) -> None:
        rows.append({"strategy": game.players[1], "score": game.score_a, "net": game.returns[0]})

    play_batched(specs, entry, info.env_options, cache, result, on_step=on_z)
    return pd.DataFrame(rows)


def embeddings(run_dir: Path, games: int) -> pd.DataFrame:
    """The window encoder's ``z`` of each red policy at every step from ``Z_FROM_STEP`` on, in games against
    every strategy."""
    records, rows = RunRecord.load(run_dir).policies, []

    def on_step(slot, game, before, actions, rewards) -> None:
        if game.steps < Z_FROM_STEP:
            return
        for seat in game.seats[0]:
            policy = game.drivers[seat]
            with torch.no_grad():
                view = torch.as_tensor(game.view(seat)[None], device=policy.device)
                z = policy.features_extractor.embed(view)[0].cpu().numpy()
            obs = game.obs[seat].astype(np.float32)
            rows.append(
                {"strategy": game.spec.b.id, "game": game.spec.key, "role": records[seat].role, "z": z, "obs": obs}
            )

    evaluate(run_dir, games, on_step)
    return pd.DataFrame(rows)


def identification(z: pd.DataFrame, seed: int) -> dict[str, float]:
    """NMI of k-means clusters of ``z`` against the strategy, and linear probes' accuracy on held-out games: on
    ``z``, and on the observation alone (what the policy knows without the encoder)."""
    from sklearn.cluster import KMeans
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import normalized_mutual_info_score
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    x, labels = np.stack(z["z"].to_numpy()), z["strategy"].to_numpy()
    clusters = KMeans(n_clusters=len(set(labels)), n_init=10, random_state=seed).fit_predict(x)
    games = np.array(sorted(set(z["game"])))
    test = set(np.random.default_rng(seed).permutation(games)[: max(1, len(games) // 4)])
    held = z["game"].isin(test).to_numpy()
    accuracy = {}
    for name, features in (("probe_accuracy", x), ("probe_obs_accuracy", np.stack(z["obs"].to_numpy()))):
        probe = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
        accuracy[name] = float(probe.fit(features[~held], labels[~held]).score(features[held], labels[held]))
    return {"nmi": float(normalized_mutual_info_score(labels, clusters))} | accuracy


def strategy_kind(arm: str, strategy: str) -> str:
    """seen (in the arm's training mixture), held-out, or reference (noop, random), as the reports say."""
    return answers.strategy_kind(strategy, tuple(ARMS[arm]["pool_mixture"]))


def arm_scores(scores: pd.DataFrame) -> pd.DataFrame:
    """Per arm and strategy (and pooled over its seen and its held-out ones): mean over seeds, t 95% interval."""
    scores = scores.assign(kind=[strategy_kind(a, s) for a, s in zip(scores["arm"], scores["strategy"])])
    parts = [((arm, name), d) for (arm, name), d in scores.groupby(["arm", "strategy"], sort=False)]
    for (arm, kind), d in scores[scores["kind"] != "reference"].groupby(["arm", "kind"], sort=False):
        parts.append(((arm, f"{kind} (pooled)"), d))
    rows = []
    for (arm, name), d in parts:
        per_seed = d.groupby("seed")["score"].mean().to_numpy(float)
        _, low, high = np.clip(t_interval(per_seed), 0.0, 1.0)
        rows.append(
            {"arm": arm, "strategy": name, "kind": strategy_kind(arm, name) if "(" not in name else name.split(" ")[0]}
            | {"games": len(d), "score": per_seed.mean(), "ci_low": low, "ci_high": high}
        )
    return pd.DataFrame(rows)


def tsne_figure(z: pd.DataFrame, path: Path, seed: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.manifold import TSNE

    sample = z.sample(min(TSNE_POINTS, len(z)), random_state=seed)
    xy = TSNE(perplexity=30.0, random_state=seed, init="pca").fit_transform(np.stack(sample["z"].to_numpy()))
    fig, ax = plt.subplots(figsize=(6, 5))
    for name in (*SEEN, *HELD_OUT, *BASELINES):
        mask = (sample["strategy"] == name).to_numpy()
        ax.scatter(xy[mask, 0], xy[mask, 1], s=6, label=f"{name} ({strategy_kind('losi', name)})")
    ax.set_title(f"t-SNE of LOSI's z (red attacker, seed {seed}),\ncoloured by the opposing strategy", fontsize=10)
    ax.legend(markerscale=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--games", type=int, default=20, help="evaluation games per run and strategy")
    parser.add_argument(
        "--view-radius", type=float, default=None, help="hide opponents beyond this many metres (partial observability)"
    )
    parser.add_argument("--out", type=Path, default=None, help="default runs/benchmarks/losi[_rM]")
    parser.add_argument("--jobs", type=int, default=default_jobs(), help="runs trained at once (default: one a core)")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.view_radius is not None and not args.view_radius > 0:
        parser.error(f"--view-radius must be a positive number of metres, got {args.view_radius}")
    args.env_options = {} if args.view_radius is None else {"view_radius": args.view_radius}
    suffix = "" if args.view_radius is None else f"_r{args.view_radius:g}"
    args.out = args.out or Path(f"runs/benchmarks/losi{suffix}")
    args.out.mkdir(parents=True, exist_ok=True)
    scores, ident = train_and_play(args)
    table = arm_scores(scores)
    pooled = table.set_index(["arm", "strategy"])["score"]
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(ident.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    for arm in ("single", "ppo"):
        seen, held = pooled[(arm, "seen (pooled)")], pooled[(arm, "held-out (pooled)")]
        against = ", ".join(ARMS[arm]["pool_mixture"])
        print(f"brittleness {arm} (trained against {against}): seen {seen:.3f}, held-out {held:.3f}")
    ppo_held = pooled[("ppo", "held-out (pooled)")]
    ratio = pooled[("losi", "held-out (pooled)")] / ppo_held if ppo_held > 0 else float("nan")  # nan: PPO scored 0
    controls = against_controls(scores)
    print(controls.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    chance = 1 / (len(SEEN) + len(HELD_OUT) + len(BASELINES))
    print(f"RATIO losi_vs_ppo_heldout={ratio:.2f}")
    losi = ident[ident["arm"] == "losi"]
    print(f"RATIO losi_identification_nmi={losi['nmi'].median():.3f}")
    for arm, part in ident.groupby("arm", sort=False):
        probe, obs_probe = part["probe_accuracy"].median(), part["probe_obs_accuracy"].median()
        print(f"{arm}: linear probe accuracy (median) on z {probe:.3f}, on the observation {obs_probe:.3f}")
    print(f"chance {chance:.3f}")
    scores.to_csv(args.out / "games.csv", index=False)
    table.to_csv(args.out / "scores.csv", index=False)
    ident.to_csv(args.out / "identification.csv", index=False)
    write_report(args, table, controls, ident, ratio)


def against_controls(scores: pd.DataFrame) -> pd.DataFrame:
    """LOSI's held-out score against each control's: the difference of the means over seeds, Welch's t test
    over the seeds' pooled held-out scores, Holm-corrected over the controls."""
    held = scores[[strategy_kind(a, s) == "held-out" for a, s in zip(scores["arm"], scores["strategy"])]]
    per_seed = held.groupby(["arm", "seed"])["score"].mean()
    losi = per_seed["losi"].to_numpy(float)
    rows = []
    for control in CONTROLS:
        other = per_seed[control].to_numpy(float)
        p = float(stats.ttest_ind(losi, other, equal_var=False).pvalue) if len(losi) > 1 else float("nan")
        rows.append(
            {"control": control, "losi": losi.mean(), "control_score": other.mean(), "p": p}
            | {"detectable": welch_detectable(losi, other, len(CONTROLS))}
        )
    table = pd.DataFrame(rows).assign(difference=lambda t: t["losi"] - t["control_score"])
    return table.assign(p_holm=holm(table["p"].to_numpy()))


def welch_detectable(a: np.ndarray, b: np.ndarray, tests: int) -> float:
    """The smallest difference of means Welch's test over these seeds finds with :data:`seeds.POWER`, at Holm's
    strictest step over ``tests`` (the Welch-Satterthwaite degrees of freedom, rounded down)."""
    if min(len(a), len(b)) < 2:
        return float("nan")
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    if va + vb == 0:
        return float("nan")
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    return detectable(float(np.sqrt(va + vb)), int(df), tests)


def one_run(arm: str, seed: int, args) -> tuple[pd.DataFrame, list[dict], pd.DataFrame | None]:
    """One (arm, seed) run trained (or reused), its games against every strategy, and, for a window arm, how well
    its ``z`` names the strategy (with the attacker's embeddings of LOSI's first seed, for the t-SNE)."""
    torch.set_num_threads(1)
    cfg = run_config(arm, seed, args.timesteps, args.env_options)
    run_dir = train(cfg, args.out / f"{arm}_s{seed}", progress=False)
    games = evaluate(run_dir, args.games).assign(arm=arm, seed=seed)
    means = games.groupby("strategy")["score"].mean()
    print(f"{arm} seed {seed}: " + ", ".join(f"{k} {v:.2f}" for k, v in means.items()), flush=True)
    ids, tsne = [], None
    if arm in WINDOW_ARMS:
        z = embeddings(run_dir, max(2, args.games // 4))
        for role, part in z.groupby("role"):
            ids.append({"arm": arm, "seed": seed, "role": role} | identification(part, seed))
        if arm == "losi" and seed == args.seeds[0]:
            tsne = z[z["role"] == "attacker"]
    return games, ids, tsne


def train_and_play(args) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every (arm, seed) run of :func:`one_run`, ``--jobs`` at a time in worker processes (the window arms,
    three times slower, first); the results are gathered in the arms' order, not the order they finished."""
    runs = [(arm, seed) for arm in ARMS for seed in args.seeds]
    slow_first = sorted(runs, key=lambda run: run[0] not in WINDOW_ARMS)
    with job_pool(args.jobs) as pool:
        futures = {run: pool.submit(one_run, *run, args) for run in slow_first}
        results = [futures[run].result() for run in runs]
    for tsne in (r[2] for r in results if r[2] is not None):
        tsne_figure(tsne, args.out / "losi_tsne.png", args.seeds[0])
    return pd.concat([r[0] for r in results], ignore_index=True), pd.DataFrame([i for r in results for i in r[1]])


def write_report(args, table: pd.DataFrame, controls: pd.DataFrame, ident: pd.DataFrame, ratio: float) -> None:
    """``--out``/report.md: the scores, LOSI against its controls, the identification figures and the t-SNE."""
    seen = "every lander in view" if args.view_radius is None else f"opponents hidden beyond {args.view_radius:g} m"
    lines = [
        f"# LOSI vs PPO against a mixture of lander strategies (seeds {args.seeds}, {args.timesteps} env steps)",
        "",
        f"Observation: {seen}. Seen in training: {', '.join(SEEN)} (the single arm: "
        f"{ARMS['single']['pool_mixture'][0]} only). Held out: {', '.join(HELD_OUT)}. {args.games} games per run "
        "and strategy; score 1 / 0.5 / 0, the mean over seeds with a t 95% interval over seeds.",
        "",
        table.to_markdown(index=False, floatfmt=".3f"),
        "",
        f"RATIO losi_vs_ppo_heldout={ratio:.2f}",
        "",
        "LOSI's held-out score against each control (Welch's t test over seeds, Holm over the three; "
        "`detectable`: the smallest difference these seeds find 80% of the time):",
        "",
        controls.to_markdown(index=False, floatfmt=".3f"),
        "",
        "Identification: NMI of k-means clusters of z against the strategy, and a linear probe on held-out games.",
        "",
        ident.to_markdown(index=False, floatfmt=".3f"),
        "",
        "![t-SNE of z](losi_tsne.png)",
        "",
    ]
    (args.out / "report.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
