# The software environment of every rule, for `snakemake --software-deployment-method conda`.
# conda takes Python and pip from conda-forge and cvr itself (with its pinned ranges, see
# pyproject.toml) from the checkout, installed as a package (not editable: the environment
# does not change when the checkout does; Snakemake makes a new one when this file changes). Without that flag Snakemake runs the rules in the
# environment it runs in, which `make run` bootstraps (.venv/).
channels:
  - conda-forge
dependencies:
  - python >=3.10
  - pip
  - pip:
      - ../..
