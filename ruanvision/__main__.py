"""``python -m ruanvision`` is the ``ruanvision`` command."""

import sys

from .cli import main

sys.exit(main())
