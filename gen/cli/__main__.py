"""``python -m gen.cli``: the console script ``clutchgen``."""

import sys

from gen.cli import main

sys.exit(main())
