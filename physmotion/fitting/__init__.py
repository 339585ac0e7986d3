"""The fits: smoothing, splines, losses, the pose prior, the kinematic and the physics fit."""
