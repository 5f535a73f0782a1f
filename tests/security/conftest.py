"""Certificates for the access-control tests, made once per session in a tmp dir (never committed)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from seckit import make_pki


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(good, rogue): a CA with a certificate per role, and another CA whose certificate claims "supervisor"."""
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command")
    good, rogue = tmp_path_factory.mktemp("pki"), tmp_path_factory.mktemp("rogue-pki")
    make_pki(good, rogue)
    return good, rogue
