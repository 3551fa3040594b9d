"""``python -m fusionlib.bench``: see :mod:`fusionlib.bench.cli`."""

import sys

from .cli import main

sys.exit(main())
