site_name: idapbc
site_description: Verified IDA-PBC and adaptive IDA-PBC for underactuated mechanical systems
repo_name: idapbc
docs_dir: docs
site_dir: site
strict: true
# docs/hooks/ holds build code, not pages
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/sphinx_roles.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            show_source: false
            # numpy splits the sections; the Sphinx roles in the text (:class:`X`, :func:`f`, ...) are
            # rendered by docs/hooks/sphinx_roles.py as code, linked where the target is on the API page
            docstring_style: numpy
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_root_heading: true
            heading_level: 2
nav:
  - Getting started: index.md
  - Tutorials:
      - Reproduce the paper: tutorials/reproduce.md
      - Sweeps: tutorials/sweeps.md
      - Your own system: tutorials/own-system.md
  - Guides:
      - Model files: model-files.md
      - Extending idapbc: extending.md
      - How the package is laid out: architecture.md
      - "RealAIGym: swing-up and scores": realaigym.md
      - RealAIGym rules, with their sources: realaigym-notes.md
      - Did it work? Outcomes: outcomes.md
      - Catch basin under a torque bound: basin.md
      - Real machines: machines.md
      - "Scale: caches and Dask": scale.md
      - Input safety: input-safety.md
      - Reliability: reliability.md
      - Hostile-input corpus: hostile-corpus.md
  - Systems:
      - Inertia-wheel pendulum: systems/inertia-wheel.md
      - Cart-pole: systems/cart-pole.md
      - Ball-and-beam: systems/ball-and-beam.md
      - Pendubot: systems/pendubot.md
      - VTOL aircraft: systems/vtol.md
      - DFKI double pendulum: systems/dfki-double-pendulum.md
  - Theory:
      - Adaptive friction (Prop. 1): adaptive-friction.md
      - Adaptive potential (Props. 2, 3): adaptive-potential.md
      - "Adaptive control for Md(q), J2, G(q)": adaptive-general.md
      - Estimators that converge: estimation.md
      - Paper notes: paper-notes.md
  - API reference: api.md
