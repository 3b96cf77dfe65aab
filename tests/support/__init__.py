"""Helpers shared by the tests (imported as ``tests.support.<module>``); fixtures are in
``tests/conftest.py``."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
"""The repository root."""

SHARED_DATA = ROOT.parent / "shared" / "data"
"""Real and real-derived heads kept outside the repository (tests skip where it is absent)."""
