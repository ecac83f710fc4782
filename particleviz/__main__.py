"""``python -m particleviz`` is the ``particleviz`` command."""

import sys

from .cli import main

sys.exit(main())
