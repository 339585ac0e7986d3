# Conda environment for cluster users (snakemake --sdm conda, or conda env create -f).
# The same pins as envs/requirements.txt (tests/test_envs.py keeps them in step); the packages
# come from PyPI through conda's pip so that both installs are identical.
# For a CUDA build of torch 2.13.0 on a GPU node, see README.md ("Other machines").
name: physmotion
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
  - pip:
      - torch==2.13.0
      - snakemake[reports]==9.27.1
      - snakemake-executor-plugin-slurm==2.8.0
      - snakemake-executor-plugin-slurm-jobstep==0.6.1
      - numpy==2.4.6
      - scipy==1.17.1
      - pandas==3.1.2
      - h5py==3.16.0
      - matplotlib==3.11.2
      - imageio-ffmpeg==0.8.2
      - opencv-contrib-python==5.1.0.95
      - mediapipe==0.10.14
      - protobuf==4.25.9
      - onnx==1.22.0
      - onnxruntime==1.32.0
      - cdflib==1.3.16
      - tqdm==4.70.1
      - pyyaml==6.0.3
      - jsonschema==4.26.0
      - pytest==9.2.0
      - ruff==0.17.5
      - import-linter==2.18
      - pin==4.1.0
