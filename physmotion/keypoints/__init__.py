"""The keypoints stage: keypoint layouts (``layouts``, ``layout_names``, ``missing_joints``),
left/right flips, simulated keypoints (``simulated`` with the ``noise`` model), precomputed
detections (``detections_file``, ``precomputed``), video (``video``, ``detectors/``) and TRC
trajectories as 3D detections (``trajectory``)."""
