"""The keypoints stage: keypoint layouts, left/right flips, simulated, precomputed and video
detections."""
