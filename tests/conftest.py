"""Shared fixtures. Slow cases are marked `slow` and skipped by default; run them with
`pytest -m slow` (or everything with `pytest -m ""`)."""

from __future__ import annotations

import os

import numpy as np
import pytest

# no persistent XLA cache in tests unless a test asks for one (tests/test_cli.py): the
# suite stays hermetic and writes nothing to the user's cache folder
os.environ.setdefault("VLMFIT_XLA_CACHE", "off")



def scene_path(*parts: str) -> str:
    """Path of a test scene (:func:`vlmfit.scene_path`: `$VLMFIT_SCENES`, else
    ../shared/scenes; read in place, never copied). A scene that is not there skips the
    calling test with a one-line reason naming the missing file."""
    import vlmfit

    path = vlmfit.scene_path(*parts)
    if not os.path.exists(path):
        pytest.skip(f"test scene not found: {path} (set VLMFIT_SCENES to the scenes folder)")
    return path


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def cornell():
    import vlmfit

    return vlmfit.load_scene("cornell", width=48, height=48)


def pytest_configure(config):
    try:
        from hypothesis import settings

        settings.register_profile("vlmfit", derandomize=True, deadline=None, max_examples=60)
        settings.load_profile("vlmfit")
    except ImportError:  # pragma: no cover
        pass
