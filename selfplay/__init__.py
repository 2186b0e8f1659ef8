"""selfplay: competitive multi-agent RL on Stable-Baselines3.

The code names the papers it follows by number, "seed NNN" (docs/references.md says what each contributes):

- seed 000: "LOSI: Improving Multi-Agent Reinforcement Learning via Latent Opponent Strategy Identification",
  anonymous submission to ICLR 2026 (OpenReview, 2025, https://openreview.net/forum?id=S0KGzCEhJp).
- seed 001: Y. Liu, Y. Li, X. Xu, Y. Dou, D. Liu, "Heterogeneous Skill Learning for Multi-agent Tasks",
  NeurIPS 2022.
- seed 002: "Emergent Autonomous Racing via Multi-Agent Proximal Policy Optimization" (authors and year not in
  the copy used, and no public record found).
- seed 003: "Empirical analysis of exploration strategies in QMIX", Master's thesis, Universitat Pompeu Fabra
  (supervisor Vicenç Gómez).
- seed 004: "From Static to Adaptive: A Performance and Representational Analysis of Competitive MARL Training
  Paradigms" (authors and year not in the copy used, and no public record found).

No arXiv id was found for any of them.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("selfplay")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"
