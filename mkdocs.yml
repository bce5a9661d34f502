site_name: offbench
site_description: A D4RL-style benchmark and dataset registry for discrete-action offline RL
# repo_url: set it to link repository files to the forge instead of copies in the site
# (docs/hooks.py); extra.repo_branch names the branch (default main).
docs_dir: docs
site_dir: site
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            docstring_style: sphinx
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Datasets and format: datasets.md
  - MinAtar: minatar.md
  - Agents and writing a method: agents.md
  - A new method on the leaderboard: submit.md
  - Offline policy evaluation: ope.md
  - Runs: runs.md
  - Sweeps and scaling: sweeps.md
  - Reports and the leaderboard site: reports.md
  - Results: results.md
  - Speed and bf16: speed.md
  - Guarantees: guarantees.md
  - Python API: api.md
  - CLI reference: cli.md
  - Development: development.md
