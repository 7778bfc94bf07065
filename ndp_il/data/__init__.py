"""Everything that touches dataset files: LeRobot v3.0 datasets (and later HDF5)."""
