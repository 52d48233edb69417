site_name: jaxsus
site_description: A differentiable JAX simulator and controller optimiser for active suspensions on deformable soil
strict: true
# `make docs` (docs/build.py) assembles the pages into .docs_build/: docs/ as written, the
# generated tables included, the figures and the executed notebooks copied in.
docs_dir: .docs_build
site_dir: site
# Every kind of bad link is a warning, and strict turns warnings into a failed build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
nav:
  - Home: index.md
  - Usage:
      - Getting started: getting-started.md
      - The model: model.md
      - Ride comfort: comfort.md
      - Actuators: actuators.md
      - Soil identification: identification.md
      - Rut soil and multi-pass: rut-soil.md
  - Commands:
      - simulate, road, lqr, soils, multipass: commands.md
      - compare and paper: paper.md
      - tune: tuning.md
      - sweep: sweep.md
      - frf: frf.md
      - montecarlo: montecarlo.md
      - identify and soil-test: identify.md
  - Examples (notebooks):
      - Overview: notebooks.md
      - Quickstart: notebooks/01_quickstart.ipynb
      - Soft soil: notebooks/02_soft_soil.ipynb
      - Soil identification: notebooks/03_soil_identification.ipynb
      - Gradients and tuning: notebooks/04_gradients_and_tuning.ipynb
      - Monte Carlo: notebooks/05_monte_carlo.ipynb
  - API reference: api.md
  - Developer docs:
      - Architecture: architecture.md
      - How the results are checked: testing.md
      - Performance: performance.md
      - Changes: changes.md
