"""Old import path of `affinetrack.eval.klt` (the same module), kept for one release."""

import sys

from affinetrack.eval import klt as _module

sys.modules[__name__] = _module
