"""Localization on a known boundary map with odometry and one binary floor sensor.

Pure numpy/shapely code: no I/O beyond parsing map text, no clocks, and randomness always passed in as a
``numpy.random.Generator`` so that the same inputs and seed give the same estimates bit for bit.
"""
