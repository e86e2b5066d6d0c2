"""Fixtures shared by the test files that start real simulator processes."""

from __future__ import annotations

import pytest

from sitl_helpers import SitlFactory


@pytest.fixture
def factory(tmp_path):
    """Starts ``uanoa-sim`` processes on free ports; all of them are stopped after the test."""
    f = SitlFactory(tmp_path)
    yield f
    f.stop_all()
