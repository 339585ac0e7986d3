"""The body: skeleton topology, rotations, forward and inverse kinematics, the learned shape space,
the mass model and the foot contact geometry."""
