"""``python -m fusionlib.bench``: see `fusionlib.bench.cli`."""

import sys

from .cli import main

sys.exit(main())
