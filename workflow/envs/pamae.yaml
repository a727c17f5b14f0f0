# Software for every rule when Snakemake runs with --software-deployment-method conda.
# Local runs (make reproduce) use the project's .venv instead.
channels: [conda-forge]
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.lock
      - -e ../..
