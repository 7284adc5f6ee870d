"""``python -m idapbc.cli``."""

import sys

from . import main

sys.exit(main())
