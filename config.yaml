# Default run: the bundled real motion capture (resources/cmu), a few minutes on 2 CPU cores.
# Every key is checked against workflow/schemas/config.schema.yaml at start-up.
# Overlays for other runs live in config/ (snakemake --configfile config/<name>.yaml).

results: results          # where every artifact lands: results/{dataset}/{subject}/{sequence}/{chunk}/
fps: 50                   # working frame rate (mocap is resampled to it)
chunk_frames: 2000        # sequences are cut into the fewest equal chunks of at most this many frames
min_frames: 50            # shorter sequences are an error
torch_threads: 1          # torch threads per job (jobs run in parallel; 2 cores -> 2 jobs x 1)

datasets:
  cmu:
    format: bvh
    root: resources/cmu
    sheet: resources/cmu/samples.tsv
    enabled: true
    ground_offset_m: 0.0
    # Source-skeleton option sets; the sheet's `skeleton` column picks one per sequence.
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

ingest:
  source_lowpass_hz: 12.0     # anti-alias low-pass before downsampling (only when the source rate is higher)
  stance_speed_mps: 0.2       # ground placement: a foot is in stance below this speed ...
  level_floor: true           # BVH: turn each sequence so that the plane under its stance feet is level ...
  level_min_span_m: 1.0       #   ... along directions in which the feet spread at least this far ...
  level_max_tilt_deg: 5.0     #   ... unless steeper (a ramp, stairs): then left as it is
  ball_foot_offset:           # toeless sources: ball of the foot placed along the foot's forward axis
    forward_m: 0.13
    down_m: 0.05

keypoints:
  backend: simulated
  seed: 0
  camera:
    image_size: [1000, 1000]  # width, height (px)
    focal_px: 1150.0
    distance_m: 4.5           # horizontal distance from the subject's mean position
    height_m: 1.5
    azimuth_deg: 0.0          # 0 = in front of the subject's mean heading
  preset: hmr                 # hmr (HMR-class, paper Table 3) | blazepose (measured, shared/data/video)
  noise: {}                   # overrides of the preset's parameters (see docs/keypoints.md)
  repair_flips: true          # find and undo whole-body left/right flips (simulated and precomputed detections; video: keypoints.video.repair_flips)

ik:
  mean_bone_length_m: null    # the person's scale; null = the template body's mean bone length
  min_confidence: 0.3         # keypoints below this are ignored by the scale and root fits

smooth:
  order: 4
  cutoff_hz: 6.0

shape_space:                  # linear shape space of bone lengths (docs/body-model.md), results/priors/shape_space.h5
  datasets: [cmu]             # fitted on the train subjects of these datasets (the shared Daz avatar counts once)
  components: 4               # size + principal directions; capped at 1 + (distinct skeletons - 1)
  size_prior_std: 0.06        # floor of the size coefficient's prior std (log scale; ~6 % of stature)
  dedupe_tol_m: 0.0001        # skeletons whose bone lengths agree this closely are one skeleton

pose_prior:                   # GMM over joint rotations (docs/splines-and-prior.md), results/priors/pose_prior.h5
  datasets: [cmu]             # fitted on the train subjects' ground truth of these datasets
  components: 8
  reg_covar: 0.05             # covariance floor (rad^2), chosen by leave-one-subject-out CV on train
  seed: 0
  mirror: true                # add left/right mirrored poses
  every: 1                    # frame subsampling

kinfit:                       # kinematic fit (docs/kinfit.md): spline offsets, shape, scale by L-BFGS (float64)
  iterations: 250             # L-BFGS iterations (paper 250); the tolerances may stop it earlier
  history_size: 100
  lr: 1.0
  tolerance_grad: 1.0e-7      # torch's defaults
  tolerance_change: 1.0e-9
  knot_every: 8               # frames between spline knots
  base: spline                # offsets from the least-squares spline of the smoothed motion (spline | smooth)
  body: shape_space           # the learned shape space, or detected: the input motion's proportions, free size (metric 3D, e.g. a TRC)
  beta_init: detections       # initial shape from the 3D detections' bone lengths (detections | zero)
  beta_init_max_std: 3.0
  beta_prior_center: detections   # shape prior centred on that body (detections | mean)
  min_confidence: 0.3         # keypoints below this confidence are ignored
  sigma_px: 100.0             # Geman-McClure scale of the 2D term
  ground_sigma_m: 0.05        # ground prior: a foot point higher than this pulls little
  ground_points: loaded_flat  # ground prior on the still (loaded) foot's toe and heel (loaded_flat | loaded | lowest | foot_flat | per_foot)
  ground_gate_speed: 0.3      # loaded*: a foot is loaded where its 2D ankle/ball move slower than this (person-heights/s) ...
  ground_gate_span_s: 0.06    #   ... measured over +-this
  ground_gate_lower_m: 0.05   #   ... and it is within this of the base motion's lower foot (0: off)
  depth_init: input           # the start's depth: the input's, moved for the detected body (input) | scaled about the camera so the feet meet the ground prior (ground) | a fit from each, the lower loss kept (best); docs/kinfit.md "Robustness to harder detections"
  depth_init_max_change: 0.25 #   ground: the factor searched in [1 / 1.25, 1.25]
  gmm_approximation: exact
  progress: true              # tqdm bar with the loss on stderr
  log_every: 50
  weights:                    # SI units (docs/losses.md); Table 6 values except where tuned on train (docs/kinfit.md)
    w_2d: 1.0e-3
    w_3d: 0.5
    w_world3d: 100.0          # world-frame 3D term of camera-less 3D detections (backend trajectory), not in the paper
    w_scale: 1.0e-3
    w_beta: 0.5               # Table 6: 5e-3; here the prior is centred on the detected body
    w_gmm: 2.5e-3
    w_pacc: 1.0e-3            # Table 6: 0.15 (with SI accelerations it dominates and shrinks the body)
    w_thetaacc: 1.0e-4
    w_ground: 1000.0          # ground prior, not in the paper (docs/kinfit.md "Ground prior gated by the detections"; 0: off)

ablations: [physfit_no_dynamics]   # extra fits reported beside physfit: physfit_no_dynamics = physfit with w_dynamics 0

physfit:                      # physics fit (docs/physfit.md): + inverse dynamics, soft contacts, contact forces
  init: kinfit                # start from the kinematic fit (kinfit) | the smoothed motion (smooth: ablation)
  iterations: 500             # L-BFGS iterations (paper 500), a fresh L-BFGS memory
  history_size: 100
  lr: 1.0
  tolerance_grad: 1.0e-7
  tolerance_change: 1.0e-9
  force_knot_every: 8         # frames between the contact forces' spline knots
  force_param_scale: 30.0     # forces = softplus/linear of (this x spline): balances L-BFGS (docs/physfit.md)
  force_warmup_iterations: 100  # L-BFGS iterations on the forces alone (motion held) before the joint fit
  k1: 10.0                    # contact variable c = (tanh(k1 |f~| - k2) + 1) / 2 (eq. 5)
  k2: 3.0
  mu: 1.0                     # friction coefficient
  k_margin_m: 0.0             # penetration margin (eq. 6)
  force_init_height_m: 0.25   # initial forces: body weight on the points below this ...
  force_init_band_m: 0.05     # ... weighted by exp(-(z - lowest z) / this) ...
  force_init_floor: 0.05      # ... plus this (scaled: f~ = 1 is m g / 8) on every point
  fd_scheme: paper            # finite differences: paper (semi-implicit Euler) | central
  progress: true
  log_every: 50
  weights:                    # SI units, per kg, means over frames; tuned on train (docs/physfit.md)
    w_dynamics: 0.5           # Table 6: 50
    w_e: 200.0
    w_edot: 1.0               # Table 6: 50
    w_pen: 1000.0             # Table 6: 100
    w_mu: 1.0
    w_cap: 0.1                # not in Table 6
  kinematic_weights:          # overrides of kinfit.weights for this stage
    w_ground: 0.0             # the contact and penetration terms hold the feet to the floor instead

grf:                          # estimated vs measured ground reaction forces, where a sheet row names a `forces` file (docs/forces.md)
  stance_force_N: 20.0        # a measured foot is in stance above this
  contact_height_m: 0.1       # kinematic contact (scored frames on the ground truth; the baselines):
  contact_speed_mps: 1.0      #   lowest contact point under 10 cm and slower than 1 m/s
  com_lowpass_hz: 6.0         # centre of mass low-passed before its second differences

evaluate:                     # metrics (docs/metrics.md)
  contact_height_m: 0.03      # GT contact label: contact point under 3 cm above the ground ...
  contact_speed_mps: 0.2      # ... and slower than 0.2 m/s (foot skate, swing load, CoP)
  best_forces_max_height_m: 0.1  # stages without forces: only points this low may push (residual with the best forces)
  friction_mu: 1.0            # friction coefficient of the best forces' pyramid and of the friction check (SPEC mu)
  allow_missing_stages: false # a chunk without a stage's row stops the tables (naming it); true: listed as missing
  extra_fps: [25]             # also score every chunk at these rates (fps / k: every k-th frame, frames 0, k, 2k, ...); 25: the paper's PhysCap comparison

render:                       # an H.264 MP4 per chunk (docs/report.md "Renders"), in the report
  enabled: true
  fps: 25                     # video frame rate: every round(50 / fps)-th frame of the artifacts
  width_px: 1280              # frame size (even, for H.264 yuv420p)
  height_px: 480
  dpi: 100                    # text size: fonts are in points at this many px per inch
  max_seconds: 20             # longer chunks: only their first 20 s (0: all)
  crf: 23                     # x264 quality (lower: better and bigger)
  force_arrows: feet          # feet: one arrow per foot at its centre of pressure | points: one per contact point
  force_scale_m: 0.5          # arrow length of a force of one body weight m g
  view_width_m: 2.6           # world window of the front and side views
  elevation_deg: 15.0         # the views look down this much, so the ground grid shows
  min_confidence: 0.3         # 2D detections below this confidence drawn as crosses

export:                       # per chunk: export/physfit.bvh and export/contacts.csv (docs/report.md "Export")
  enabled: true
  rotation_order: ZXY         # BVH channels Zrotation Xrotation Yrotation (R = Rz Rx Ry)
  length_unit: m              # m: opens at true size in Blender's default BVH import (Y up, scale 1) | cm

synthesis:                    # motion synthesis with DLow (docs/synthesis.md "Workflow"), results/synthesis/
  enabled: true               # false: no synthesis job in `rule all`
  datasets: [cmu]             # windows from these datasets' chunks (motion capture: val is always its ground truth)
  sources: [gt, kinfit, physfit]  # one DLow per training source: gt (ingest.h5) or a motion stage's artifact
  history: 25                 # window: history frames (0.5 s at 50 fps, DLow protocol) ...
  future: 100                 # ... and future frames (2 s)
  train_stride: 5             # frames between train window starts
  val_stride: 25              # frames between val window starts
  seeds: [0]                  # one training per seed; the table gives mean ± std over them
  samples: 10                 # futures per history (DLow's nk; K of the metrics)
  threshold: 0.5              # multimodal ground truth: last history poses closer than this (m)
  plot_windows: 3             # val windows in each sampled-futures plot
  train:                      # schedule (default: minutes on a CPU | paper: DLow's 500 + 500 epochs) + any TrainConfig key
    schedule: default
    device: cpu               # cpu | cuda | auto (CUDA where available)
