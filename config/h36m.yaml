# Overlay: the paper's Human3.6M protocol (section 4.1), for users who hold the licence
# (README "Reproducing the paper on Human3.6M"; docs/datasets.md "Human3.6M").
#   snakemake --cores 2 --configfile config/h36m.yaml --config h36m_root=/path/to/h36m
# h36m_root holds VideoPose3D's data_3d_h36m.npz, or the release's
# S9/MyPoseFeatures/D3_Positions/*.cdf and S11/... ; the sample sheet is generated from the
# takes found there at start-up. Snakemake merges this file into config.yaml key by key.
results: results/h36m
h36m_root: null               # given on the command line: --config h36m_root=/path/to/h36m
chunk_frames: 2000            # at most 40 s per chunk (paper 4.2)

datasets:
  cmu:
    fit: false                # the shape space and the pose prior come from the bundled CMU train subjects (SPEC)
  h36m:
    format: h36m
    source: auto              # npz (data_3d_h36m.npz) where it exists, else the CDF files
    subjects: [S9, S11]       # the paper's test subjects
    actions: [Directions, Discussion, Greeting, Posing, Purchases, TakingPhoto, Waiting, Walking, WalkDog, WalkTogether]
    exclude: [S11/Directions] # corrupt video (VideoPose3D's archive leaves it out too)
    camera: "54138969"        # the first camera: the monocular view (its calibration, resources/h36m/cameras.json)
    ground_offset_m: 0.0

shape_space:
  datasets: [cmu]
pose_prior:
  datasets: [cmu]

keypoints:
  backend: simulated          # detections simulated from the ground truth through the real camera
  preset: hmr                 # HMR-class noise, the paper's Table 3 input

evaluate:
  extra_fps: [25]             # the paper compares at 25 fps (every 2nd frame) as well as 50

# Synthesis (paper 4.3, Table 5): windows from the Human3.6M takes; take "<Action> 1" (the
# lowest-numbered take of each action and subject) is val, the other train (sheet synth_split).
synthesis:
  datasets: [h36m]
  sources: [gt, kinfit, physfit]
