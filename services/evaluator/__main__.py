"""`python -m ctxnav.services.evaluator` (or `python -m services.evaluator` from the repository root)."""

import sys

from ctxnav.services.cli import main

sys.exit(main(["evaluator", *sys.argv[1:]]))
