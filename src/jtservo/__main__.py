"""``python -m jtservo``: the command line."""

import sys

from jtservo.cli import main

sys.exit(main())
