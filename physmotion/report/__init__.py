"""Reports: plots, renders, exports for animation tools and OpenSim."""
