# Overlay: DLow's published training schedule (its Human3.6M config, 500 + 500 epochs of 5000
# windows per model; docs/synthesis.md "Settings") for the synthesis models, on a GPU where
# one is available. Hours per model on a CPU: meant for a GPU machine.
#   snakemake --cores 1 --configfile config/paper.yaml                     # the default data
#   snakemake --cores 2 --configfile config/full.yaml config/paper.yaml   # the full library
# Only synthesis.train changes: the fits and the window datasets are those of the run it
# overlays (its results folder), so only dlow_train and what follows it re-run.

synthesis:
  train:
    schedule: paper
    device: auto              # CUDA where available, else the CPU
