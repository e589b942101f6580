# Conda environment, kept in step with pyproject.toml (the Makefile's .venv is the reference set-up).
name: assured-marl
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -e .[all]
