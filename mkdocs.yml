site_name: sga — 3D scene graph alignment
site_description: The reference implementation of OpenSGA (3D scene graph alignment)
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - admonition
  - tables
  - toc: {permalink: true}
  - pymdownx.superfences
  - pymdownx.snippets: {base_path: ["."], check_paths: true}
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
nav:
  - Home: index.md
  - Install: install.md
  - Data: data.md
  - Training: training.md
  - Evaluation: evaluation.md
  - User tools: user-tools.md
  - Architecture: architecture.md
  - Benchmarks:
      - Summary: benchmarks.md
      - Results (generated): benchmark-results.md
      - Why the demo lost, and what changed: demo-analysis.md
  - Security: security.md
  - Changelog: changelog.md
  - API reference:
      - sga: api/sga.md
      - sga.data: api/data.md
      - sga.data.io: api/data-io.md
      - sga.data.cache: api/data-cache.md
      - sga.nn: api/nn.md
      - sga.models: api/models.md
      - sga.losses: api/losses.md
      - sga.allocators: api/allocators.md
      - sga.metrics: api/metrics.md
      - sga.geometry: api/geometry.md
      - sga.geometry.registration: api/geometry-registration.md
      - sga.index: api/scene-index.md
      - sga.pipelines: api/pipelines.md
      - sga.report: api/report.md
      - sga.lit: api/lit.md
