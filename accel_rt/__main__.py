"""``python -m accel_rt``: the ``accel-rt`` command line (``accel_rt.cli``)."""

import sys

from .cli import main

sys.exit(main())
