"""Rigid-body dynamics of the body: Recursive Newton-Euler inverse dynamics, spatial algebra, the
fused C kernel, finite differences."""
