# Documentation of multihop: `mkdocs build --strict` (tests/test_docs.py does it
# into a temporary folder) or `mkdocs serve` for a live preview.
# Needs the docs packages: pip install -e ".[docs]". The pages are plain Markdown
# with their outputs committed: python docs/_hooks/regen.py regenerates them.
site_name: multihop
site_description: >-
  Design, certify and simulate distributed hybrid observers with multi-hop
  decomposition (Bertollo, Millán, Orihuela, Seuret, Zaccarian).
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - toc.follow

# helpers of the build, not pages
exclude_docs: |
  _hooks/

hooks:
  - docs/_hooks/multihop_docs.py   # the tutorial page, the snippets' root

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Your own network: own-network.md
  - Parameter sweeps: sweeps.md
  - Your own plant with inputs: inputs.md
  - Running on a network: running.md
  - Imperfect networks: imperfect.md
  - Tutorial (notebook): tutorial.md        # generated from examples/tutorial.ipynb
  - Notation: notation.md
  - Conventions: conventions.md
  - Consensus targets: consensus.md
  - How multihop compares: compare.md
  - Theory notes: theory.md
  - Architecture: architecture.md
  - CLI reference: cli.md                   # generated from the typer app (regen.py)
  - Python API: api.md

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]      # --8<-- "src/multihop/examples/ring20.toml" includes a file of the repository
      check_paths: true     # a missing file fails the build

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            extensions:
              - docs/_hooks/griffe_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: false
