# Snakemake profile for a SLURM cluster (docs/cluster.md):
#   snakemake --profile profiles/slurm [--configfile config/<overlay>.yaml]
# run from the login node in the activated environment (envs/requirements.txt or
# envs/physmotion.yaml, with `pip install -e .`), on a file system the compute nodes share.
# Needs the SLURM executor plugin, pinned in envs/requirements.txt
# (snakemake-executor-plugin-slurm), and SLURM accounting (slurmdbd: sacct, sacctmgr).
# Each job's cores, memory and time come from the rules (threads; resources mem_mb and
# runtime from the measured model in physmotion/workflow/cluster.py); the per-chunk stages are
# grouped into a few jobs per chunk (docs/cluster.md "Jobs").
executor: slurm
jobs: 100                     # SLURM jobs submitted or running at once
max-jobs-per-timespan: 20/1s  # sbatch calls per second, gentle on the controller
latency-wait: 60              # seconds for a job's outputs to show up on the login node's file system
restart-times: 2              # resubmit a failed job twice, with 2x and 3x its runtime and mem_mb
keep-going: true              # the other chunks go on when one chunk's job fails
rerun-incomplete: true        # a job interrupted mid-write is re-run (artifacts are atomic anyway)
printshellcmds: true
show-failed-logs: true
# Job states from squeue, not sacct: sacct reports a scancelled job as "CANCELLED by <uid>",
# which plugin 2.8.0 does not recognise (it would wait for that job forever; docs/cluster.md).
# squeue needs SLURM's MinJobAge (default 300 s) above 3x the first status check interval
# (40 s), else the plugin falls back to sacct by itself. Accounting (slurmdbd) is still used
# to check the account.
slurm-status-command: squeue
local-cores: 1                # the few-second table jobs (localrules) run on the login node
resources:
  group_slots: 1              # one stage at a time inside a group job: one core (Snakefile)
default-resources:
  # PLACEHOLDERS for your site: the SLURM account (sbatch -A) and partition (sbatch -p) of
  # every job. Export PHYSMOTION_SLURM_ACCOUNT / PHYSMOTION_SLURM_PARTITION, or replace each
  # expression by a quoted name, e.g.  slurm_account: "'my_lab'". Empty: the user's default
  # account and the cluster's default partition.
  slurm_account: "__import__('os').environ.get('PHYSMOTION_SLURM_ACCOUNT', '')"
  slurm_partition: "__import__('os').environ.get('PHYSMOTION_SLURM_PARTITION', '')"
  # fallbacks only: every rule sets its own mem_mb and runtime (minutes)
  mem_mb: 1000
  runtime: 30
# Per-rule overrides, e.g. DLow's training on a GPU partition with synthesis.train.device:
# cuda (which requests one GPU per training job). The four rules of group dlow share one job,
# whose partition is one of theirs: give all four the same.
# set-resources:
#   dlow_train: {slurm_partition: "'gpu'"}
#   synthesis_evaluate: {slurm_partition: "'gpu'"}
#   synthesis_onnx: {slurm_partition: "'gpu'"}
#   synthesis_plot: {slurm_partition: "'gpu'"}
