"""``python -m relnav``: the ``relnav`` command (:mod:`relnav.cli`)."""

import sys

from relnav.cli import main

sys.exit(main())
