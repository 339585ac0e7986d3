"""Cameras: the one camera type with its lens model and projection (``camera``, ``lens``), the
calibration files that build it (``calibration``: Pose2Sim TOML; ``h36m``: Human3.6M's),
triangulation, and a camera estimated from the floor (``ground_plane``)."""
