# brace-design: set-up, the cohort pipeline, tests and benchmarks.
# `make cohort` and `make test` work on a fresh Debian machine as root.
PY      ?= python3
VENV    ?= .venv
BRACE   := $(VENV)/bin/brace
PIPELINE ?= pipelines/default.yaml
WORK    ?= work
RESULTS ?= results
SUBJECTS ?= $(basename $(notdir $(wildcard subjects/*.yaml)))
SETFLAGS ?=

STAMP := $(VENV)/.installed

.PHONY: setup cohort test bench clean system-deps
.DELETE_ON_ERROR:

setup: $(STAMP)

# System libraries: SuiteSparse headers (CHOLMOD for scikit-sparse) and OpenBLAS.
system-deps:
	@if ! dpkg -s libsuitesparse-dev libopenblas-dev >/dev/null 2>&1; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libsuitesparse-dev libopenblas-dev; \
	fi

$(STAMP): pyproject.toml
	$(MAKE) system-deps
	$(PY) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q -e '.[test]'
	touch $@

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

# --- the cohort: one chain of stage files per subject -------------------------------
MESHES := $(SUBJECTS:%=$(WORK)/%/mesh.h5)

cohort: $(STAMP) $(MESHES)

$(WORK)/%/mesh.h5: subjects/%.yaml $(PIPELINE) $(STAMP)
	$(BRACE) mesh $< -o $@ --pipeline $(PIPELINE) $(SETFLAGS)

clean:
	rm -rf $(WORK) $(RESULTS)
