"""`vlmfit view` (render.run_viewer): the VLM file watcher, the orbit camera, the key
state, and screenshots under Xvfb."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

import vlmfit
from render import OrbitCamera, ViewerState, VlmWatcher


def test_watcher_reloads_when_the_file_changes(tmp_path, cornell):
    path = str(tmp_path / "fit.ply")
    vlm = vlmfit.cornell_vlm(cornell)
    vlmfit.save_vlm(vlm, path)
    w = VlmWatcher(path, len(cornell.names))
    assert w.load().num_faces == vlm.num_faces
    assert w.poll() is None  # unchanged
    brighter = vlmfit.VLM(vlm.vertices, vlm.faces, 2.0 * vlm.colors, vlm.ids)
    vlmfit.save_vlm(brighter, path)
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    new = w.poll()
    assert new is not None
    np.testing.assert_allclose(np.asarray(new.colors), 2.0 * np.asarray(vlm.colors))
    assert w.poll() is None
    with open(path, "wb") as f:  # a half-written file is skipped, not fatal
        f.write(b"ply\nformat ascii 1.0\n")
    assert w.poll() is None


def test_orbit_camera_starts_at_the_view(cornell):
    cam = cornell.camera
    orbit = OrbitCamera(cam)
    again = orbit.camera(cam.width, cam.height)
    np.testing.assert_allclose(again.eye, cam.eye, atol=1e-9)
    np.testing.assert_allclose(again.target, cam.target, atol=1e-12)
    orbit.orbit(50, 20)
    orbit.zoom(2)
    moved = orbit.camera(64, 48)
    assert np.linalg.norm(moved.target - moved.eye) < np.linalg.norm(cam.target - cam.eye)


def test_viewer_state_keys():
    s = ViewerState("indirect", grid=True)
    assert (s.direct, s.indirect, s.grid, s.wire, s.shadows) == (False, True, True, False, True)
    s.press_all("1 w")
    assert (s.direct, s.indirect, s.wire) == (True, False, True)
    s.press_all("3GS++-")
    assert (s.direct, s.indirect, s.grid, s.shadows) == (True, True, False, False)
    assert s.exposure == pytest.approx(1.25)
    s.press("G")
    assert s.grid
    no_grid = ViewerState()
    no_grid.press("G")  # nothing to toggle without a grid
    assert not no_grid.grid
    s.press("R")
    assert s.reload and not s.quit
    s.press("q")
    assert s.quit
    with pytest.raises(vlmfit.VlmfitError, match="unknown key 'X'") as exc:
        ViewerState().press_all("1X")
    assert "\n" not in str(exc.value)
    with pytest.raises(vlmfit.VlmfitError, match="unknown mode"):
        ViewerState("all")


@pytest.fixture
def xvfb_display():
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (apt-get install -y xvfb)")
    for num in range(93, 120):
        if not os.path.exists(f"/tmp/.X{num}-lock") and not os.path.exists(
                f"/tmp/.X11-unix/X{num}"):
            break
    else:
        pytest.skip("no free X display number for Xvfb")
    proc = subprocess.Popen([exe, f":{num}", "-screen", "0", "640x480x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):
            if os.path.exists(f"/tmp/.X11-unix/X{num}"):
                break
            if proc.poll() is not None:
                pytest.skip(f"Xvfb exited with status {proc.returncode}")
            time.sleep(0.05)
        yield f":{num}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.gl
def test_view_screenshot_under_xvfb(tmp_path, xvfb_display, cornell):
    pytest.importorskip("glfw")
    path = str(tmp_path / "fit.ply")
    vlmfit.save_vlm(vlmfit.cornell_vlm(cornell), path)
    shots = {}
    runs = (("plain", []),
            ("wire_grid", ["--wireframe", "--grid", "4", "4", "4", "--mode", "indirect"]),
            ("keys", ["--keys", "W1"]),  # the key callbacks: wireframe on, direct only
            ("seed", ["--model", "seed"]))  # the default is the shadowed model
    for name, extra in runs:
        out = str(tmp_path / f"{name}.png")
        env = dict(os.environ, DISPLAY=xvfb_display)
        proc = subprocess.run([sys.executable, "-m", "vlmfit", "view", "--vlm", path,
                               "--width", "96", "--height", "72", "--frames", "2",
                               "--screenshot", out] + extra,
                              env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert "saved" in proc.stdout
        shots[name] = vlmfit.read_image(out)
    plain, wire = shots["plain"], shots["wire_grid"]
    assert plain.shape == (72, 96, 3)
    assert plain.max() > 0.2  # lit, not a black window
    # the red and green walls show up on the left and right
    assert plain[36, :20, 0].mean() > plain[36, :20, 1].mean()
    assert plain[36, -20:, 1].mean() > plain[36, -20:, 0].mean()
    # the wireframe overlay adds orange edges that the plain view does not have
    def orange(img):
        return (img[..., 0] > 0.8) & (img[..., 1] > 0.3) & (img[..., 2] < 0.1)

    assert orange(wire).sum() > 50
    assert orange(shots["keys"]).sum() > 50
    # direct only (key 1) is darker than direct + indirect away from the overlay
    keys = shots["keys"]
    assert keys[~orange(keys)].mean() < plain[~orange(keys)].mean()
    # --model reaches the renderer: the default (shadowed) image differs from the seed's
    assert np.abs(shots["seed"] - plain).max() > 0.05
