# The docs site: mkdocs build --strict (CI, .ci/run). MkDocs rather than Sphinx: the guides are the Markdown the
# README held, and mkdocstrings renders the numpydoc docstrings (with their equations) without converting them.
site_name: elastic-joint-hil
site_description: Hardware-in-the-loop service over CAN for a two-motor elastic-joint rig, with a Lipschitz state observer
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
  navigation_depth: 3
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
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
            merge_init_into_class: true
            show_if_no_docstring: false
nav:
  - Home: index.md
  - User guides:
      - The real rig: guide/rig.md
      - Identify your rig: guide/identify.md
      - Running: guide/running.md
      - The observers and their maths: guide/observers.md
      - Timing and estimation on the clock: guide/timing.md
      - Logs, Foxglove, candump, DBC: guide/logs.md
      - Studies: guide/studies.md
      - The accelerometer: guide/accelerometer.md
      - The soft joint: guide/soft-joint.md
      - Long runs: guide/long-runs.md
  - Reference:
      - Configuration: reference/config.md
      - Command line: reference/cli.md
      - Exit codes: reference/exit-codes.md
      - observer API: reference/api/observer.md
      - drivers API: reference/api/drivers.md
  - Development:
      - Architecture and layer rules: development/architecture.md
      - Benches: development/benches.md
      - Benchmark history: development/history.md
