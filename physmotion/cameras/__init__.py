"""Cameras: the pinhole camera and projection, calibration files, Human3.6M's cameras,
triangulation, a camera estimated from the floor."""
