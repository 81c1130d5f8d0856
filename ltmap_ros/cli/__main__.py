"""``python -m ltmap_ros.cli``: the ``ltmap`` command (run by the Makefile's ``ltmap`` wrapper)."""

import sys

from ltmap_ros.cli import main

sys.exit(main())
