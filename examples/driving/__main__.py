"""``python -m examples.driving``: see `examples.driving.cli`."""

import sys

from .cli import main

sys.exit(main())
