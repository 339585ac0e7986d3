# Overlay: the benchmark's tuning profile (docs/kinfit.md "Tuning on the benchmark's train
# split"): 13 train takes of the benchmark's train subjects (resources/cmu_full/benchmark_tune.tsv:
# 14 chunks, 132 s, 13 action groups; none of them in the simulator's calibration set, the
# default sheet's takes), both detection presets, the benchmark's own priors (every train
# subject). benchmarks/tune_kinfit.py runs the kinematic fit with other settings on its
# smoothed inputs.
#   snakemake --cores 2 --configfile config/benchmark_tune.yaml
# The benchmark's results folder: the same bench_train ingest and priors (built once), its own
# datasets tune_hmr and tune_blazepose beside bench_hmr and bench_blazepose.
results: results/benchmark
chunk_frames: 1000            # at most 20 s per chunk at 50 fps

datasets:
  cmu:
    enabled: false            # the default subset: its subjects are the benchmark's train
  bench_train:                # the train rows: the shape space and the pose prior learn from them
    format: bvh
    root: resources/cmu_full
    sheet: resources/cmu_full/benchmark.tsv
    fit: false
    ground_offset_m: 0.0
    # The source-skeleton option sets of config.yaml's datasets.cmu (an overlay cannot reference
    # config.yaml's YAML anchors); the sheet's `skeleton` column picks one per take.
    skeletons: &skeletons
      daz:
        joint_map: daz
        length_unit_m: 0.01
        up_axis: y
        drop_first_frame: true
      cmu_mb:
        joint_map: cmu_mb
        length_unit_m: 0.056444
        up_axis: y
        drop_first_frame: true
      cmu_max:
        joint_map: cmu_max
        length_unit_m: 0.056444
        up_axis: y
        drop_first_frame: false
  tune_hmr:                   # HMR-class detections
    format: bvh
    root: resources/cmu_full
    sheet: resources/cmu_full/benchmark_tune.tsv
    preset: hmr
    ground_offset_m: 0.0
    skeletons: *skeletons
  tune_blazepose:             # BlazePose-like detections
    format: bvh
    root: resources/cmu_full
    sheet: resources/cmu_full/benchmark_tune.tsv
    preset: blazepose
    ground_offset_m: 0.0
    skeletons: *skeletons

shape_space:
  datasets: [bench_train]
pose_prior:
  datasets: [bench_train]

ablations: []
render:
  enabled: false
export:
  enabled: false
synthesis:
  enabled: false
