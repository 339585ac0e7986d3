"""The keypoints stage: keypoint layouts, left/right flips, simulated, precomputed, video and
trajectory (TRC) detections."""
