"""``python -m gen.cli``: the console script ``clutchgen``."""

import sys

try:
    from gen.cli import main
except KeyboardInterrupt:  # interrupted while starting: nothing was written
    print("clutchgen: interrupted; nothing written", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
