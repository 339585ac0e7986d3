# Overlay: the benchmark (docs/keypoints.md "The benchmark"): held-out subjects of the bundled
# library, both detection presets, scored on `val` (settings are confirmed on it) and `test`
# (reported once; nothing is ever chosen on it).
#   snakemake --cores 2 --configfile config/benchmark.yaml
# resources/cmu_full/benchmark.tsv fixes the split: val 9 subjects, 18 takes, 21 chunks (223 s,
# 12 action groups); test 9 subjects, 18 takes, 22 chunks (237 s, 13 action groups); none of
# them in the default sheet (s02 s07 s09 s13 s16 s18 s39 s113 s131) nor in train (27 subjects,
# 73 takes, which the priors learn from). Each chunk at most 20 s. Renders, exports, synthesis
# and the ablation are off. Snakemake merges this file into config.yaml key by key.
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
  bench_hmr:                  # HMR-class detections (the paper's input, Table 3)
    format: bvh
    root: resources/cmu_full
    sheet: resources/cmu_full/benchmark.tsv
    fit_splits: [val, test]
    preset: hmr
    ground_offset_m: 0.0
    skeletons: *skeletons
  bench_blazepose:            # BlazePose-like detections (measured on real video)
    format: bvh
    root: resources/cmu_full
    sheet: resources/cmu_full/benchmark.tsv
    fit_splits: [val, test]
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
