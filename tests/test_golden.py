"""Golden outputs: the CLI's tracks.csv and gaze.csv, and a full-precision digest of every
FrameResult, are byte-identical to the recorded ones (tests/golden/).

Behaviour-preserving changes (refactors, speed-ups) must keep this green. An issue that
changes results on purpose regenerates the files with `python tests/golden/regenerate.py`
and commits them with the change.
"""

from __future__ import annotations

import gzip
import importlib.util
from functools import lru_cache
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"
_spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
assert _spec is not None and _spec.loader is not None
regen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regen)

REGENERATE = "python tests/golden/regenerate.py"


def _recorded_digests() -> dict[str, str]:
    out = {}
    for line in (GOLDEN / "digests.txt").read_text().splitlines():
        digest, case = line.split()
        out[case] = digest
    return out


@lru_cache(maxsize=1)
def _demo_frames():
    return regen._demo_frames()


def _first_difference(got: bytes, want: bytes) -> str:
    g, w = got.decode().splitlines(), want.decode().splitlines()
    for i, (a, b) in enumerate(zip(g, w)):
        if a != b:
            return f"first difference at line {i + 1}:\n  recorded: {b}\n  now:      {a}"
    return f"recorded {len(w)} lines, now {len(g)} lines"


def test_every_case_is_recorded():
    assert sorted(_recorded_digests()) == sorted(regen.cases())
    for case in regen.cases():
        for kind in ("tracks", "gaze"):
            assert (GOLDEN / f"{case}.{kind}.csv.gz").is_file()


@pytest.mark.parametrize("case", regen.cases())
def test_outputs_match_recorded(case):
    name = case.rsplit("_", 1)[0]
    if name != "demo":
        src = regen.DATA / regen.SEQUENCES[name]
        if not src.is_dir():
            pytest.skip(f"shared data {src} not found (set AFFINETRACK_DATA to ../shared/data)")
    out = regen.run_case(case, _demo_frames() if name == "demo" else None)
    for kind in ("tracks", "gaze"):
        want = gzip.decompress((GOLDEN / f"{case}.{kind}.csv.gz").read_bytes())
        got = out[kind]
        assert isinstance(got, bytes)
        assert got == want, (
            f"{case} {kind}.csv differs from the recorded output; "
            f"{_first_difference(got, want)}\n(regenerate on purpose only: {REGENERATE})"
        )
    assert out["digest"] == _recorded_digests()[case], (
        f"{case}: the CSVs match but the full-precision FrameResults differ "
        f"(regenerate on purpose only: {REGENERATE})"
    )
