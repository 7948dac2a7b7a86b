"""A simulated iRobot Create 2: world physics, sensor model and an Open Interface server."""
