"""Datasets in: motion capture ingest, retargeting, Human3.6M, TRC trajectories, measured force
plates."""
