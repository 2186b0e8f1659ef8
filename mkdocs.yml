site_name: selfplay
site_description: Competitive multi-agent reinforcement learning on Stable-Baselines3
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Train one run: guides/train.md
      - Compare paradigms: guides/experiment.md
      - Tournaments and ratings: guides/tournament.md
      - Reports: guides/report.md
      - Imitation, leagues, exploitability: guides/imitate-league-exploit.md
      - Ray: guides/ray.md
      - Add a game: guides/add-a-game.md
  - The games: games.md
  - How well the defaults learn: learning.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - Layout: layout.md
  - References: references.md
  - API reference:
      - selfplay: reference/selfplay.md
      - selfplay.commands: reference/commands.md
      - envs: reference/envs.md
      - tournaments: reference/tournaments.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            members_order: source
            show_root_heading: true
            heading_level: 2
