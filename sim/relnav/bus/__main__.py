"""``python -m relnav.bus router | replay`` (see :mod:`relnav.bus.cli`)."""

import sys

from relnav.bus.cli import main

sys.exit(main())
