"""A simulated iRobot Create 2: world physics, sensor model and an Open Interface server.

- :mod:`antnav.firmware_mock.profiles`: the world profiles ``paper`` and ``create2`` and every setting's name.
- :mod:`antnav.firmware_mock.world`: the world interface, the paper world (velocity motion model, encoders of
  the commanded travel) and ``build_world`` for either profile.
- :mod:`antnav.firmware_mock.create2_world`: a real Create 2 on a real lawn, from
  :mod:`~antnav.firmware_mock.wheels` (wheel errors, slip, encoders), :mod:`~antnav.firmware_mock.survey`
  (the true boundary vs the map) and :mod:`~antnav.firmware_mock.floor` (disturbances, reflectance, bursty noise).
- :mod:`antnav.firmware_mock.sensors`: cliff signal strengths from the field under each sensor; CAN line sensor.
- :mod:`antnav.firmware_mock.oi_robot`: the OI state machine (sans-I/O: ``feed`` bytes, ``tick`` slots), its
  sleep and BRC pin; :mod:`~antnav.firmware_mock.power` the battery and charger; :mod:`~antnav.firmware_mock.dock`
  the home base and Seek Dock.
- :mod:`antnav.firmware_mock.faults`: ``drop=P,flip=P,garbage=P,stall=D@T,disconnect@T,mode_drop@T,wheel_drop@T``.
- :mod:`antnav.firmware_mock.session`: OI + faults stepped slot by slot with robot time (for tests).
- :mod:`antnav.firmware_mock.server`: ``serve_mock(boundary, transport="pty"|"tcp"|"rfc2217", speed=N)`` -> MockHandle.
- :mod:`antnav.firmware_mock.sim_robot`: the in-process Robot backend the bench uses (no serial protocol).
- :mod:`antnav.firmware_mock.serial_like`: an in-process Robot with the serial path's ingredients (15 ms frames,
  learned floor threshold, command latency, stream stalls), for the bench's ``--backend serial-like``.
- :mod:`antnav.firmware_mock.settings`: named, bounded ``KEY=VALUE`` settings (``--world-set``, ``--backend-set``).
"""
