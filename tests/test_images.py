"""Image I/O through OpenImageIO: exact EXR round trips, PNG encoding, and failures that
raise one VlmfitError without leaving temporary files or clobbering an existing result."""

from __future__ import annotations

import os
import types

import numpy as np
import OpenImageIO as oiio
import pytest

import vlmfit
from vlmfit import VlmfitError, read_image, write_exr, write_png
from vlmfit._reference import images as _images


def oiio_write(path, data, fmt=oiio.FLOAT):
    """Write an image with plain OpenImageIO (independent of vlmfit's writer)."""
    data = np.ascontiguousarray(data)
    h, w, c = data.shape
    out = oiio.ImageOutput.create(str(path))
    assert out is not None
    assert out.open(str(path), oiio.ImageSpec(w, h, c, fmt))
    assert out.write_image(data)
    assert out.close()


def listing(folder):
    return sorted(os.listdir(folder))


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_exr_round_trip_is_exact(tmp_path, rng, channels):
    img = (rng.standard_normal((7, 5, channels)) * 10.0 ** rng.integers(-6, 6, (7, 5, 1)))
    img = img.astype(np.float32)
    img[0, 0] = 0.0
    img[0, 1] = np.float32(3.4e38)
    img[0, 2] = np.float32(1e-40)  # a denormal survives too
    path = str(tmp_path / "a.exr")
    assert write_exr(path, img) == path
    back = read_image(path, channels=None)
    assert back.dtype == np.float32 and back.shape == (7, 5, channels)
    np.testing.assert_array_equal(back, img)
    assert listing(tmp_path) == ["a.exr"]


def test_two_dimensional_image_is_one_channel(tmp_path, rng):
    img = rng.random((4, 6)).astype(np.float32)
    write_exr(str(tmp_path / "g.exr"), img)
    np.testing.assert_array_equal(read_image(str(tmp_path / "g.exr"), channels=None)[..., 0],
                                  img)
    # channels=3 broadcasts a one-channel image
    np.testing.assert_array_equal(read_image(str(tmp_path / "g.exr")), np.repeat(
        img[..., None], 3, axis=2))


def test_png_is_srgb_encoded_and_linearised_on_read(tmp_path, rng):
    img = rng.random((6, 4, 3)).astype(np.float32)
    path = str(tmp_path / "a.png")
    write_png(path, img, linear=False)
    raw = read_image(path, linear=True)
    np.testing.assert_allclose(raw, np.round(img * 255) / 255, atol=1e-6)
    lin = read_image(path)
    np.testing.assert_allclose(lin, _images.srgb_to_linear(np.round(img * 255) / 255),
                               atol=1e-6)
    # tonemapped linear input: a linear value v with exposure 1 encodes as srgb(v)
    write_png(path, img, exposure=1.0)
    np.testing.assert_allclose(read_image(path), img, atol=0.01)


def test_write_creates_a_missing_folder_it_can_create(tmp_path):
    path = tmp_path / "new" / "deeper" / "a.exr"
    write_exr(str(path), np.ones((2, 2, 3), np.float32))
    assert path.is_file()


def test_write_where_the_folder_cannot_exist(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for path in (blocker / "a.exr", blocker / "sub" / "a.png"):
        with pytest.raises(VlmfitError, match="cannot write") as info:
            (write_png if str(path).endswith(".png") else write_exr)(
                str(path), np.ones((2, 2, 3), np.float32))
        assert "\n" not in str(info.value)
    assert listing(tmp_path) == ["file"]


def test_write_into_readonly_folder(tmp_path):
    if os.geteuid() == 0:  # root ignores permission bits: use a folder nobody may write
        folder = "/proc"
    else:
        folder = str(tmp_path / "ro")
        os.mkdir(folder)
        os.chmod(folder, 0o555)
    before = listing(folder) if folder != "/proc" else None
    try:
        for writer, name in ((write_exr, "a.exr"), (write_png, "a.png")):
            with pytest.raises(VlmfitError, match="cannot write"):
                writer(os.path.join(folder, name), np.ones((2, 2, 3), np.float32))
            assert not os.path.exists(os.path.join(folder, name))
        if before is not None:
            assert listing(folder) == before
    finally:
        if folder != "/proc":
            os.chmod(folder, 0o755)


def test_failures_never_clobber_an_existing_file(tmp_path, rng):
    path = str(tmp_path / "keep.exr")
    good = rng.random((4, 4, 3)).astype(np.float32)
    write_exr(path, good)
    bad = good.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(VlmfitError, match="non-finite"):
        write_exr(path, bad)
    with pytest.raises(VlmfitError, match="image must be"):
        write_exr(path, np.ones((4, 4, 2), np.float32))
    np.testing.assert_array_equal(read_image(path), good)
    assert listing(tmp_path) == ["keep.exr"]


class _FailingOutput:
    """Wraps a real ImageOutput: writes the whole image to the temporary file, then
    reports failure (or raises), as a full disk or an interrupt would."""

    def __init__(self, real, mode):
        self.real, self.mode = real, mode

    def open(self, path, spec):
        return self.real.open(path, spec)

    def write_image(self, data):
        ok = self.real.write_image(data)
        assert ok
        if self.mode == "interrupt":
            raise KeyboardInterrupt
        return False

    def close(self):
        return self.real.close()

    def geterror(self):
        return "simulated: no space left on device"


@pytest.mark.parametrize("mode", ["fail", "interrupt"])
def test_failed_or_interrupted_write_leaves_nothing_behind(tmp_path, rng, monkeypatch, mode):
    path = str(tmp_path / "keep.exr")
    good = rng.random((4, 4, 3)).astype(np.float32)
    write_exr(path, good)
    fake = types.SimpleNamespace(
        ImageOutput=types.SimpleNamespace(
            create=lambda p: _FailingOutput(oiio.ImageOutput.create(p), mode)),
        ImageSpec=oiio.ImageSpec, FLOAT=oiio.FLOAT, UINT8=oiio.UINT8, geterror=oiio.geterror)
    monkeypatch.setattr(_images, "_oiio", lambda: fake)
    expected = KeyboardInterrupt if mode == "interrupt" else VlmfitError
    with pytest.raises(expected) as info:
        write_exr(path, np.zeros((4, 4, 3), np.float32))
    if mode == "fail":
        assert "no space left" in str(info.value)
    with pytest.raises(expected):
        write_png(str(tmp_path / "new.png"), np.zeros((4, 4, 3), np.float32))
    monkeypatch.undo()
    np.testing.assert_array_equal(read_image(path), good)
    assert listing(tmp_path) == ["keep.exr"]


def test_unknown_format_and_directory_target(tmp_path):
    with pytest.raises(VlmfitError, match="format writer"):
        write_exr(str(tmp_path / "a.unknownext"), np.ones((2, 2, 3), np.float32))
    (tmp_path / "d.exr").mkdir()
    with pytest.raises(VlmfitError, match="directory"):
        write_exr(str(tmp_path / "d.exr"), np.ones((2, 2, 3), np.float32))
    assert listing(tmp_path) == ["d.exr"]


def test_read_errors(tmp_path, rng):
    with pytest.raises(VlmfitError, match="not found"):
        read_image(str(tmp_path / "missing.exr"))
    with pytest.raises(VlmfitError, match="not found"):
        read_image(str(tmp_path))
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"this is not an image at all" * 10)
    with pytest.raises(VlmfitError, match="cannot read"):
        read_image(str(junk))
    full = tmp_path / "full.exr"
    oiio_write(full, rng.random((64, 64, 3)).astype(np.float32))
    cut = tmp_path / "cut.exr"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(VlmfitError, match="cannot read") as info:
        read_image(str(cut))
    assert "\n" not in str(info.value)
    two = tmp_path / "two.exr"
    oiio_write(two, rng.random((3, 3, 2)).astype(np.float32))
    with pytest.raises(VlmfitError, match="2 channels, 3 are needed"):
        read_image(str(two))
    nan = rng.random((3, 3, 3)).astype(np.float32)
    nan[1, 1, 1] = np.nan
    nan[2, 0, 0] = np.inf
    oiio_write(tmp_path / "nan.exr", nan)
    with pytest.raises(VlmfitError, match="2 pixels with NaN"):
        read_image(str(tmp_path / "nan.exr"))


def test_half_exr_is_read_as_linear(tmp_path):
    img = np.array([[[0.25, 0.5, 2.0]]], np.float32)
    oiio_write(tmp_path / "h.exr", img, oiio.HALF)
    np.testing.assert_array_equal(read_image(str(tmp_path / "h.exr")), img)


def test_tonemap_percentile():
    img = np.linspace(0, 1, 300, dtype=np.float32).reshape(10, 10, 3)
    t = vlmfit.tonemap(img)
    assert t.min() == 0.0 and abs(t.max() - 1.0) < 1e-6
    assert 0.005 < np.mean(t > 1 - 1e-6) < 0.02  # the top 1% clips
