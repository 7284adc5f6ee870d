"""``python -m idapbc.cli``."""

import sys

from idapbc.cli import main

sys.exit(main())
