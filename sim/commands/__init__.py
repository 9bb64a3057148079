"""Command-line entry points of the simulated cell and of what needs it besides the devices:
`seg2grasp sim-frame`, `bench`, `dataset`, and `capture` and `calibrate` (a real camera and arm, or the
simulated cell's)."""
