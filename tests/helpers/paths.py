"""Where the repository and the shared data are (the data live beside the repository)."""
from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

REPO_DIR = Path(__file__).resolve().parents[2]
SHARED_DIR = REPO_DIR.parent / "shared"
RACE_2004_RDDF = "John-Nagle__Overbot__gc__data__darpa__rddf2004__RDDF.rddf"
PACKAGE_DIRS: tuple[str, ...] = tuple(
    tomllib.loads((REPO_DIR / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"].values())
"""The top-level folders mapped to ``agv_mpc.<name>`` (pyproject.toml's package-dir, which lists
them in the declared layer order)."""


def on_ci() -> bool:
    """True when the suite runs under CI (``CI=true``), where every prerequisite must exist."""
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def require(ok: bool, what: str) -> None:
    """Missing prerequisites (``shared/``, Chromium) are handled one way everywhere: under
    ``CI=true``, where ``.ci/run`` provides them, a missing one fails the calling test; on a
    developer machine it skips the test with the reason and how to fix it."""
    if ok:
        return
    if on_ci():
        pytest.fail(f"{what} (CI=true: .ci/run must provide it)")
    pytest.skip(what)


NMEA_LOG_DIR = SHARED_DIR / "realdata" / "nmea"
"""The gpsd regression captures (``shared/realdata/nmea``)."""


def shared_path(*parts: str) -> Path:
    """A path inside ``<repo>/../shared``; fails or skips the test (see ``require``) when absent."""
    path = SHARED_DIR.joinpath(*parts)
    require(path.exists(), f"shared data not found at {path} (expected beside the repository)")
    return path


def nmea_log(name: str) -> Path:
    """One real NMEA log of ``shared/realdata/nmea``; fails or skips (``require``) when absent."""
    return shared_path("realdata", "nmea", name)
