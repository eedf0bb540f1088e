# Cluster runs through Slurm (snakemake-executor-plugin-slurm):
#   .venv/bin/snakemake --workflow-profile profiles/slurm
# Rules declare threads, mem_mb and runtime (minutes); those are sent to sbatch as
# --cpus-per-task, --mem and -t. Change them in `set-resources` below, not with
# --default-resources on the command line (that replaces the whole block below).
executor: slurm
jobs: 10                     # at most this many Slurm jobs queued or running at once
cores: 1                     # with `jobs`: the CPUs of one grouped job (see groups below)
latency-wait: 30             # seconds to wait for outputs on a shared file system
rerun-incomplete: true
show-failed-logs: true
printshellcmds: true

default-resources:
  slurm_partition: debug     # this CI cluster's partition; set yours
  mem_mb: 1000
  runtime: 10

# Per-rule changes, merged over the rules' own resources (docs/cluster.md, "Changing resources"),
# e.g.
# set-resources:
#   cdt:
#     mem_mb: 16000

# ingest decodes compressed slices with 2 processes locally; on the cluster it joins the
# 1-CPU `standard` group below (many levels run side by side there anyway).
set-threads:
  ingest: 1
  personalisation_accuracy: 1   # 2 processes locally; in the 1-CPU `tables` group here

# Job status without slurmdbd: squeue (slurm.conf MinJobAge must be >= 3 x the first
# delay below), first status check 1 s after submission instead of 40 s.
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 1
slurm-no-account: true       # the CI cluster has no accounts; remove on a cluster that needs -A
slurm-keep-successful-logs: true

# Group small steps so a cohort does not cost one sbatch (and a status poll) per step.
# The plugin runs a group's jobs one after another, so a group asks for its largest
# member's CPUs, memory and the sum of their runtimes only if `cores` (above) is 1;
# every rule is therefore 1 thread here (ingest: see set-threads). Per level:
# `standard` (ingest, roi, segment) and `surface` (marching cubes, cdt, decimate,
# landmarks, comparison, picture, FE export, viewer); `subject` (personalisation, FE export,
# viewer of one subject: cohorts of at most cohort.subject_jobs_up_to subjects, or a subject's
# file asked for by target). A batch of cohort.batch_size subjects (personalise_batch) is one
# job already, and in larger cohorts it writes its subjects' files too: 10,000 subjects, with
# every output or `cohort.outputs: [tables]`, are 50 sbatch calls plus the standard models'
# and the tables' (docs/cohorts.md). The cohort tables (Table 1 + segmentation,
# deformation/indices/subjects, the cohort page, personalisation accuracy): one job.
groups:
  ingest: standard
  marching_cubes: surface
  roi: standard
  segment: standard
  cdt: surface
  decimate: surface
  landmarks: surface
  compare_meshes: surface
  render_standard: surface
  fe_standard: surface
  viewer_standard: surface
  personalise: subject
  fe_subject: subject
  viewer_subject: subject
  discs: subject               # spine.discs
  tables: tables
  cohort_tables: tables
  cohort_report: tables
  personalisation_accuracy: tables
group-components:
  tables: 5
