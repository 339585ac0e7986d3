"""Pose detectors run on video frames: BlazePose through mediapipe or onnxruntime, and the TFLite
to ONNX conversion."""
