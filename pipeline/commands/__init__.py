"""Command-line entry points of the perception pipeline: `seg2grasp detect`, `seg2grasp bench-perception`."""
