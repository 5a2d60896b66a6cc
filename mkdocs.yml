site_name: flexlink
site_description: FMI 2.0 co-simulation of a single-link flexible robot arm
docs_dir: docs
strict: true
exclude_docs: |
  /_hooks/
hooks:
  - docs/_hooks/fmu_tables.py
  - docs/_hooks/cli_defaults.py
  - docs/_hooks/docstring_roles.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true
  - pymdownx.highlight
  - mkdocs-click
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - Your first closed loop: tutorials/first-run.md
      - A parameter sweep: tutorials/first-sweep.md
      - The paper's figures: tutorials/paper.md
      - In a notebook: tutorials/notebook.md
  - How-to guides:
      - how-to/index.md
      - Describe a system in TOML: how-to/toml-system.md
      - Put an encoder in the loop: how-to/encoder.md
      - Sweep on a Dask cluster: how-to/cluster.md
      - Use the FMUs in another tool: how-to/export.md
      - Check an FMU: how-to/check-fmu.md
      - Run the tests: how-to/testing.md
      - Build this site: how-to/docs.md
  - Concepts:
      - concepts/index.md
      - The model: concepts/model.md
      - The controllers: concepts/controllers.md
      - The observer: concepts/observer.md
      - Masters and delay: concepts/masters.md
      - Robustness and designs: concepts/robustness.md
      - The FMU binary: concepts/fmu-binary.md
      - Run folders: concepts/run-folder.md
  - Reference:
      - reference/index.md
      - Command line: reference/cli.md
      - FMU variables: reference/fmus.md
      - TOML schema: reference/toml.md
      - Python API: reference/python-api.md
      - Source layout: reference/layout.md
  - Results:
      - results/index.md
      - The paper's numbers: results/paper.md
      - Studies: results/studies.md
      - Benchmarks: results/benchmarks.md
      - How the results are tested: results/verification.md
