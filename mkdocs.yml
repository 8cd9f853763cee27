# The docs site: `mkdocs serve` to read it locally, `mkdocs build --strict` in CI
# (pip install -e '.[docs]'). The hooks in docs/hooks/ add the notebooks and the changelog,
# which live outside docs/, and write the CLI reference from the parser.
site_name: fmomr_jax
site_description: A differentiable, vectorised JAX simulator of predefined-time fuzzy neural network control for a Mecanum omnidirectional robot
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - toc.follow
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: light mode

# The hook scripts are the build's, not the site's.
exclude_docs: |
  hooks/

# A link to a missing page or a missing heading fails the strict build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

# The pages `fmomr figures` writes into docs/figures/ are linked from the reproduction page.
not_in_nav: |
  figures/*.md

hooks:
  - docs/hooks/site.py

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # Arrays are typed loosely in the code; the docstrings give shapes and units.
              warn_missing_types: false
              # A Returns section is one description, its lines wrapped at the same indent.
              returns_multiple_items: false
              returns_named_value: false
            docstring_section_style: list
            extensions:
              - docs/hooks/griffe_docstrings.py
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
  # The notebooks are rendered as they are committed, without outputs (tests/test_notebooks.py
  # executes each in CI). FMOMR_DOCS_EXECUTE=true runs them during the build (minutes; the
  # explorer needs a live kernel, so it is never executed here).
  - mkdocs-jupyter:
      include: ["notebooks/*.ipynb"]
      execute: !ENV [FMOMR_DOCS_EXECUTE, false]
      execute_ignore: ["notebooks/00_explore.ipynb"]
      allow_errors: false
      include_source: true
      cache: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Monte Carlo sweeps: sweeps.md
      - Gradient tuning: tuning.md
      - Falsification: falsification.md
      - Comparing laws: compare.md
      - On a Dask cluster: distributed.md
      - The explorer: exploration.md
      - Writing a component: components.md
      - The laws of the literature: laws.md
      - Reproducing the paper: reproduction.md
  - The model: model.md
  - Reference:
      - API:
          - Overview: api/index.md
          - Simulation: api/simulation.md
          - Parameters and config: api/config.md
          - Components: api/components.md
          - Experiments: api/experiments.md
          - Model functions: api/model.md
          - Utilities: api/utilities.md
      - Command line: cli.md
  # Each notebook's title is its first heading.
  - Notebooks:
      - notebooks/00_explore.ipynb
      - notebooks/01_paper_walkthrough.ipynb
      - notebooks/02_settling_bound_monte_carlo.ipynb
      - notebooks/03_gradient_tuning.ipynb
      - notebooks/04_falsification.ipynb
      - notebooks/05_laws.ipynb
  - Development:
      - Architecture: architecture.md
      - Testing: testing.md
      - Performance: performance.md
      - "Upstream: XLA CPU map count": upstream/xla-cpu-map-count.md
      - Changelog: changelog.md
