# The kinematic-fit settings that benchmarks/tune_kinfit.py runs on the benchmark's train split
# (config/benchmark_tune.yaml), each a `kinfit` override of config.yaml (merged key by key).
# The first is always today's defaults; the table in docs/kinfit.md "Tuning on the benchmark"
# is this file's output.
- name: defaults
- name: depth_init_best
  kinfit: {depth_init: best}
- name: w_3d_2
  kinfit: {weights: {w_3d: 2.0}}
- name: w_3d_0.1
  kinfit: {weights: {w_3d: 0.1}}
- name: w_gmm_0.01
  kinfit: {weights: {w_gmm: 0.01}}
- name: w_beta_0.05
  kinfit: {weights: {w_beta: 0.05}}
- name: sigma_px_30
  kinfit: {sigma_px: 30.0}
- name: iterations_100
  kinfit: {iterations: 100}
