"""Shared helpers of the tests that run the hec binary."""

import os
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path.insert(0, str(pathlib.Path(__file__).parent))


def hec_binary():
    given = os.environ.get("HEC_BIN")
    if given:
        assert pathlib.Path(given).is_file(), f"HEC_BIN={given} is no file"
        return given
    for profile in ("debug", "release"):
        p = ROOT / "target" / profile / "hec"
        if p.is_file():
            return str(p)
    pytest.skip("no hec binary: cargo build (scripts/test.sh sets HEC_BIN)")
