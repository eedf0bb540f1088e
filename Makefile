# Two entry points: `make run` (set up + whole workflow on the bundled example)
# and `make test` (set up + every test, as CI runs them). `make test-fast` is the
# development lane: the tests marked `slow` (workflow runs, big meshes) deselected.
# Set-up is a pinned venv from PyPI.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
CORES  ?= 2

.PHONY: setup system run test test-fast lint bench example-subjects clean

setup: $(STAMP)

# Debian packages beyond PyPI (EGL/Mesa for the pictures, Chromium for the viewer test):
# installed when missing, as root only (see tools/system_packages.sh).
system:
	bash tools/system_packages.sh

$(STAMP): requirements.txt pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r requirements.txt
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

run: $(STAMP) system
	$(BIN)/snakemake --workflow-profile profiles/default --cores $(CORES)
	$(BIN)/snakemake --workflow-profile profiles/default --cores $(CORES) --report results/report.html

test: $(STAMP) system
	$(BIN)/python -m pytest

test-fast: $(STAMP) system
	$(BIN)/python -m pytest -m "not slow"

lint: $(STAMP)
	$(BIN)/snakemake --lint

# Every benchmark (about 25 min on 2 cores); each prints its figures, see docs/validation.md "Speed".
bench: $(STAMP)
	$(BIN)/python benchmarks/bench_otsu.py
	$(BIN)/python benchmarks/bench_marching_cubes.py
	$(BIN)/python benchmarks/bench_decimate.py
	$(BIN)/python benchmarks/bench_cdt.py
	$(BIN)/python benchmarks/bench_stages.py
	$(BIN)/python benchmarks/bench_slices.py
	$(BIN)/python benchmarks/bench_cohort.py
	$(BIN)/python benchmarks/bench_header_bomb.py
	$(BIN)/python benchmarks/bench_tetwild.py
	$(BIN)/python benchmarks/bench_discs.py
	$(BIN)/python benchmarks/bench_personalisation.py

# Regenerate the bundled example subjects from the standard models' landmarks
# (see tools/make_example_subjects.py for how each is made).
example-subjects: $(STAMP)
	printf 'subject\tlevel\tcontrol_points\n' > /tmp/vertebraflow-no-subjects.tsv
	$(BIN)/snakemake --cores $(CORES) --config subjects=/tmp/vertebraflow-no-subjects.tsv -- \
		results/standard/L1/landmarks.csv results/standard/L2/landmarks.csv results/standard/L3/landmarks.csv \
		results/standard/L4/landmarks.csv results/standard/L5/landmarks.csv
	$(BIN)/python tools/make_example_subjects.py

clean:
	rm -rf results .snakemake
