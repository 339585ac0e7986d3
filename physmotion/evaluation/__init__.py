"""Evaluation: estimation metrics, physical plausibility, forces against plates, the video
reference."""
