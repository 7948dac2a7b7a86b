"""The ``antnav`` command line: one module per subcommand family."""
