"""`python -m ctxnav.services.actor` (or `python -m services.actor` from the repository root)."""

import sys

from ctxnav.services.cli import main

sys.exit(main(["actor", *sys.argv[1:]]))
