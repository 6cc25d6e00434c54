"""The sub-pixel refinement side by side: docs/refine.md's tables from two compare.py runs.

    python benches/compare.py --docs                        # docs/compare.md (defaults)
    python benches/compare.py --config refine_window=0 --out compare-out/refine0
    cp compare-out/refine0/compare.md docs/refine_compare.md
    python benches/refine_table.py                          # docs/refine.md's tables

Reads the rows of affinetrack affine (the default refine_window 11; and 0, off)
and the fair KLT from the two generated files and writes, between the `<!-- BEGIN refine:...
-->` markers of docs/refine.md, the real sequences scored by the local-motion metric
(cmu_hotel and its perturbations), the track smoothness of those without reference tracks,
and the scene family (mean and worst seed). Numbers are
copied from those files, none computed here but the differences.
"""

from __future__ import annotations

import sys

from side_by_side import FAMILY_OBJECT, REPO, tables, write


def main() -> int:
    docs = REPO / "docs"
    labels = ("refine_window 11 (default)", "refinement off")
    blocks = tables(docs / "compare.md", docs / "refine_compare.md", labels, FAMILY_OBJECT)
    write(docs / "refine.md", "refine", blocks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
