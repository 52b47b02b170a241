# Settings of the cohort workflow (workflow/Snakefile). Paths are relative to the directory
# snakemake runs in (the repository root). Override any key on the command line:
#   snakemake --cores 2 --config subjects="S1 S2" pipeline=pipelines/coarse.yaml fd=0
# `make cohort-snakemake` passes the Makefile's variables (SUBJECTS, PIPELINE, FD, WORK,
# RESULTS, SETFLAGS) the same way, so both runners build the same files.

# the CLI; on a cluster it must be reachable from every node (a shared file system)
brace: .venv/bin/brace

# subject ids, files subjects/<id>.yaml: a list or a space-separated string;
# blank = every subjects/*.yaml, in sorted order (as `make cohort`)
subjects:

# the mesh pipeline, and extra flags for `brace mesh` (e.g. "--set mesh.max_volume_m3=1e-3")
pipeline: pipelines/default.yaml
setflags: ""

# stage files per subject (<work>/<id>/*.h5), and the tables, figures and exports
work: work
results: results

# 1: Table 3 against finite differences (opt_fd.h5, fresh solves) and a second Table 3 against
# warm-started finite differences in <results>/fd_warm/; 0: adjoint only
fd: 1

# the uncertainty study (`brace uq`, docs/uncertainty.md) of these subjects (blank: none), in
# uq_chunks jobs gathered into <results>/<id>_uq.csv
uq_subjects:
uq_samples: 200
uq_seed: 0
uq_chunks: 4
