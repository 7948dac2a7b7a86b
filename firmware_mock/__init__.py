"""A simulated iRobot Create 2: world physics, sensor model and an Open Interface server.

- :mod:`antnav.firmware_mock.world`: the true pose (paper's velocity motion model) and the wheel encoders.
- :mod:`antnav.firmware_mock.sensors`: cliff signal strengths from the field under each sensor; CAN line sensor.
- :mod:`antnav.firmware_mock.oi_robot`: the OI state machine (sans-I/O: ``feed`` bytes, ``tick`` slots), its
  sleep and BRC pin; :mod:`~antnav.firmware_mock.power` the battery and charger; :mod:`~antnav.firmware_mock.dock`
  the home base and Seek Dock.
- :mod:`antnav.firmware_mock.faults`: ``drop=P,flip=P,garbage=P,stall=D@T,disconnect@T,mode_drop@T,wheel_drop@T``.
- :mod:`antnav.firmware_mock.session`: OI + faults stepped slot by slot with robot time (for tests).
- :mod:`antnav.firmware_mock.server`: ``serve_mock(boundary, transport="pty"|"tcp"|"rfc2217", speed=N)`` -> MockHandle.
- :mod:`antnav.firmware_mock.sim_robot`: the in-process Robot backend the bench uses (no serial protocol).
"""
