"""``python -m harness.cli``: the ``flexarm`` command."""

import sys

from .main import main

sys.exit(main())
