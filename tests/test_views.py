"""View files: round trips, and one-line errors naming the file and field for bad input
(through the library and through the CLI: exit status 2, one line on stderr)."""

from __future__ import annotations

import copy
import json
import math
import os

import numpy as np
import pytest

import vlmfit
from app.cli import main
from vlmfit import DirectionalLight, PointLight, SpotLight, VlmfitError, load_views

GOOD = {
    "camera": {"eye": [0.278, 0.273, -0.8], "target": [0.278, 0.273, 0.0], "up": [0, 1, 0],
               "fov_y": 39.3077, "width": 8, "height": 6},
    "lights": [
        {"type": "point", "position": [0.278, 0.5, 0.2795], "intensity": [0.5, 0.5, 0.5]},
        {"type": "spot", "position": [0.3, 0.5, 0.3], "direction": [0, -1, 0],
         "intensity": [1, 1, 1], "inner_angle": 0, "outer_angle": 45},
        {"type": "directional", "direction": [0, -1, 1], "irradiance": [1, 0.5, 0.25]},
    ],
}


def write(tmp_path, obj, name="view.json"):
    path = tmp_path / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return str(path)


def mutate(edit):
    obj = copy.deepcopy(GOOD)
    edit(obj)
    return obj


def test_good_view_parses(tmp_path):
    (view,) = load_views(write(tmp_path, GOOD))
    c = view.camera
    assert (c.width, c.height) == (8, 6)
    assert math.isclose(c.fov_y, math.radians(39.3077), rel_tol=1e-12)
    point, spot, sun = view.lights
    assert isinstance(point, PointLight) and isinstance(spot, SpotLight)
    assert isinstance(sun, DirectionalLight)
    assert spot.inner_angle == 0.0  # an explicit 0 is kept, not replaced by the default
    assert math.isclose(spot.outer_angle, math.radians(45))
    np.testing.assert_allclose(sun.direction, np.array([0, -1, 1]) / math.sqrt(2), rtol=1e-6)


def test_defaults(tmp_path):
    obj = mutate(lambda o: (o["camera"].pop("up"), o["lights"][1].pop("inner_angle"),
                            o["lights"][1].pop("outer_angle")))
    (view,) = load_views(write(tmp_path, obj))
    np.testing.assert_array_equal(view.camera.up, [0, 1, 0])
    assert math.isclose(view.lights[1].inner_angle, math.radians(20))
    assert math.isclose(view.lights[1].outer_angle, math.radians(30))


def test_round_trip_views_file(tmp_path):
    (view,) = load_views(write(tmp_path, GOOD))
    path = str(tmp_path / "views.json")
    vlmfit.save_views([view, view], path)
    back = load_views(path)
    assert len(back) == 2
    want = vlmfit._scene.views.view_to_json(view)
    for a in back:
        got = vlmfit._scene.views.view_to_json(a)
        assert got["camera"] == want["camera"]  # float64: exact
        for lg, lw in zip(got["lights"], want["lights"], strict=True):
            assert lg.keys() == lw.keys() and lg["type"] == lw["type"]
            for key in lg:
                if key != "type":  # float32 unit vectors are renormalised: 1 ulp
                    np.testing.assert_allclose(lg[key], lw[key], rtol=1e-6, atol=1e-7)


def test_view_level_metadata_is_allowed(tmp_path):
    obj = mutate(lambda o: o.update(name="train-0"))
    assert len(load_views(write(tmp_path, obj))) == 1


BAD = [
    # (edit of GOOD, field named in the message, words in the message)
    (lambda o: o.pop("camera"), "camera", "missing"),
    (lambda o: o.pop("lights"), "lights", "missing"),
    (lambda o: o.update(camera=[1, 2, 3]), "camera", "expected an object"),
    (lambda o: o.update(lights={"type": "point"}), "lights", "expected a list"),
    (lambda o: o["camera"].pop("eye"), "camera.eye", "missing"),
    (lambda o: o["camera"].pop("width"), "camera.width", "missing"),
    (lambda o: o["camera"].update(eye=[0, 0]), "camera.eye", "3 numbers"),
    (lambda o: o["camera"].update(eye="origin"), "camera.eye", "3 numbers"),
    (lambda o: o["camera"].update(target=[0, "x", 0]), "camera.target[1]", "number"),
    (lambda o: o["camera"].update(target=[0, True, 0]), "camera.target[1]", "number"),
    (lambda o: o["camera"].update(fov_y="wide"), "camera.fov_y", "number"),
    (lambda o: o["camera"].update(fov_y=0), "camera.fov_y", "positive"),
    (lambda o: o["camera"].update(fov_y=-10), "camera.fov_y", "positive"),
    (lambda o: o["camera"].update(fov_y=180), "camera.fov_y", "below 180"),
    (lambda o: o["camera"].update(width=0), "camera.width", "positive"),
    (lambda o: o["camera"].update(height=-4), "camera.height", "positive"),
    (lambda o: o["camera"].update(width=6.5), "camera.width", "integer"),
    (lambda o: o["camera"].update(width="64"), "camera.width", "integer"),
    (lambda o: o["camera"].update(height=10**6), "camera.height", "at most"),
    (lambda o: o["camera"].update(target=o["camera"]["eye"]), "camera.target", "coincides"),
    (lambda o: o["camera"].update(up=[0, 0, 0]), "camera.up", "zero length"),
    (lambda o: o["camera"].update(up=[0, 0, 2]), "camera.up", "parallel"),
    (lambda o: o["camera"].update(fovy=40), "camera.fovy", "unknown field"),
    (lambda o: o["lights"].append(3), "lights[3]", "expected an object"),
    (lambda o: o["lights"][0].pop("type"), "lights[0].type", "missing"),
    (lambda o: o["lights"][0].update(type="area"), "lights[0].type", "point, spot or"),
    (lambda o: o["lights"][0].update(type=1), "lights[0].type", "point, spot or"),
    (lambda o: o["lights"][0].pop("position"), "lights[0].position", "missing"),
    (lambda o: o["lights"][0].update(intensity=[1, -1, 1]), "lights[0].intensity",
     "non-negative"),
    (lambda o: o["lights"][0].update(intensity=1.0), "lights[0].intensity", "3 numbers"),
    (lambda o: o["lights"][0].update(intensty=[1, 1, 1]), "lights[0].intensty",
     "unknown field"),
    (lambda o: o["lights"][1].update(direction=[0, 0, 0]), "lights[1].direction",
     "zero length"),
    (lambda o: o["lights"][1].update(inner_angle=50), "lights[1].outer_angle", "inner_angle"),
    (lambda o: o["lights"][1].update(outer_angle=0), "lights[1].outer_angle", "positive"),
    (lambda o: o["lights"][1].update(inner_angle=-5), "lights[1].inner_angle", "non-negative"),
    (lambda o: o["lights"][1].update(outer_angle=180), "lights[1].outer_angle", "< 180"),
    (lambda o: o["lights"][2].update(direction=[0.0, 0.0, 0.0]), "lights[2].direction",
     "zero length"),
    (lambda o: o["lights"][2].update(irradiance=[0, 0, -0.1]), "lights[2].irradiance",
     "non-negative"),
    (lambda o: o["lights"][2].update(position=[0, 1, 0]), "lights[2].position",
     "unknown field"),
]


@pytest.mark.parametrize("edit, field, words", BAD)
def test_bad_view_names_file_and_field(tmp_path, edit, field, words):
    path = write(tmp_path, mutate(edit))
    with pytest.raises(VlmfitError) as info:
        load_views(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: {field}:"), msg
    assert words in msg, msg


@pytest.mark.parametrize("text, words", [
    ("{", "malformed JSON at line 1"),
    ('{"camera": {"eye": [1, 2, 3],}}', "malformed JSON"),
    ("", "malformed JSON"),
    ("[1, 2]", "(top level): expected an object"),
    ('"a view"', "(top level): expected an object"),
    ('{"views": []}', "views: expected a non-empty list"),
    ('{"views": {"camera": 1}}', "views: expected a non-empty list"),
    ('{"views": [1]}', "views[0]: expected an object"),
    ('{"camera": {"eye": [0, 0, NaN]}}', "camera.eye[2]: expected a finite number"),
    ('{"camera": {"eye": [0, 0, 1e999]}}', "camera.eye[2]: expected a finite number"),
    ("[" * 100000 + "]" * 100000, "nested too deeply"),
])
def test_malformed_files(tmp_path, text, words):
    path = write(tmp_path, text)
    with pytest.raises(VlmfitError) as info:
        load_views(path)
    msg = str(info.value)
    assert "\n" not in msg and path in msg and words in msg, msg


def test_second_view_is_named(tmp_path):
    bad = mutate(lambda o: o["lights"][0].update(intensity=[-1, 0, 0]))
    path = write(tmp_path, {"views": [GOOD, bad]})
    with pytest.raises(VlmfitError, match=r"views\[1\]\.lights\[0\]\.intensity"):
        load_views(path)


def test_not_utf8_missing_and_directory(tmp_path):
    path = tmp_path / "latin1.json"
    path.write_bytes(b'{"camera": "\xe9"}')
    with pytest.raises(VlmfitError, match="not UTF-8"):
        load_views(str(path))
    with pytest.raises(VlmfitError, match="not found"):
        load_views(str(tmp_path / "nope.json"))
    with pytest.raises(VlmfitError, match="not found"):
        load_views(str(tmp_path))


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads unreadable files")
def test_unreadable(tmp_path):
    path = write(tmp_path, GOOD)
    os.chmod(path, 0)
    try:
        with pytest.raises(VlmfitError, match="cannot read"):
            load_views(path)
    finally:
        os.chmod(path, 0o644)


@pytest.mark.parametrize("command", ["reference", "render"])
@pytest.mark.parametrize("edit, field, words", [BAD[3], BAD[14], BAD[21], BAD[28]])
def test_cli_one_line_error_exit_2(tmp_path, capsys, command, edit, field, words):
    path = write(tmp_path, mutate(edit))
    out = tmp_path / "out.exr"
    extra = ["--spp", "4", "--quiet"] if command == "reference" else []
    rc = main([command, "--view", path, "--out", str(out)] + extra)
    err = capsys.readouterr().err
    assert rc == 2
    assert err == f"error: {path}: {field}: " + err.split(f"{field}: ", 1)[1]
    assert err.count("\n") == 1 and words in err
    assert not out.exists()


def test_cli_malformed_json(tmp_path, capsys):
    path = write(tmp_path, '{"camera": ')
    rc = main(["reference", "--view", path, "--spp", "4", "--out", str(tmp_path / "o.exr")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "malformed JSON" in err and path in err


def test_readme_view_example_parses(tmp_path):
    import re

    readme = os.path.join(os.path.dirname(__file__), "..", "README.md")
    if not os.path.isfile(readme):
        pytest.skip("no README.md")
    with open(readme, encoding="utf-8") as fh:
        blocks = re.findall(r"```json\n(.*?)```", fh.read(), re.S)
    views = [b for b in blocks if '"camera"' in b]
    if not views:
        pytest.skip("README.md shows no view")
    for k, text in enumerate(views):
        assert load_views(write(tmp_path, text, f"readme{k}.json"))
