site_name: auv-env
site_description: Multi-AUV formation control on SE(3), as PettingZoo and Gymnasium environments, with the paper's controller as a reference policy
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
    - content.code.copy
  palette:
    primary: indigo
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false  # the types are in the signatures and the prose
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
hooks:
  - docs/_hooks/pages.py
exclude_docs: |
  _hooks/
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorial: tutorial.md
  - The environments: environments.md
  - Scenarios and their schema: scenarios.md
  - The batch: batch.md
  - The reference controller and the paper: paper.md
  - Residual RL and the study: residual-rl.md
  - Beyond the paper:
      - A safety shield: shield.md
      - Acoustic communication and sonar: acoustic.md
      - Fleets of any size and kind: fleets.md
  - Ray (sweeps, evaluations, RLlib): ray.md
  - Clients (SB3, TorchRL, BenchMARL, RLlib): clients.md
  - Performance and threads: performance.md
  - Reliability: reliability.md
  - Conventions and layout: conventions.md
  - Design document: design.md
  - API reference: api.md
  - Changelog: changelog.md
