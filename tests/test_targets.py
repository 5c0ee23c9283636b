"""Artist targets: real EXR/PNG files written by OpenImageIO, weights, one-line errors."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from vlmfit import Camera, VlmfitError, load_target
from vlmfit._reference.images import srgb_to_linear

CAM = Camera((0, 0, -1), (0, 0, 0), (0, 1, 0), np.radians(40), width=6, height=4)


def oiio_write(path, data, fmt=oiio.FLOAT):
    data = np.ascontiguousarray(data)
    h, w, c = data.shape
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), oiio.ImageSpec(w, h, c, fmt)), out.geterror()
    assert out.write_image(data), out.geterror()
    assert out.close()
    return str(path)


def test_exr_target_without_mask(tmp_path, rng):
    img = (rng.random((4, 6, 3)) * 5).astype(np.float32)
    path = oiio_write(tmp_path / "t.exr", img)
    target, weight = load_target(path, CAM)
    np.testing.assert_array_equal(target, img)
    assert target.dtype == np.float32 and weight.dtype == np.float32
    np.testing.assert_array_equal(weight, np.ones((4, 6)))


def test_rgba_exr_alpha_is_ignored(tmp_path, rng):
    img = rng.random((4, 6, 4)).astype(np.float32)
    target, _ = load_target(oiio_write(tmp_path / "t.exr", img), CAM)
    np.testing.assert_array_equal(target, img[:, :, :3])


def test_png_target_is_linearised(tmp_path, rng):
    codes = rng.integers(0, 256, (4, 6, 3)).astype(np.uint8)
    path = oiio_write(tmp_path / "t.png", codes, oiio.UINT8)
    target, _ = load_target(path, CAM)
    np.testing.assert_allclose(target, srgb_to_linear(codes / 255.0), atol=1e-6)


@pytest.mark.parametrize("fmt, name", [(oiio.UINT8, "m.png"), (oiio.FLOAT, "m.exr")])
def test_mask_weights(tmp_path, rng, fmt, name):
    img = rng.random((4, 6, 3)).astype(np.float32)
    path = oiio_write(tmp_path / "t.exr", img)
    raw = np.zeros((4, 6, 1), np.float32)
    raw[1:3, 2:5] = 1.0
    raw[0, 0] = 0.5 if fmt == oiio.FLOAT else 128 / 255
    data = np.round(raw * 255).astype(np.uint8) if fmt == oiio.UINT8 else raw
    mask = oiio_write(tmp_path / name, data, fmt)
    _, weight = load_target(path, CAM, mask)
    np.testing.assert_allclose(weight, raw[:, :, 0], atol=1e-6)  # no sRGB decoding
    assert (weight == 0).sum() == 24 - 7


def test_rgb_mask_uses_the_mean_of_its_colours(tmp_path, rng):
    path = oiio_write(tmp_path / "t.exr", rng.random((4, 6, 3)).astype(np.float32))
    m = np.zeros((4, 6, 3), np.float32)
    m[0, 0] = (1.0, 0.5, 0.0)
    m[2, 3] = 1.0
    _, weight = load_target(path, CAM, oiio_write(tmp_path / "m.exr", m))
    assert weight[0, 0] == pytest.approx(0.5) and weight[2, 3] == 1.0
    assert (weight > 0).sum() == 2


def _one_line(info, *words):
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_wrong_size(tmp_path, rng):
    path = oiio_write(tmp_path / "t.exr", rng.random((6, 4, 3)).astype(np.float32))
    with pytest.raises(VlmfitError) as info:
        load_target(path, CAM)
    _one_line(info, path, "4x6", "6x4")
    good = oiio_write(tmp_path / "g.exr", rng.random((4, 6, 3)).astype(np.float32))
    mask = oiio_write(tmp_path / "m.exr", np.ones((4, 5, 1), np.float32))
    with pytest.raises(VlmfitError) as info:
        load_target(good, CAM, mask)
    _one_line(info, "weight image", mask, "5x4")


def test_nan_pixels(tmp_path, rng):
    img = rng.random((4, 6, 3)).astype(np.float32)
    img[2, 2, 1] = np.nan
    with pytest.raises(VlmfitError) as info:
        load_target(oiio_write(tmp_path / "t.exr", img), CAM)
    _one_line(info, "1 pixels with NaN")
    good = oiio_write(tmp_path / "g.exr", np.ones((4, 6, 3), np.float32))
    m = np.ones((4, 6, 1), np.float32)
    m[0, 0] = np.inf
    with pytest.raises(VlmfitError) as info:
        load_target(good, CAM, oiio_write(tmp_path / "m.exr", m))
    _one_line(info, "NaN or infinite")


@pytest.mark.parametrize("channels", [1, 2])
def test_missing_channels(tmp_path, rng, channels):
    path = oiio_write(tmp_path / "t.exr", rng.random((4, 6, channels)).astype(np.float32))
    with pytest.raises(VlmfitError) as info:
        load_target(path, CAM)
    _one_line(info, path, f"{channels} channel", "R, G and B")


def test_negative_pixels_and_weights(tmp_path):
    img = np.ones((4, 6, 3), np.float32)
    img[0, 1, 2] = -0.1
    with pytest.raises(VlmfitError) as info:
        load_target(oiio_write(tmp_path / "t.exr", img), CAM)
    _one_line(info, "negative")
    good = oiio_write(tmp_path / "g.exr", np.ones((4, 6, 3), np.float32))
    m = np.ones((4, 6, 1), np.float32)
    m[1, 1] = -1
    with pytest.raises(VlmfitError) as info:
        load_target(good, CAM, oiio_write(tmp_path / "m.exr", m))
    _one_line(info, "negative")
    with pytest.raises(VlmfitError) as info:
        load_target(good, CAM, oiio_write(tmp_path / "z.exr", np.zeros((4, 6, 1), np.float32)))
    _one_line(info, "zero everywhere")


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(VlmfitError, match="not found"):
        load_target(str(tmp_path / "none.exr"), CAM)
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"\x76\x2f\x31\x01garbage")  # EXR magic, then nonsense
    with pytest.raises(VlmfitError, match="cannot read"):
        load_target(str(bad), CAM)
    good = oiio_write(tmp_path / "g.exr", np.ones((4, 6, 3), np.float32))
    with pytest.raises(VlmfitError, match="not found"):
        load_target(good, CAM, str(tmp_path / "nomask.png"))


def test_painted_png_is_linearised_back_exactly(tmp_path, rng):
    from vlmfit import export_paint_images, load_paint_exposures
    from vlmfit._vlm.paint import Y_MAX
    from vlmfit.internal import paint_decode, paint_encode

    cam = Camera((0, 0, -1), (0, 0, 0), (0, 1, 0), np.radians(40), width=16, height=12)
    img = (rng.gamma(0.7, size=(12, 16, 3)) * 0.3).astype(np.float32)
    img[0, 0] = 0.0
    img[0, 1] = 50.0  # far above the exposure: Reinhard does not clip
    path = export_paint_images([img, 2 * img], str(tmp_path))
    exposures = load_paint_exposures(path)
    assert exposures[0] == pytest.approx(2 * exposures[1])
    png = str(tmp_path / "paint_0.png")
    target, _ = load_target(png, cam, exposure=exposures[0])
    # the decode inverts the export: encoding the linearised PNG gives its bytes back
    raw = np.round(oiio.ImageBuf(png).get_pixels(oiio.FLOAT) * 255).astype(np.uint8)
    np.testing.assert_array_equal(paint_encode(target, exposures[0]), raw)
    # unpainted pixels come back within their 8-bit step: between the decodes of the
    # code's lower and upper half-step bounds
    e = exposures[0]
    lo = paint_decode(srgb_to_linear(np.maximum(raw - 0.5, 0) / 255.0), e)
    hi = paint_decode(srgb_to_linear(np.minimum(raw + 0.5, 255) / 255.0), e)
    ok = np.ones(img.shape[:2], bool)
    ok[0, 1] = False  # brighter than the brightest code: comes back as the brightest value
    assert np.all((lo[ok] <= img[ok] * (1 + 1e-5)) & (img[ok] <= hi[ok] * (1 + 1e-5)))
    assert target[0, 0].max() == 0.0
    np.testing.assert_allclose(target[0, 1], paint_decode(np.full(3, Y_MAX), e), rtol=1e-6)
    # an EXR target is taken as stored even with an exposure
    exr, _ = load_target(str(tmp_path / "paint_0.exr"), cam, exposure=exposures[0])
    np.testing.assert_array_equal(exr, img)
    (tmp_path / "bad.json").write_text('{"tonemap": "other", "views": []}')
    with pytest.raises(VlmfitError, match="unknown tonemap"):
        load_paint_exposures(str(tmp_path / "bad.json"))

