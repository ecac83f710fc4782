# The documentation site: `mkdocs build --strict` (`.ci/run` builds it, warnings as errors) writes site/
# (git-ignored); `mkdocs serve` previews it. The pages are docs/*.md, the API reference is generated from
# the docstrings by mkdocstrings.
site_name: particleviz
site_description: A headless particle-system simulator and recorder (Witkin's Particle System Dynamics)
docs_dir: docs
site_dir: site
strict: true
# docs/_hooks.py: the docstrings' Sphinx roles (:class:`X`) shown as Sphinx shows them
hooks:
  - docs/_hooks.py
exclude_docs: |
  _hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Guide:
      - The command line and scenes: guide.md
      - The physics: physics.md
      - Constraints: constraints.md
      - Recording and viewing: recording.md
      - What survives a failure: reliability.md
      - Parameter sweeps: sweeps.md
      - Extending particleviz: extending.md
      - Screenshots: screens.md
  - Measurements:
      - Accuracy and stability: accuracy.md
      - Speed: speed.md
  - Internals:
      - How the code is laid out: layout.md
  - API reference:
      - particleviz: api/index.md
      - particleviz.record: api/record.md

# every link between pages, and every #anchor, must resolve (with --strict a broken one fails the build)
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # the docstrings give types in the signatures, and document pairs of parameters together
            # ("rtol, atol"): neither is a fault of the page
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3
            merge_init_into_class: true
            filters: ["!^_"]
