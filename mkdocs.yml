# The docs site: `mkdocs serve` to browse it locally, `mkdocs build --strict` as CI does.
# MkDocs because the docs are already Markdown (the SPEC, the result tables), Material for search and
# navigation, and mkdocstrings, whose Python handler reads the docstrings statically (griffe), so the
# API reference builds without importing JAX.
site_name: jaxnav
site_description: Pure-JAX SAC mobile-robot navigation with fused sparse and shaping rewards
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment: environment.md
  - Using jaxnav with your trainer: ecosystem.md
  - Training: training.md
  - Training on a cluster: cluster.md
  - Evaluation and policy files: evaluation.md
  - Reproducing the paper: reproduction.md
  - The remedy: remedy.md
  - The planners: planner.md
  - Published results: results/README.md
  - Benchmarks: benchmarks.md
  - Specification: SPEC.md
  - API reference:
      - api/index.md
      - The world: api/world.md
      - The learner: api/learner.md
      - The experiment: api/experiment.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            docstring_style: google
            # Args/Returns/Raises sections as tables of name, type and description; a class's constructor
            # arguments in the class's own docstring (the env's, the adapters').
            docstring_section_style: table
            merge_init_into_class: true
            docstring_options:
              ignore_init_summary: true
              returns_multiple_items: false
            # Signatures with their annotations, on their own lines under the heading, names linked.
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            line_length: 100
            # Each module and class opens with a table of its members; a dataclass's fields (EnvParams,
            # EnvState, SACConfig, ...) are listed with their types, defaults and docstrings.
            summary: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_attribute_values: true
            filters: ["!^_"]
            heading_level: 2
validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
exclude_docs: |
  results/screens/
