"""The twin: a pure-NumPy copy of the Rust core, for parity tests (`reference/twin.py`).

It is slow and follows the Rust code rule for rule (code-only choices included), so
agreement with it shows the Rust does what its NumPy transcription does; the independent
checks of the algorithm are the Hopkins155 / Oxford / exact-truth tests. Backend name:
``Tracker(backend="reference")``.

The state codes (NEW, ..., STATE_NAMES, MODE_NAMES) live in `affinetrack.codes`; the names
here are aliases kept for one release.
"""

from affinetrack.codes import (
    AFFINE,
    FORCED,
    KALMAN,
    MATCHED,
    MODE_NAMES,
    NEW,
    PREDICTED,
    REJECTED,
    STATE_NAMES,
)
from affinetrack.reference.twin import (
    F_MAT,
    ReferenceCore,
    Track,
    extract_patch,
    factorize,
    fit_basis,
    greedy_assign,
    init_from_two,
    kalman_predict,
    kalman_update,
    mahalanobis2,
    predict_xy,
    prediction_cov,
    process_noise,
    solve_structure,
)

__all__ = [
    "AFFINE",
    "FORCED",
    "F_MAT",
    "KALMAN",
    "MATCHED",
    "MODE_NAMES",
    "NEW",
    "PREDICTED",
    "REJECTED",
    "STATE_NAMES",
    "ReferenceCore",
    "Track",
    "extract_patch",
    "factorize",
    "fit_basis",
    "greedy_assign",
    "init_from_two",
    "kalman_predict",
    "kalman_update",
    "mahalanobis2",
    "predict_xy",
    "prediction_cov",
    "process_noise",
    "solve_structure",
]
