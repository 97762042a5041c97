"""``python -m doe_straw.cli ...`` runs the doe-straw command line."""

import sys

from doe_straw.cli.main import main

sys.exit(main())
