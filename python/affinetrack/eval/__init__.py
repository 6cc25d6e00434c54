"""The instruments affinetrack is judged by, shipped with it (as polars ships
``polars.testing``): the built-in scene with exact truth (`affinetrack.eval.synthetic`),
the accuracy metrics (`affinetrack.eval.metrics`) and the OpenCV KLT baselines
(`affinetrack.eval.klt`). `benches/compare.py` and `benches/sensitivity.py` run them.

The old import paths `affinetrack.synthetic`, `affinetrack.evaluate` and `affinetrack.klt`
are the same modules, kept for one release.
"""
