"""``python -m affinetrack``: the same command line as the ``affinetrack`` script."""

import sys

from affinetrack.cli import main

if __name__ == "__main__":
    sys.exit(main())
