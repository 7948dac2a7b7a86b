"""``python -m antnav``: the ``antnav`` command line."""

import sys

from antnav.cli.main import main

sys.exit(main())
