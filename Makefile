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
# Exact versions (requirements/lock.py): the venv, the isolated builds, the peer benchmark.
LOCK       := requirements/lock.txt
BUILD_LOCK := requirements/build.txt
PEERS_LOCK := requirements/peers.txt
# pip >= 26.2: -c pins what is installed, --build-constraint what isolated builds install
PIP_LOCKED = $(VENV)/bin/pip install -q -c $(LOCK) --build-constraint $(BUILD_LOCK)

.PHONY: setup lock cohort test bench bench-peers sweep clean system-deps lint mutants pareto
.DELETE_ON_ERROR:

setup: $(STAMP)

# System libraries: SuiteSparse headers (CHOLMOD for scikit-sparse) and OpenBLAS.
system-deps:
	@if ! dpkg -s libsuitesparse-dev libopenblas-dev >/dev/null 2>&1; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libsuitesparse-dev libopenblas-dev; \
	fi

$(STAMP): pyproject.toml $(LOCK) $(BUILD_LOCK)
	$(MAKE) system-deps
	$(PY) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q $$(grep -E '^(pip|setuptools)==' $(LOCK))
	$(PIP_LOCKED) -e '.[test]'
	$(VENV)/bin/python requirements/lock.py check $(VENV)
	touch $@

# Resolve the lock afresh (newest releases within pyproject.toml, the peers' requirement files
# and requirements/build.in) and rewrite requirements/{lock,build,peers}.txt; about 10 min.
lock: system-deps
	$(PY) requirements/lock.py refresh

test: $(STAMP) lint
	$(VENV)/bin/python -m pytest -q

# --- the cohort: one chain of stage files per subject -------------------------------
# mesh -> init-brace -> simulate (initial design) -> optimize (adjoint, and fd baseline) -> report
# A subject without an equilibrium does not stop the others: simulate and optimize write
# FILE.h5.failed instead of FILE.h5 (--record-failure, exit 0), the report lists it as failed,
# and `cohort` exits non-zero at the end; the next run redoes what is missing.
SIMS    := $(SUBJECTS:%=$(WORK)/%/sim.h5)
OPTS    := $(SUBJECTS:%=$(WORK)/%/opt.h5)
FDOPTS  := $(SUBJECTS:%=$(WORK)/%/opt_fd.h5)
WARMOPTS := $(SUBJECTS:%=$(WORK)/%/opt_fdwarm.h5)
# FD=1: Table 3 against finite differences as in the paper (each perturbed design solved like any
# design); also a second Table 3 against warm-started finite differences in $(RESULTS)/fd_warm/
FD      ?= 1
ifeq ($(FD),1)
REPORT_INPUTS := $(OPTS) $(FDOPTS)
WARM_TABLE := $(RESULTS)/fd_warm/timing.csv
else
REPORT_INPUTS := $(OPTS)
WARM_TABLE :=
endif

EXPORTS := $(SUBJECTS:%=$(RESULTS)/%_brace.stl)

# the failure records a run may leave (checked by the shell when `cohort` runs, after every step)
FAILURES = $(addsuffix .failed,$(SIMS) $(OPTS) $(if $(filter 1,$(FD)),$(FDOPTS) $(WARMOPTS)))

cohort: $(RESULTS)/cobb.csv $(EXPORTS) $(WARM_TABLE)
	@failed=$$(ls $(FAILURES) 2>/dev/null); if [ -n "$$failed" ]; then \
	  echo "cohort: tables and figures in $(RESULTS)/; FAILED (see $(RESULTS)/failed.md):" $$failed >&2; exit 1; fi
	@echo "cohort done: tables and figures in $(RESULTS)/"

$(WORK)/%/mesh.h5: subjects/%.yaml $(PIPELINE) | $(STAMP)
	$(BRACE) mesh $< -o $@ --pipeline $(PIPELINE) $(SETFLAGS)

$(WORK)/%/brace.h5: $(WORK)/%/mesh.h5
	$(BRACE) init-brace $< -o $@

$(WORK)/%/sim.h5: $(WORK)/%/brace.h5
	$(BRACE) simulate $< -o $@ --gradient --record-failure

$(WORK)/%/opt.h5: $(WORK)/%/sim.h5
	$(BRACE) optimize $< -o $@ --gradient adjoint --record-failure

$(WORK)/%/opt_fd.h5: $(WORK)/%/sim.h5
	$(BRACE) optimize $< -o $@ --gradient fd --set gradient.fd_solve=fresh --record-failure

$(WORK)/%/opt_fdwarm.h5: $(WORK)/%/sim.h5
	$(BRACE) optimize $< -o $@ --gradient fd --set gradient.fd_solve=warm --record-failure

$(RESULTS)/cobb.csv: $(REPORT_INPUTS)
	$(BRACE) report $(OPTS) -o $(RESULTS)

$(RESULTS)/fd_warm/timing.csv: $(OPTS) $(WARMOPTS)
	$(BRACE) report $(OPTS) -o $(RESULTS)/fd_warm --fd-suffix _fdwarm --no-figures

# ParaView trunk, the brace with its contact pressure, and the brace shell for fabrication, per subject
$(RESULTS)/%_brace.stl: $(WORK)/%/opt.h5
	$(BRACE) export $< --vtu $(RESULTS)/$*_trunk.vtu --brace-vtu $(RESULTS)/$*_brace_pressure.vtu --stl $@ --skip-failed

# The Cobb-force front of every subject (brace pareto; docs/objective.md), then the report again: it
# adds results/pareto.csv and <id>_pareto.png for the subjects with a pareto.h5 beside opt.h5.
# Not part of `cohort`: about 3-7 optimisations' time per subject.
PARETOS := $(SUBJECTS:%=$(WORK)/%/pareto.h5)
pareto: $(PARETOS) $(OPTS)
	$(BRACE) report $(OPTS) -o $(RESULTS)

$(WORK)/%/pareto.h5: $(WORK)/%/sim.h5
	$(BRACE) pareto $< -o $@

.PRECIOUS: $(WORK)/%/mesh.h5 $(WORK)/%/brace.h5 $(WORK)/%/sim.h5 $(WORK)/%/opt.h5 $(WORK)/%/opt_fd.h5 $(WORK)/%/opt_fdwarm.h5 $(WORK)/%/pareto.h5

# --- the same cohort through Snakemake (workflow/Snakefile; docs/cluster.md) ----------------
# Same commands and stage files as `make cohort`, from the same variables; CORES local cores.
# The `cluster` extra (snakemake and its SLURM executor plugin) goes into the venv on demand.
CORES   ?= 2
CLUSTER_STAMP := $(VENV)/.installed-cluster
SNAKEMAKE_CONFIG = brace=$(BRACE) subjects="$(SUBJECTS)" pipeline=$(PIPELINE) fd=$(FD) \
  work=$(WORK) results=$(RESULTS) setflags="$(SETFLAGS)"

.PHONY: cohort-snakemake test-slurm

$(CLUSTER_STAMP): $(STAMP) pyproject.toml
	$(VENV)/bin/pip install -q -e '.[cluster]'
	touch $@

cohort-snakemake: $(CLUSTER_STAMP)
	$(VENV)/bin/snakemake --cores $(CORES) --config $(SNAKEMAKE_CONFIG)

# The workflow through a real one-node SLURM cluster on localhost: installs slurm-wlm and munge,
# starts and stops the daemons itself (root; not part of `make test`)
test-slurm: $(CLUSTER_STAMP)
	VENV=$(VENV) bash workflow/slurm/test.sh

# speed-accuracy sweep on one subject (docs/accuracy.md): SWEEP_SUBJECT=S1
SWEEP_SUBJECT ?= S1
sweep: $(STAMP)
	$(BRACE) sweep subjects/$(SWEEP_SUBJECT).yaml -o $(RESULTS)/sweep $(SETFLAGS)

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/run.py --out $(RESULTS)/bench.json

# Mutation check (benchmarks/mutants.py; not part of `make test`, about half an hour): deliberate
# bugs, each on a copy of the tree, and the test suite must fail on every one.
MUTANT_JOBS ?= 2
mutants: $(STAMP)
	@mkdir -p $(RESULTS)
	$(VENV)/bin/python benchmarks/mutants.py --jobs $(MUTANT_JOBS) --out $(RESULTS)/mutants.json

# Peer FEM tools on one shared problem (docs/peers.md); optional, not part of `make test`.
# The peers go into the venv on demand, at the versions of requirements/peers.txt: torch first
# from its local CPU build (an unpinned torch, as torch-fem asks for, would be a CUDA build of
# several GB), then the others (SfePy builds from source, pinned by requirements/build.txt).
# PEERS_JAX=1 adds jax-fem, whose petsc4py builds from source (about 20 min; not locked).
PEERS_JAX ?= 0
bench-peers: $(STAMP)
	$(PIP_LOCKED) -c $(PEERS_LOCK) torch==2.13.0
	$(PIP_LOCKED) -c $(PEERS_LOCK) -r benchmarks/peers/requirements.txt
	@if [ "$(PEERS_JAX)" = 1 ]; then $(PIP_LOCKED) -r benchmarks/peers/requirements-jax.txt; fi
	$(VENV)/bin/python requirements/lock.py check-peers $(VENV)
	$(VENV)/bin/python benchmarks/peers/run.py --out $(RESULTS)/bench_peers.json --mesh-dir $(WORK)/bench_peers

clean:
	rm -rf $(WORK) $(RESULTS)

# Architecture (the layer contract in pyproject.toml) and lint checks; part of `make test`
lint: $(STAMP)
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .
