"""Old import path of `affinetrack.eval.synthetic` (the same module), kept for one release."""

import sys

from affinetrack.eval import synthetic as _module

sys.modules[__name__] = _module
