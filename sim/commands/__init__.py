"""Command-line entry points of the simulated cell: `seg2grasp sim-frame` and `seg2grasp bench`."""
