# tbro's documentation site: `mkdocs build --strict` (the test suite does it, tests/docs/);
# `mkdocs serve` to read it locally. Nothing is fetched from the network at build or view time.
site_name: tbro
site_description: Task-based robust optimization — conformal uncertainty sets, exact robust counterparts, differentiable robust layers
docs_dir: docs
site_dir: site
use_directory_urls: false   # the built site works from file:// (the browser test opens it so)
strict: true
exclude_docs: |
  _tools/

theme:
  name: material
  font: false               # no web fonts: the site must not need the network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

hooks:
  - docs/_tools/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - offline               # search works from file:// too (the browser test opens the site so)
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            extensions:
              - docs/_tools/griffe_tbro.py:TbroDocs
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - PICNN scores and lifts: concepts/picnn.md
      - Conformal calibration: concepts/calibration.md
      - Sets and robust counterparts: concepts/sets.md
      - RobustLayer and its backends: concepts/layers.md
      - Trainers and GVM: concepts/training.md
      - Domains and executors: concepts/domains.md
      - Running experiments: experiments.md
  - Domains:
      - Power grid: domains/power_grid.md
      - Storage (PJM): domains/storage.md
      - Navigation (MultiON): domains/navigation.md
      - Navigation baselines, the record: domains/navigation_baselines_record.md
  - Tutorial — write your own Domain: tutorial/own-domain.md
  - API reference:
      - Overview: core_api.md
      - tbro.nn (PICNN): reference/nn.md
      - tbro.calibration: reference/calibration.md
      - tbro.sets: reference/sets.md
      - tbro.robust: reference/robust.md
      - tbro.layers: reference/layers.md
      - tbro.predictors: reference/predictors.md
      - tbro.training and tbro.aggregators: reference/training.md
      - tbro.task: reference/task.md
      - tbro.domain, registry, config, cli: reference/domain.md
      - tbro.experiment and tbro.executors: reference/experiment.md
      - tbro.report, io, provenance, errors: reference/report.md
