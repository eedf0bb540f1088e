# The software every rule runs with. `make setup` builds the same set as a pip venv
# from requirements.txt (conda is not reachable on our machines); with conda, use
# `snakemake --sdm conda`.
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.txt
      - -e ../..
