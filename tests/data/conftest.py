"""Fixtures of the data tests."""

import pytest


@pytest.fixture
def cache_dir(tmp_path) -> str:
    return str(tmp_path / "cache")
