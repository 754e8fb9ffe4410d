"""One dataset-index cache for every config smoke run of the session (the fixture is read-only)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def index_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("index_cache")
