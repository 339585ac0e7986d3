# The kinematic-fit settings that benchmarks/tune_kinfit.py runs on the benchmark's train split
# (config/benchmark_tune.yaml), each a `kinfit` override of config.yaml (merged key by key).
# The first is always today's defaults; the table in docs/kinfit.md "Tuning on the benchmark"
# is this file's output.
- name: defaults
