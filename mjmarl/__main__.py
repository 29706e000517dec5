"""``python -m mjmarl``: the ``mjmarl`` command line (:mod:`mjmarl.tools.cli`)."""

import sys

from mjmarl.tools.cli import main

sys.exit(main())
