"""The iRobot Create 2 side of antnav: Open Interface codec, serial session, odometry, floor signal."""
