"""``python -m examples.driving``: see `examples.driving.cli.parser`."""

import sys

from .cli.parser import main

sys.exit(main())
