"""The fits: smoothing, splines, losses, the pose prior, the kinematic and the physics fit.

The two fits are thin stages (``kinfit``, ``physfit``; independent of each other) on a shared
core: ``inputs`` (detections, start motion, checks), ``motion_model`` (spline offsets, ``beta``,
``s``), ``starting_point`` (the initial body; what the kinematic fit chose, for the physics
fit), ``kinematic_loss`` and ``kinematic_settings`` (``L_kin`` and the ``kinfit`` config
section), ``ground_prior`` and ``lbfgs`` (the optimiser loop). The physics fit adds
``physics_model`` (contact forces, ``L_physics``) and ``physics_losses`` (its terms).
"""
