"""``python -m matedit``: the command line (:mod:`matedit.app.cli`)."""
import sys

from matedit.app.cli import main

sys.exit(main())
