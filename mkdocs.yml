site_name: pneumatic-gym
site_description: Gymnasium environments, adaptive fuzzy controllers (ANFC, AFPDC) and RL baselines for pneumatic position control
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest

# Every problem is a warning, and `mkdocs build --strict` turns warnings into errors: a link to a page
# or an anchor that does not exist, a page missing from the nav, a nav entry without its file.
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  # GitHub's heading anchors, so a link to `page.md#a-heading` works on the site and on GitHub alike
  - toc:
      permalink: true
      slugify: !!python/object/apply:pymdownx.slugs.slugify
        kwds:
          case: lower
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - User guide:
      - Install: guide/install.md
      - The environments: guide/environments.md
      - The plants' parameters: guide/plants.md
      - The vector env: guide/vector.md
      - Controllers and the policy protocol: guide/controllers.md
      - The harness and scenarios: guide/harness.md
      - RL training: guide/rl-training.md
      - Calibration: guide/calibration.md
      - Scaling on Ray: guide/scaling.md
  - API reference:
      - pneumatic_gym: api/pneumatic_gym.md
      - envs: api/envs.md
      - plants: api/plants.md
      - loads: api/loads.md
      - references: api/references.md
      - evaluation: api/evaluation.md
      - calibration: api/calibration.md
      - controllers: api/controllers.md
      - studies: api/studies.md
  - Reports:
      - Results: results.md
      - Paper reproduction: reproduction.md
      - Reproduction of the controllers: reproduction-controllers.md
      - Tuning: tuning.md
      - RL: rl.md
      - Performance: performance.md
      - The nonlinear model: nonlinear.md
      - MPC: mpc.md
      - Scaling: scaling.md
      - Calibration: calibration.md
      - Friction data (Zillen et al.): data/zillen-friction/README.md
