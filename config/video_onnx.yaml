# Overlay on config/video.yaml: the same video demo through the `onnx` keypoints backend (our
# ONNX conversion of BlazePose on onnxruntime, docs/pose-models.md) instead of mediapipe.
#   snakemake --cores 2 --configfile config/video.yaml config/video_onnx.yaml
results: results/video_onnx
datasets:
  video:
    backend: onnx             # models: keypoints.video.onnx.landmark_model/detector_model, or
                              # (unset) BlazePose converted by rule blazepose_onnx
