"""``python -m kneedae`` is the ``kneedae`` command."""

import sys

from .cli import main

sys.exit(main())
