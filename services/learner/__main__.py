"""`python -m ctxnav.services.learner` (or `python -m services.learner` from the repository root)."""

import sys

from ctxnav.services.cli import main

sys.exit(main(["learner", *sys.argv[1:]]))
