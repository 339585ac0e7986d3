$schema: "https://json-schema.org/draft/2020-12/schema"
description: physmotion workflow configuration (config.yaml and the overlays in config/)
type: object
additionalProperties: false
required: [results, fps, chunk_frames, min_frames, datasets, ingest, keypoints, ik, smooth, shape_space, pose_prior, kinfit, physfit, evaluate]
properties:
  results: {type: string, description: folder every artifact is written under}
  fps: {type: number, exclusiveMinimum: 0, description: working frame rate}
  chunk_frames: {type: integer, minimum: 1}
  min_frames: {type: integer, minimum: 2}
  torch_threads: {type: integer, minimum: 1, default: 1}
  h36m_root: {type: ["string", "null"], default: null, description: "the Human3.6M folder of datasets of format h36m without a `root` (snakemake --config h36m_root=/path; README 'Reproducing the paper on Human3.6M')"}

  datasets:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[A-Za-z0-9_]+$"}
    additionalProperties:
      type: object
      additionalProperties: false
      required: [format]
      # every format but h36m (which finds its takes under h36m_root) names its root and sheet
      if: {properties: {format: {const: h36m}}}
      else: {required: [root, sheet]}
      properties:
        format: {enum: [bvh, h36m, video, trc], description: "bvh: motion capture (BVH, optionally .bvh.gz); h36m: Human3.6M's 3D positions (docs/datasets.md); video: monocular video files (docs/video.md); trc: OpenSim TRC 3D keypoint trajectories, optionally with force plates (docs/datasets.md 'Format trc', docs/forces.md)"}
        up_axis: {enum: [y, z], default: y, description: "trc: the file's up axis (OpenSim: y)"}
        length_unit_m: {type: number, exclusiveMinimum: 0, description: "trc: metres per file unit (default: from the file's Units field)"}
        layout: {type: string, default: auto, description: "trc: the markers' keypoint layout (physmotion24, halpe26, coco17, ...: physmotion/keypoints/layouts.py; auto: the layout whose names match best)"}
        max_gap_s: {type: number, minimum: 0, default: 0.1, description: "trc: longest marker gap (s) filled by linear interpolation; a longer gap is an error"}
        forces_cop_unit_m: {type: number, exclusiveMinimum: 0, default: 1.0, description: "trc: metres per unit of the force file's centre-of-pressure columns (OpenSim: m)"}
        root: {type: string, description: "folder the sheet's `file` column is relative to (h36m: default h36m_root)"}
        sheet: {type: string, description: "TSV sample sheet: subject, sequence, action, file, split (h36m: generated, not given)"}
        source: {enum: [auto, npz, cdf], default: auto, description: "h36m: VideoPose3D's data_3d_h36m.npz in the root, or the release's <subject>/MyPoseFeatures/D3_Positions/*.cdf (auto: the npz where it exists)"}
        subjects:
          type: array
          items: {type: string, pattern: "^S[0-9]+$"}
          minItems: 1
          default: [S9, S11]
          description: "h36m: the subjects whose takes are fitted"
        actions:
          type: array
          items: {type: string}
          minItems: 1
          description: "h36m: the actions whose takes are fitted (Human3.6M names: Directions, ..., TakingPhoto, WalkDog; default: the paper's ten)"
        exclude:
          type: array
          items: {type: string}
          default: ["S11/Directions"]
          description: "h36m: takes left out, as subject/take (default: S11's Directions, whose video is corrupt)"
        train_subjects:
          type: array
          items: {type: string}
          default: []
          description: "h36m: subjects marked split = train (the others are val)"
        camera: {enum: ["54138969", "55011271", "58860488", "60457274"], default: "54138969", description: "h36m: the monocular view (the simulated detections use its calibration; videos S9/Videos/<take>.<camera>.mp4)"}
        cameras: {type: string, description: "h36m: the camera calibration JSON (default: the bundled resources/h36m/cameras.json)"}
        enabled: {type: boolean, default: true}
        ground_offset_m: {type: number, default: 0.0}
        fit: {type: boolean, default: true, description: "false: only the priors learn from this dataset (no fits, tables or plots of its chunks)"}
        fit_splits:
          type: array
          items: {enum: [train, val, test]}
          uniqueItems: true
          description: "only the chunks of these sheet splits are fitted, scored and tabled (default: every split); the priors still learn from the train rows (config/benchmark.yaml: [val, test])"
        preset: {enum: [hmr, blazepose], description: "backend simulated: this dataset's detection noise preset instead of keypoints.preset, so one run can hold both (docs/keypoints.md)"}
        noise:
          type: object
          description: "backend simulated: overrides of the preset's noise parameters for this dataset, applied over keypoints.noise (names in docs/keypoints.md)"
          additionalProperties: {type: [number, boolean, array]}
        backend: {enum: [simulated, blazepose, onnx, precomputed, trajectory], description: "where the chunk's detections come from. simulated (the default for bvh, h36m, trc): a virtual (h36m: the real) camera and the noise model on the ground truth; video: blazepose or onnx, the pose detector (keypoints.video.<backend> has its options); h36m: the same on the release's videos <subject>/Videos/<take>.<camera>.mp4; precomputed (bvh, h36m, trc, video): a detections file per sequence, sheet column `detections` (h36m: the `detections` pattern; docs/detections.md); trajectory (trc): the TRC's 3D trajectories themselves as world-frame 3D detections, confidence 1"}
        detections: {type: string, description: "h36m with backend precomputed: each take's detections file, a pattern relative to the root with the fields {subject}, {take} (as the release names it), {sequence} (our spelling) and {camera}, e.g. '{subject}/Detections/{take}.{camera}.h5' (docs/detections.md)"}
        calibration: {type: string, description: "video: a Pose2Sim calibration TOML (z-up scene frame); the sheet column `camera` names the table"}
        focal_px: {type: number, exclusiveMinimum: 0, description: "video without calibration: focal length (default: the larger image side)"}
        reference_views:
          type: array
          items: {type: string}
          minItems: 2
          description: "video with calibration: sheet sequences (views of one subject, synchronised) triangulated into the reference the monocular fits are scored against"
        skeleton: {type: string, description: default source-skeleton option set (sheet column `skeleton` overrides)}
        skeletons:
          type: object
          minProperties: 1
          additionalProperties:
            type: object
            additionalProperties: false
            required: [joint_map]
            properties:
              joint_map:
                description: a built-in map name (daz, cmu_mb, cmu_max) or an inline map
                oneOf:
                  - {type: string}
                  - {type: object}
              length_unit_m: {type: number, exclusiveMinimum: 0, default: 0.01}
              up_axis: {enum: [y, z], default: y}
              drop_first_frame: {type: boolean, default: false}

  ingest:
    type: object
    additionalProperties: false
    properties:
      source_lowpass_hz: {type: number, exclusiveMinimum: 0}
      stance_speed_mps: {type: number, exclusiveMinimum: 0}
      level_floor: {type: boolean, description: "BVH sources: turn the sequence so that the plane through the stance feet is level (docs/retargeting.md 'Floor levelling')"}
      level_min_span_m: {type: number, exclusiveMinimum: 0, description: "level_floor: only along directions in which the stance feet spread at least this far (m)"}
      level_max_tilt_deg: {type: number, exclusiveMinimum: 0, description: "level_floor: a steeper floor (a ramp, stairs) is left as it is (degrees)"}
      ball_foot_offset:
        type: object
        additionalProperties: false
        properties:
          forward_m: {type: number}
          down_m: {type: number}

  keypoints:
    type: object
    additionalProperties: false
    required: [backend, seed, camera, preset]
    properties:
      backend: {enum: [simulated]}
      seed: {type: integer, minimum: 0}
      camera:
        type: object
        additionalProperties: false
        properties:
          image_size:
            type: array
            items: {type: integer, minimum: 16}
            minItems: 2
            maxItems: 2
          focal_px: {type: number, exclusiveMinimum: 0}
          distance_m: {type: number, exclusiveMinimum: 0}
          height_m: {type: number}
          azimuth_deg: {type: number}
      preset: {enum: [hmr, blazepose]}
      repair_flips: {type: boolean, default: true, description: "find and undo whole-body left/right label flips (physmotion/keypoints/flips.py) in simulated and precomputed detections, as the video detectors do (keypoints.video.repair_flips); the repaired frames are recorded in keypoints.h5 `flips/repaired`"}
      noise:
        type: object
        description: overrides of the preset's noise parameters (names in docs/keypoints.md)
        additionalProperties: {type: [number, boolean, array]}
      video:
        type: object
        additionalProperties: false
        description: the detectors of video datasets (docs/video.md)
        properties:
          repair_flips: {type: boolean, default: true}
          blazepose:
            type: object
            additionalProperties: false
            properties:
              smooth_landmarks: {type: boolean}
              min_detection_confidence: {type: number, minimum: 0, maximum: 1}
          onnx:
            type: object
            description: OnnxPoseDetector options (docs/pose-models.md)

  ik:
    type: object
    additionalProperties: false
    properties:
      mean_bone_length_m: {type: [number, "null"], exclusiveMinimum: 0}
      min_confidence: {type: number, minimum: 0, maximum: 1}

  smooth:
    type: object
    additionalProperties: false
    properties:
      order: {type: integer, minimum: 1, maximum: 8}
      cutoff_hz: {type: number, exclusiveMinimum: 0}

  shape_space:
    type: object
    additionalProperties: false
    required: [datasets, components]
    properties:
      datasets:
        type: array
        minItems: 1
        items: {type: string, pattern: "^[A-Za-z0-9_]+$"}
        description: fit on the train subjects of these datasets (all disabled -> the enabled ones)
      components: {type: integer, minimum: 1, description: "size + principal directions (capped by the data)"}
      size_prior_std: {type: number, exclusiveMinimum: 0, default: 0.06}
      dedupe_tol_m: {type: number, minimum: 0, default: 0.0001}

  pose_prior:
    type: object
    additionalProperties: false
    required: [datasets, components]
    properties:
      datasets:
        type: array
        minItems: 1
        items: {type: string, pattern: "^[A-Za-z0-9_]+$"}
      components: {type: integer, minimum: 1}
      reg_covar: {type: number, exclusiveMinimum: 0}
      seed: {type: integer, minimum: 0}
      mirror: {type: boolean}
      joints:
        type: [array, "null"]
        items: {type: integer, minimum: 1, maximum: 23}
      every: {type: integer, minimum: 1}
      max_iter: {type: integer, minimum: 1}
      tol: {type: number, exclusiveMinimum: 0}

  kinfit:
    type: object
    additionalProperties: false
    description: kinematic fit (docs/kinfit.md); every key has a default in physmotion.fitting.kinfit.DEFAULT_CONFIG
    properties:
      iterations: {type: integer, minimum: 0, description: "L-BFGS iterations (paper: 250); fewer if a tolerance stops it"}
      history_size: {type: integer, minimum: 1, description: L-BFGS memory}
      lr: {type: number, exclusiveMinimum: 0, description: L-BFGS base step}
      tolerance_grad: {type: number, minimum: 0, description: stop when the gradient's max-norm is at most this}
      tolerance_change: {type: number, minimum: 0, description: stop when the loss change or the step is below this}
      knot_every: {type: integer, minimum: 1, description: frames between spline knots}
      base: {enum: [smooth, spline], description: "offsets from the smoothed motion, or from its least-squares spline"}
      body: {enum: [shape_space, detected], description: "the body the fits may take: the learned shape space (beta), or detected: the input motion's own proportions with a free size (metric 3D detections such as a TRC, whose subject the shape space cannot reproduce)"}
      beta_init: {enum: [detections, zero], description: "initial shape: the 3D detections' bone lengths, or the mean body"}
      beta_init_max_std: {type: number, minimum: 0, description: initial beta clipped to this many prior std}
      beta_prior_center: {enum: [detections, mean], description: "centre of the shape prior: the initial (detected) body, or the mean body"}
      min_confidence: {type: number, minimum: 0, maximum: 1, description: keypoints below this confidence are ignored}
      sigma_px: {type: number, exclusiveMinimum: 0, description: Geman-McClure scale of the 2D loss (px)}
      gmm_approximation: {enum: [exact, max], description: "pose prior: exact mixture, or the best component (SMPLify)"}
      progress: {type: boolean, description: tqdm progress bar on stderr}
      log_every: {type: integer, minimum: 0, description: log the loss every this many iterations (0 = never)}
      ground_sigma_m: {type: number, exclusiveMinimum: 0, description: "ground prior's Geman-McClure scale (m): a lowest foot point higher than this pulls little"}
      ground_points: {enum: [lowest, foot_flat, per_foot, loaded, loaded_flat], description: "ground prior's points: each frame's lowest foot point; or the lower foot's toe and heel (a standing foot flat); or each foot's lowest point; loaded / loaded_flat: only feet the 2D detections show still (loaded), the best-placed one's lowest point / toe and heel (docs/kinfit.md)"}
      ground_gate_speed: {type: number, exclusiveMinimum: 0, description: "ground_points loaded*: a foot is loaded where its ankle and ball-of-foot 2D keypoints move slower than this (person-heights per second)"}
      ground_gate_span_s: {type: number, exclusiveMinimum: 0, description: "ground_points loaded*: the speed is measured over +- this (s)"}
      ground_gate_lower_m: {type: number, minimum: 0, description: "ground_points loaded*: and only a foot within this of the base motion's lower foot (m; 0: off)"}
      depth_init: {type: string, enum: [input, ground, best], description: "the start's depth: the input motion's moved for the detected body (input), or that start scaled about the camera (body size alike, same 2D) so its feet best meet the ground prior (ground; needs w_ground > 0), or a fit from each, keeping the lower final loss (best; twice the time)"}
      depth_init_max_change: {type: number, exclusiveMinimum: 0, description: "depth_init ground: the factor is searched in [1 / (1 + this), 1 + this]"}
      weights:
        type: object
        additionalProperties: false
        description: loss weights (SI units, docs/losses.md; tuned on train chunks, docs/kinfit.md)
        properties:
          w_2d: {type: number, minimum: 0}
          w_3d: {type: number, minimum: 0}
          w_world3d: {type: number, minimum: 0, description: "world-frame 3D term of 3D detections without a camera (backend trajectory; not in the paper)"}
          w_scale: {type: number, minimum: 0}
          w_beta: {type: number, minimum: 0}
          w_gmm: {type: number, minimum: 0}
          w_pacc: {type: number, minimum: 0}
          w_thetaacc: {type: number, minimum: 0}
          w_ground: {type: number, minimum: 0, description: "ground prior: the foot points chosen by ground_points (default: the still feet's toe and heel) on the floor; not in the paper (docs/kinfit.md); 0: off"}

  ablations:
    type: array
    items: {enum: [physfit_no_dynamics]}
    uniqueItems: true
    description: "extra fits per chunk, evaluated beside physfit (physfit_no_dynamics: w_dynamics = 0)"
  physfit:
    type: object
    additionalProperties: false
    description: physics fit (docs/physfit.md); every key has a default in physmotion.fitting.physfit.DEFAULT_CONFIG
    properties:
      init: {enum: [kinfit, smooth], description: "start from the kinematic fit, or from the smoothed motion (ablation)"}
      iterations: {type: integer, minimum: 0, description: "L-BFGS iterations (paper: 500)"}
      history_size: {type: integer, minimum: 1}
      lr: {type: number, exclusiveMinimum: 0}
      tolerance_grad: {type: number, minimum: 0}
      tolerance_change: {type: number, minimum: 0}
      force_knot_every: {type: integer, minimum: 1, description: frames between the contact forces' spline knots}
      force_param_scale: {type: number, exclusiveMinimum: 0, description: the force spline's parameters are scaled by this (L-BFGS conditioning)}
      force_warmup_iterations: {type: integer, minimum: 0, description: L-BFGS iterations on the forces alone before the joint fit}
      k1: {type: number, exclusiveMinimum: 0, description: contact variable stiffness (eq. 5)}
      k2: {type: number, description: contact variable offset (eq. 5)}
      mu: {type: number, minimum: 0, description: friction coefficient}
      k_margin_m: {type: number, minimum: 0, description: penetration margin (m)}
      force_init_height_m: {type: number, minimum: 0}
      force_init_band_m: {type: number, minimum: 0}
      force_init_floor: {type: number, exclusiveMinimum: 0}
      fd_scheme: {enum: [paper, central]}
      progress: {type: boolean}
      log_every: {type: integer, minimum: 0}
      weights:
        type: object
        additionalProperties: false
        description: physics loss weights (SI units, per kg; docs/physfit.md)
        properties:
          w_dynamics: {type: number, minimum: 0}
          w_e: {type: number, minimum: 0}
          w_edot: {type: number, minimum: 0}
          w_pen: {type: number, minimum: 0}
          w_mu: {type: number, minimum: 0}
          w_cap: {type: number, minimum: 0}
      kinematic_weights:
        type: object
        additionalProperties: false
        description: overrides of kinfit.weights for the physics fit
        properties:
          w_2d: {type: number, minimum: 0}
          w_3d: {type: number, minimum: 0}
          w_world3d: {type: number, minimum: 0, description: "world-frame 3D term of 3D detections without a camera (backend trajectory; not in the paper)"}
          w_scale: {type: number, minimum: 0}
          w_beta: {type: number, minimum: 0}
          w_gmm: {type: number, minimum: 0}
          w_pacc: {type: number, minimum: 0}
          w_thetaacc: {type: number, minimum: 0}
          w_ground: {type: number, minimum: 0, description: "ground prior: the foot points chosen by ground_points (default: the still feet's toe and heel) on the floor; not in the paper (docs/kinfit.md); 0: off"}

  grf:
    type: object
    additionalProperties: false
    description: "estimated vs measured ground reaction forces (chunks whose sheet row names a `forces` file; docs/forces.md)"
    properties:
      stance_force_N: {type: number, minimum: 0, default: 20.0, description: "a measured foot is in stance above this vertical force (N)"}
      contact_height_m: {type: number, exclusiveMinimum: 0, default: 0.1, description: "kinematic contact: the foot's lowest contact point under this height (m) ..."}
      contact_speed_mps: {type: number, exclusiveMinimum: 0, default: 1.0, description: "... and slower than this (m/s); for the scored frames (ground truth) and the kinematic baselines"}
      com_lowpass_hz: {type: number, minimum: 0, default: 6.0, description: "low-pass of the centre of mass before its second differences (0: none)"}

  evaluate:
    type: object
    additionalProperties: false
    properties:
      contact_height_m: {type: number, exclusiveMinimum: 0, description: "GT contact label: a contact point's GT height above the ground is under this (m)"}
      contact_speed_mps: {type: number, exclusiveMinimum: 0, description: "GT contact label: and its GT speed is under this (m/s)"}
      best_forces_max_height_m: {type: number, minimum: 0, default: 0.1, description: "stages without forces: contact points at most this high above the ground may push in the best non-negative forces of the root residual (m)"}
      friction_mu: {type: number, exclusiveMinimum: 0, default: 1.0, description: friction coefficient of the best forces' friction pyramid and of the friction-cone check}
      allow_missing_stages: {type: boolean, default: false, description: "false: a chunk lacking a stage's metrics row stops the per-dataset tables with a message naming it; true: the tables list it as missing (means over the chunks that have it)"}
      extra_fps:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        default: [25]
        description: "frame rates every chunk is also evaluated at, besides the working fps (rows and tables per rate): each must be fps / k for an integer k (every k-th frame of estimate and ground truth, frames 0, k, 2k, ...; checked at startup); [] for the working fps only"

  render:
    type: object
    additionalProperties: false
    description: per-chunk MP4 renders (physmotion.report.render, docs/report.md "Renders")
    properties:
      enabled: {type: boolean, default: true, description: "render every chunk as part of `rule all`"}
      fps: {type: number, exclusiveMinimum: 0, default: 25, description: "video frame rate (fps); every round(artifact fps / fps)-th frame is drawn"}
      width_px: {type: integer, minimum: 64, multipleOf: 2, default: 1280, description: "frame width (px, even for H.264 yuv420p)"}
      height_px: {type: integer, minimum: 64, multipleOf: 2, default: 480, description: "frame height (px, even for H.264 yuv420p)"}
      dpi: {type: number, exclusiveMinimum: 0, default: 100, description: "pixels per inch of the figure: sets the text size (fonts in points)"}
      max_seconds: {type: number, default: 20, description: "only the first this many seconds of a chunk are rendered (s); 0 or less: all"}
      crf: {type: integer, minimum: 0, maximum: 51, default: 23, description: "x264 constant rate factor (lower: better quality, bigger file)"}
      force_arrows: {type: string, enum: [feet, points], default: feet, description: "feet: one arrow per foot (sum of its 4 forces at its centre of pressure); points: one per contact point"}
      force_scale_m: {type: number, exclusiveMinimum: 0, default: 0.5, description: "arrow length of a contact force of one body weight m g (m)"}
      view_width_m: {type: number, exclusiveMinimum: 0, default: 2.6, description: "width and height of the world window of the front and side views (m)"}
      elevation_deg: {type: number, minimum: 0, maximum: 89, default: 15, description: "the front and side views look down by this angle (deg) so the ground grid shows"}
      min_confidence: {type: number, minimum: 0, maximum: 1, default: 0.3, description: "2D detections below this confidence are drawn as crosses"}

  export:
    type: object
    additionalProperties: false
    description: per-chunk BVH and contact CSV of the physics fit (physmotion.report.export, docs/report.md "Export")
    properties:
      enabled: {type: boolean, default: true, description: "export every chunk as part of `rule all`"}
      rotation_order: {type: string, enum: [ZXY, ZYX, XYZ, XZY, YXZ, YZX], default: ZXY, description: "BVH rotation channel order (ZXY: Zrotation Xrotation Yrotation, R = Rz Rx Ry)"}
      length_unit: {type: string, enum: [m, cm], default: m, description: "BVH length unit: m opens at true size with Blender's default import (scale 1.0); cm needs scale 0.01 there"}

  synthesis:
    type: object
    additionalProperties: false
    description: motion synthesis with DLow (paper 3.4 and 4.3, Table 5; physmotion.synthesis, docs/synthesis.md "Workflow")
    properties:
      enabled: {type: boolean, default: true, description: "run the synthesis rules as part of `rule all`"}
      datasets:
        type: array
        items: {type: string}
        minItems: 1
        default: [cmu]
        description: "datasets whose chunks give the windows (train chunks from each source, val chunks from the ground truth; split by the sheet's `synth_split`, else `split`); motion-capture datasets only. If all are disabled: every enabled dataset, with a warning"
      sources:
        type: array
        items: {type: string, pattern: "^[A-Za-z0-9_]+$"}
        minItems: 1
        uniqueItems: true
        default: [gt, kinfit, physfit]
        description: "training sources, one DLow each: gt (ingest.h5, the oracle) or a motion stage (ik, smooth, kinfit, physfit, an ablation); checked at start-up"
      history: {type: integer, minimum: 1, default: 25, description: "history frames of a window (25 = 0.5 s at 50 fps, DLow protocol); the dataset, the training and the evaluation all use it"}
      future: {type: integer, minimum: 1, default: 100, description: "future frames of a window (100 = 2 s at 50 fps)"}
      train_stride: {type: integer, minimum: 1, default: 5, description: "frames between the starts of consecutive train windows"}
      val_stride: {type: integer, minimum: 1, default: 25, description: "frames between the starts of consecutive val windows"}
      seeds:
        type: array
        items: {type: integer, minimum: 0}
        minItems: 1
        uniqueItems: true
        default: [0]
        description: "one cVAE + DLow training per seed (weights, data order, noise); the table gives mean ± sample std over the seeds"
      samples: {type: integer, minimum: 2, default: 10, description: "sampled futures per history: DLow's nk (its number of latent maps) and K of the metrics"}
      threshold: {type: number, exclusiveMinimum: 0, default: 0.5, description: "multimodal ground truth: the futures of the val windows whose last history pose lies closer than this to the window's (m)"}
      plot_windows: {type: integer, minimum: 1, default: 3, description: "val windows drawn in each sampled-futures plot"}
      train:
        type: object
        default: {schedule: default, device: cpu}
        description: "training settings: a schedule plus overrides of any key of physmotion.synthesis.settings.TrainConfig (docs/synthesis.md \"Settings\"; unknown keys and bad values stop the run at start-up, naming synthesis.train.<key>); history, future and nk come from synthesis.history, future, samples"
        properties:
          schedule: {enum: [default, paper], default: default, description: "default: a short schedule of DLow's models (minutes per model on one CPU thread); paper: DLow's published Human3.6M schedule (500 + 500 epochs of 5000 windows; for a GPU)"}
          device: {enum: [cpu, cuda, auto], default: auto, description: "where to train: cpu, cuda, or auto (CUDA where available)"}
