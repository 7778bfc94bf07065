"""Everything that touches dataset files.

LeRobot v3.0 (writer, reader, stats, video), HDF5 in robomimic's layout, the digit generator
and the dataset tools (info, validate, stats, plot).
"""
