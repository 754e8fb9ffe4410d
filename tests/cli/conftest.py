"""Fixtures for driving the real CLI (``covis_lightning.cli.main``) in a temporary folder."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture()
def cli_dir(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path
