"""``python -m companion``: the command line (as ``.venv/bin/companion``)."""

import sys

from companion.cli.main import main

sys.exit(main())
