# Overlay: detections with the noise measured for MediaPipe BlazePose (full model) on real
# video (resources/noise/blazepose_noise_model.json) instead of the HMR-class default.
#   snakemake --cores 2 --configfile config/blazepose.yaml
# Writes to its own results folder so both runs can be compared.
results: results/blazepose
keypoints:
  preset: blazepose
