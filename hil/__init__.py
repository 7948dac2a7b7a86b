"""The onboard side of antnav: the 20 Hz loop, Zenoh streaming, MCAP recording and replay."""
