site_name: nmpc_gym
site_description: >-
  Gymnasium environments and an NMPC + EKF policy for a 2-DOF robot arm, a 2D cable crane
  and a wheeled mobile robot ("Mixed Hard and Soft Techniques in Nonlinear Control")
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
hooks:
  - docs/hooks/site.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_submodules: false
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn
nav:
  - Home: index.md
  - Guide:
      - Environments: environments.md
      - Models and references: models.md
      - NMPC + EKF: nmpc-ekf.md
      - Evaluation: evaluation.md
      - Results and the leaderboard: results.md
      - RL agents and training: training.md
      - "Mixed hard and soft: NMPC and learning": mixed.md
      - Speed and compilation: speed.md
      - Friction identification: friction.md
      - Real-time runner: realtime.md
      - Adding a plant: adding-a-plant.md
      - Plants from equations: equations.md
      - Project layout: layout.md
  - API reference:
      - nmpc_gym.plants: api/plants.md
      - nmpc_gym.plants.symbolic: api/symbolic.md
      - nmpc_gym.envs: api/envs.md
      - nmpc_gym.models: api/models.md
      - nmpc_gym.agents: api/agents.md
      - nmpc_gym.agents.nmpc: api/nmpc.md
      - nmpc_gym.agents.ekf: api/ekf.md
      - nmpc_gym.agents.registry, store: api/registry.md
      - nmpc_gym.evaluation: api/evaluation.md
      - nmpc_gym.training: api/training.md
      - nmpc_gym.realtime: api/realtime.md
      - nmpc_gym.commands: api/commands.md
      - nmpc_gym.jobs: api/jobs.md
  - Changelog: changelog.md
