# Overlay: real video in. The bundled Pose2Sim demo (resources/video: three calibrated views of
# one person, each fitted as its own monocular sequence) through BlazePose, ik, smooth, kinfit,
# physfit, plots and an overlay MP4 of the fit on the video (docs/video.md).
#   snakemake --cores 2 --configfile config/video.yaml
# Snakemake merges this file into config.yaml key by key; everything not named keeps its default.
results: results/video

datasets:
  cmu:
    fit: false                # only the priors (shape space, pose prior) learn from it
  video:
    format: video
    root: resources/video
    sheet: resources/video/samples.tsv
    calibration: resources/video/pose2sim_demo_singleperson_Calib_scene.toml
    backend: blazepose        # or onnx (keypoints.video.onnx names the models)
    enabled: true
    # the three synchronised views, triangulated: the reference every monocular fit of them is
    # scored against (tables/reference.md)
    reference_views: [cam01, cam02, cam03]

keypoints:
  video:
    repair_flips: true        # find and undo BlazePose's whole-body left/right flips
    blazepose:
      smooth_landmarks: true  # MediaPipe's own temporal filter (video mode)

# The kinematic fit on video (docs/video.md "Fit settings"): the calibrated floor is known and
# the person stands on it, so the ground prior is on, with a wide scale (a lowest foot point 20
# cm up still pulls); BlazePose's 3D is metric and within about 10 cm of the triangulated views,
# so the 3D term weighs 400x its motion-capture default. Without both, the fit leans the body
# towards the camera (the monocular depth ambiguity): pelvis 0.4-0.8 m off on these clips.
kinfit:
  ground_points: lowest       # each frame's lowest foot point (the setting the video figures were measured with)
  ground_sigma_m: 0.2
  weights:
    w_3d: 200.0
    w_ground: 1000.0

ablations: []

synthesis:
  enabled: false              # no motion capture to evaluate synthesis on
