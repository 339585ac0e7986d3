# Overlay for the kinematic fit's robustness tuning (issue 21, item 2; docs/kinfit.md "Robust
# to hard detections"): BlazePose-like detections made harder, to provoke the size/depth failure
#   snakemake --cores 1 --configfile benchmarks/kinfit_hard.yaml <smooth.h5 targets>
#   python benchmarks/kinfit_tuning.py '{}' --results results/hard/cmu --jobs 1
results: results/hard
keypoints:
  preset: blazepose
  noise:
    dir_bias_rad: 0.15
    depth_factor_3d: 3.5
    scale_bias_sigma: 0.05
    bone_ratio_sigma: 0.08
    flip_rate_hz: 0.3
