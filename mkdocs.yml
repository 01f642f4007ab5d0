site_name: foldopt
site_description: >-
  Trajectory optimisation for dynamic cloth folding with two high-speed hands on two sliders
docs_dir: docs
exclude_docs: |
  gen_reference.py
  __pycache__/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Reference:
      - Problem files: reference/problem.md
      - Command line: reference/cli.md
      - Files: files.md
      - Python API: api.md
  - The model: model.md
  - Planning: planning.md
  - Loops:
      - Verify: verify.md
      - Refine: refine.md
      - Fold: fold.md
      - Learning a fold from trials: learn.md
      - Calibrating on data: fit-physics.md
  - To the robot: export.md
  - Physics: physics.md
  - Many physics runs: execution.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - Notebooks: notebooks.md
  - Development: development.md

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
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            show_source: false
            show_root_heading: false
            members_order: source
            docstring_style: google
            docstring_options:
              # foldopt's docstrings name parameters without repeating their types, and
              # describe related parameters together
              warn_missing_types: false
              warn_unknown_params: false
