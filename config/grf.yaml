# Overlay: 3D keypoint trajectories and force plates in. The bundled walking trial
# (resources/grf: OpenSim TRC of our 24 joints from a marker set, and the plates' ground
# reactions as an OpenSim .mot; AddBiomechanics tutorial data) through ik, smooth, kinfit,
# physfit, and the estimated contact forces against the measured ones (tables/grf.md, each
# chunk's plots/grf.png; docs/forces.md).
#   snakemake --cores 2 --configfile config/grf.yaml
# Snakemake merges this file into config.yaml key by key; everything not named keeps its default.
results: results/grf

datasets:
  cmu:
    fit: false                # only the priors (shape space, pose prior) learn from it
  grf:                        # the trial as ground truth, detections simulated (virtual camera, HMR-class noise)
    format: trc
    root: resources/grf
    sheet: resources/grf/samples.tsv
    up_axis: y                # OpenSim's lab frame
    layout: physmotion24      # marker names = our joint names (auto would find it too)
  grf_trajectory:             # the same trial, its TRC points fed to the fits as 3D detections
    format: trc
    root: resources/grf
    sheet: resources/grf/samples.tsv
    up_axis: y
    layout: physmotion24
    backend: trajectory

synthesis:
  enabled: false              # one short trial: nothing to train on

# The subject's body: the TRC's joint centres are metric, and the shape space learned from the
# bundled CMU skeletons cannot reproduce this subject's proportions (with it the kinematic fit's
# shanks came out 7 cm long and its MPJPE 41 mm against the IK's 4 mm on the trajectory
# backend); so the fits keep the input motion's proportions and fit only the size.
kinfit:
  body: detected
