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
    seed_path = str(tmp_path / "seed.ply")  # a file fitted under the seed's model
    vlmfit.save_vlm(vlmfit.cornell_vlm(cornell).with_model(vlmfit.SEED_MODEL), seed_path)
    shots = {}
    runs = (("plain", []),
            ("wire_grid", ["--wireframe", "--grid", "4", "4", "4", "--mode", "indirect"]),
            ("keys", ["--keys", "W1"]),  # the key callbacks: wireframe on, direct only
            ("seed", ["--model", "seed"]),  # the default is the shadowed model
            ("edit", ["--keys", "OOOO 666 P", "--save", str(tmp_path / "saved.ply")]),
            ("recorded_seed", []))
    for name, extra in runs:
        out = str(tmp_path / f"{name}.png")
        env = dict(os.environ, DISPLAY=xvfb_display)
        vlm_path = seed_path if name == "recorded_seed" else path
        proc = subprocess.run([sys.executable, "-m", "app", "view", "--vlm", vlm_path,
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
    # a file that records the seed's model is shown with it, without --model
    np.testing.assert_array_equal(shots["recorded_seed"], shots["seed"])
    # the edit keys: the 4th object (red_wall) selected and tinted bluer, outlined in cyan,
    # its swatch in the lower left corner on a white border, and P saved the edited VLM
    edit = shots["edit"]
    cyan = (edit[..., 0] < 0.3) & (edit[..., 1] > 0.6) & (edit[..., 2] > 0.7)
    assert cyan.sum() > 20
    assert np.all(edit[-5, 4:30] > 0.99)  # the swatch's white border (row 0 is the top)
    # inside it: the red wall's mean edited light colour (read_image undoes the sRGB)
    np.testing.assert_allclose(edit[-15, 15], [0.63, 0.065, 0.05 * 1.25 ** 3], atol=0.01)
    saved = vlmfit.load_vlm(str(tmp_path / "saved.ply"))
    assert saved.names == cornell.names
    assert saved.model == vlmfit.SHADOWED_MODEL  # the model the edit was made under
    red = np.asarray(saved.ids) == cornell.names.index("red_wall")
    start = vlmfit.cornell_vlm(cornell)
    np.testing.assert_allclose(np.asarray(saved.colors)[red],
                               np.asarray(start.colors)[red] * [1, 1, 1.25 ** 3], rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(saved.colors)[~red],
                                  np.asarray(start.colors)[~red])


@pytest.mark.gl
@pytest.mark.parametrize("model", ["shadowed", "real", "large"])
def test_viewer_edit_recolours_without_recomputing_phase1(ctx, model, monkeypatch, tmp_path):
    """The viewer's edit path on a headless context: select the red wall by a click on
    its pixels, make its bounce blue with the keys, re-colour the renderer; the frame
    equals a fresh upload of the edited VLM, and no phase 1 (the real model's JAX one),
    hemicube or face-sample upload ran again."""
    from render import Renderer, ViewerEdit, ViewerState, pick_object, press_keys, recolor
    from render._viewer import _save_edit

    scene = vlmfit.load_scene("cornell", width=48, height=48)
    vlm = vlmfit.cornell_vlm(scene)
    view = vlmfit.scene_view(scene)
    r = Renderer(scene, view.camera, view.lights, ctx=ctx, model=model)
    fresh = Renderer(scene, view.camera, view.lights, ctx=ctx, model=model)
    try:
        r.set_vlm(vlm)
        before = r.frame(indirect_only=True)
        edit = ViewerEdit(vlm, scene.names)
        red = scene.names.index("red_wall")
        ids = r.read_gbuffer()["ids"]
        y, x = np.argwhere(ids == red)[len(np.argwhere(ids == red)) // 2]
        assert pick_object(r, x + 0.5, y + 0.5, (48, 48), edit)  # window = frame size here
        assert edit.selected == red and "red_wall" in edit.label()
        state = ViewerState()
        press_keys(state, edit, "7777 666 ]")  # less red, more blue, brighter
        assert edit.changed and edit.gain[red] == pytest.approx(1.25)
        calls = []
        import vlmfit as vf

        real_radiance = vf.vlm_face_radiance
        monkeypatch.setattr(vf, "vlm_face_radiance",
                            lambda *a, **k: calls.append(1) or real_radiance(*a, **k))
        upload, hemi_valid = r.vlm_upload, r._hemicubes.valid
        recolor(r, np.asarray(edit.vlm().colors))
        after = r.frame(indirect_only=True)
        assert calls == [] and r.vlm_upload == upload and r._hemicubes.valid == hemi_valid
        fresh.set_vlm(edit.vlm())
        expect = fresh.frame(indirect_only=True)
        scale = float(expect.max())
        np.testing.assert_allclose(after, expect, atol=1e-5 * scale)
        # the edit shows: less red bounce, more blue
        assert after[..., 2].sum() > 1.02 * before[..., 2].sum()
        assert after[..., 0].sum() < 0.95 * before[..., 0].sum()
        # P saves the edited VLM with its names; the base becomes the edited VLM
        path = str(tmp_path / "edited.ply")
        assert _save_edit(edit, path, None, lambda line: None, r.model) == path
        saved = vlmfit.load_vlm(path)
        assert saved.names == scene.names and saved.model == r.model
        np.testing.assert_array_equal(np.asarray(saved.colors), np.asarray(edit.base.colors))
        assert edit.gain[red] == 1.0 and not edit.changed
    finally:
        r.release()
        fresh.release()


def test_viewer_edit_keys():
    from render import ViewerEdit

    vlm = vlmfit.VLM([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]],
                     [[1.0, 0.5, 0.25], [2.0, 2.0, 2.0]], [0, 1])
    e = ViewerEdit(vlm, ("a", "b"))
    e.press("]")  # nothing selected: no change
    assert not e.changed and e.swatch() is None
    for key in "OOO":
        e.press(key)
    assert e.selected == 0  # wrapped around the two objects
    e.press("4")
    e.press("[")
    np.testing.assert_allclose(np.asarray(e.vlm().colors),
                               [[1.0, 0.5 / 1.25, 0.25 / 1.25], [2.0, 2.0, 2.0]], rtol=1e-6)
    e.press("0")
    np.testing.assert_array_equal(np.asarray(e.vlm().colors), np.asarray(vlm.colors))
    assert not e.select(7) and e.selected == 0
    with pytest.raises(vlmfit.VlmfitError, match="unknown edit key"):
        e.press("X")
