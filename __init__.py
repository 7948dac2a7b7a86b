"""antnav: global localization for a robot with one binary floor sensor, driving an iRobot Create 2.

The repository root is this package (see ``[tool.setuptools]`` in pyproject.toml): its folders install
and import as ``antnav.driver`` (the Create 2), ``antnav.localization`` (the pure algorithms),
``antnav.firmware_mock`` (a simulated Create 2) and ``antnav.hil`` (the onboard loop, logs and the CLI),
so a distribution owns one top-level name and never overwrites another's. ``python -m antnav`` is the CLI.
"""
