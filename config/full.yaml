# Overlay: the full bundled motion library (resources/cmu_full: 142 CMU takes of 45 subjects,
# about 30 min of motion in 13 action groups; docs/datasets.md "The full profile").
#   snakemake --cores 2 --configfile config/full.yaml
# Runs the motion stages and the fits on every take, for training DLow (docs/synthesis.md);
# 1.3-3.5 h on 2 CPU cores (idle to busy machine). Snakemake merges this file into config.yaml
# key by key (nested mappings too), so everything not named here keeps its default.

# Own results folder: the fitted priors live in {results}/priors/, shared by the datasets of
# one run; writing here keeps the default run's priors (and so its fits) untouched.
results: results/full

datasets:
  cmu:
    enabled: false            # the default subset (its takes are all in cmu_full too)
  cmu_full:
    format: bvh
    root: resources/cmu_full
    sheet: resources/cmu_full/samples.tsv
    enabled: true
    ground_offset_m: 0.0
    # The same source-skeleton option sets as datasets.cmu in config.yaml (an overlay cannot
    # reference config.yaml's YAML anchors, so they are repeated); the sheet's `skeleton`
    # column picks one per take.
    skeletons:
      daz:            # CMU motions retargeted onto one Daz-style avatar (centimetres, no toes)
        joint_map: daz
        length_unit_m: 0.01
        up_axis: y
        drop_first_frame: true
      cmu_mb:         # original CMU subject skeletons, MotionBuilder-friendly names
        joint_map: cmu_mb
        length_unit_m: 0.056444
        up_axis: y
        drop_first_frame: true
      cmu_max:        # original CMU subject skeletons, 3dsMax-friendly names
        joint_map: cmu_max
        length_unit_m: 0.056444
        up_axis: y
        drop_first_frame: false

shape_space:
  datasets: [cmu_full]        # train subjects of the full library (the Daz avatar counts once)

pose_prior:
  datasets: [cmu_full]

# Only the fits: no ablation fit, no per-chunk MP4 renders or BVH/CSV exports (plots, metrics
# and the per-dataset tables still run; they are cheap).
ablations: []

render:
  enabled: false

export:
  enabled: false

# Motion synthesis (DLow, issue 7): trained on every train window of cmu_full, evaluated on the
# ground truth of the val chunks (the sheet's `synth_split`); windows never cross a chunk
# boundary. Three seeds per source for the mean ± std; the `default` training schedule
# (add config/paper.yaml for DLow's full schedule on a GPU).
synthesis:
  datasets: [cmu_full]
  seeds: [0, 1, 2]
