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


# GL tests (test_render_gl*.py): one headless context per module, checked for GL errors
# around each test; where failing parity checks write their images; the Cornell box at
# GL_SIZE^2 with its JAX seed-model render.

GL_SIZE = 64


@pytest.fixture(scope="module")
def gl_context():
    import vlmfit
    from render import create_context

    try:
        ctx = create_context()
    except vlmfit.VlmfitError as exc:
        pytest.skip(f"no OpenGL 4.3 context: {exc}")
    yield ctx
    ctx.release()


@pytest.fixture
def ctx(gl_context):
    """The shared context, checked for GL errors before and after each test."""
    assert gl_context.error == "GL_NO_ERROR"
    yield gl_context
    assert gl_context.error == "GL_NO_ERROR"


@pytest.fixture
def parity_out(request, tmp_path):
    """Where failing parity checks write their images: `$VLMFIT_TEST_OUT/<test name>`,
    else the test's `tmp_path`."""
    root = os.environ.get("VLMFIT_TEST_OUT")
    if not root:
        return str(tmp_path)
    return os.path.join(root, request.node.name.replace("/", "_"))


@pytest.fixture(scope="module")
def cornell_setup():
    import vlmfit

    scene = vlmfit.load_scene("cornell", width=GL_SIZE, height=GL_SIZE)
    vlm = vlmfit.cornell_vlm(scene)
    view = vlmfit.scene_view(scene)
    res = vlmfit.render_view(scene, vlm, view.camera, view.lights)
    return scene, vlm, view, res
