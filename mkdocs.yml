site_name: funnel_jax
site_description: Batched, differentiable simulation of the safe robust adaptive funnel controller of an underactuated marine robot, in JAX.
docs_dir: docs
strict: true
exclude_docs: |
  hooks/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: info   # math in docstrings, e.g. "sat(…)(…)", reads as a link; pages to pages and anchors stay strict
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks/results_files.py
  - docs/hooks/cli_help.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false    # types are in the signatures, not repeated in Args:
              warn_unknown_params: false   # "x, y: …" documents two parameters in one line
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

nav:
  - Home: index.md
  - Guide:
      - A first map: guide/first-map.md
      - Sweeps: guide/sweeps.md
      - Verification: guide/verification.md
      - The escalating check: guide/verification-ladder.md
      - Grids that refine at the boundary: guide/refinement.md
      - Tuning gains: guide/tuning.md
      - The real boat: guide/real-boat.md
      - Extending: guide/extending.md
      - Clusters and Slurm: guide/cluster.md
  - Reference:
      - The model, and how the paper is read: reference/model.md
      - Metrics: reference/metrics.md
      - Numerics: reference/numerics.md
      - Studies and tuning, their numbers: reference/studies.md
      - Command line: reference/cli.md
      - Bad input and crashes: reference/errors.md
      - Tests: reference/tests.md
  - Results:
      - Simulation A reproduced: results/simulation-a.md
      - The maps: results/maps.md
      - The real boat and the baselines: results/real-boat.md
      - Performance: results/performance.md
  - API:
      - Layout: api/index.md
      - The contract: api/contract.md
      - Model: api/model.md
      - Simulation: api/sim.md
      - Sweeps: api/sweep.md
      - Tuning: api/tune.md
      - Analysis: api/analysis.md
      - Studies: api/study.md
      - Benchmarks: api/bench.md
