"""``python -m idapbc``: the command-line interface."""

import sys

from idapbc.cli import main

sys.exit(main())
