"""Pose detectors run on video frames: the interface they share (``base``), BlazePose through
mediapipe (``blazepose``) or onnxruntime (``onnx``, with ``person_detection`` and ``one_euro``),
the backends by name (``registry``), and the TFLite to ONNX conversion (``tflite_to_onnx``)."""
