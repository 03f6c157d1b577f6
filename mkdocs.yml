site_name: stn_stab
site_description: Video stabilisation with a Spatial Transformer Network (PyTorch + Kornia)
repo_url: ""
docs_dir: docs
theme:
  name: material
  features: [navigation.sections, content.code.copy]
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            show_signature_annotations: true
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
nav:
  - Home: index.md
  - Conventions: conventions.md
  - Stabilising videos: stabilising.md
  - Reliability: reliability.md
  - Embedding and export: embedding.md
  - Training: training.md
  - Datasets (Algorithm 1): dataset.md
  - Metrics: evaluation.md
  - Evaluating on a dataset: evaluate.md
  - Stabilising a dataset (batch, DDP): batch.md
  - Filter selection: filter_selection.md
  - Benchmarks: benchmarks.md
  - Smoothing units: smoothing_units.md
  - API reference: api.md
