"""``python -m examples.driving``: see :mod:`examples.driving.cli`."""

import sys

from .cli import main

sys.exit(main())
