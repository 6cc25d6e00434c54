"""Old import path of `affinetrack.eval.metrics` (the same module), kept for one release."""

import sys

from affinetrack.eval import metrics as _module

sys.modules[__name__] = _module
