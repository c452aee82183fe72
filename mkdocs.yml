# The documentation site: `make docs` (strict: any warning fails the build). Offline by design: no
# web fonts (font: false), no plugin that fetches at build time. The lesson pages are generated from
# lessons/*.py by docs/hooks/lessons.py; the API reference is read from the docstrings (mkdocstrings,
# numpydoc style) without importing the package.
site_name: recon-sandbox
site_description: A PyBullet teaching sandbox for model predictive control of a reconnaissance quadrotor
docs_dir: docs
site_dir: runs/site
use_directory_urls: false
exclude_docs: |
  hooks/
strict: true

validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

hooks:
  - docs/hooks/lessons.py

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.arithmatex:
      generic: true

nav:
  - Home: index.md
  - The command line: cli.md
  - The paper:
      - The paper, as this project reads it: paper.md
      - Where the sandbox departs from it: deviations.md
      - Does it behave like the paper?: paper-behaviour.md
      - Calibration: calibration.md
  - The model:
      - The drone and its plant: model.md
      - Sensors and heat: sensors-heat.md
  - Control:
      - The NMPC: nmpc.md
      - Safety: safety.md
      - Disturbances and robustness: robustness.md
      - Sweeps and comparisons: sweeps.md
      - Speed: speed.md
      - Baselines: baselines.md
      - Your own controller: own_controller.md
      - Gymnasium environments: gym.md
  - Lessons:
      - lessons.md
      - The lessons as notebooks: notebooks.md
      - 1 The plant: lessons/01_plant.md
      - 2 The model: lessons/02_model.md
      - 3 Linear MPC: lessons/03_linear_mpc.md
      - 4 Obstacles: lessons/04_obstacles.md
      - 5 Heat in a convex program: lessons/05_heat_scp.md
      - 6 The NMPC: lessons/06_nmpc.md
      - 7 Obstacles in the NMPC: lessons/07_obstacles_nmpc.md
      - 8 The flying arena: lessons/08_arena.md
      - 9 A safety filter: lessons/09_safety.md
      - 10 Wind and integral action: lessons/10_wind.md
      - The lessons in full:
          - 01_plant.py: lessons/code/01_plant.md
          - 02_model.py: lessons/code/02_model.md
          - 03_linear_mpc.py: lessons/code/03_linear_mpc.md
          - 04_obstacles.py: lessons/code/04_obstacles.md
          - 05_heat_scp.py: lessons/code/05_heat_scp.md
          - 06_nmpc.py: lessons/code/06_nmpc.md
          - 07_obstacles_nmpc.py: lessons/code/07_obstacles_nmpc.md
          - 08_arena.py: lessons/code/08_arena.md
          - 09_safety.py: lessons/code/09_safety.md
          - 10_wind.py: lessons/code/10_wind.md
      - For instructors: instructors.md
  - API reference:
      - api/index.md
      - sandbox.model: api/model.md
      - sandbox.sim: api/sim.md
      - sandbox.control: api/control.md
      - sandbox.scenario and params: api/scenario.md
      - sandbox.planning: api/planning.md
      - Runs, logs, metrics: api/runs.md
      - sandbox.plots: api/plots.md
      - sandbox.envs: api/envs.md
      - sandbox.widgets: api/widgets.md
