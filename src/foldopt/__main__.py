"""``python -m foldopt``: the ``foldopt`` command (:func:`foldopt.cli.main`)."""

import sys

from .cli import main

sys.exit(main())
