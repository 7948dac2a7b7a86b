"""The onboard side of antnav: the 20 Hz loop, MCAP recording and replay."""
