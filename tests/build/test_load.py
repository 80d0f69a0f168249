"""Image loading: every kind of bad image gives a specific error kind; odd-but-valid ones load."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from signscale.build.load import ImageLoadError, decode_image


def _png(arr, mode=None) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr, mode=mode).save(buf, format="PNG")
    return buf.getvalue()


def _jpeg(img: Image.Image, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="JPEG", **kw)
    return buf.getvalue()


RGB = (np.arange(64 * 80 * 3) % 251).astype(np.uint8).reshape(64, 80, 3)


@pytest.mark.parametrize("data, kind", [
    pytest.param(b"", "empty", id="zero-bytes"),
    pytest.param(b"hello, I am text pretending to be a jpeg", "not_an_image", id="text-file"),
    pytest.param(_jpeg(Image.fromarray(RGB))[:300], "truncated", id="truncated-jpeg"),
    pytest.param(_png(RGB)[:120], "truncated", id="truncated-png"),
    pytest.param(_png(np.zeros((1, 1, 3), np.uint8)), "too_small", id="1x1"),
])
def test_bad_images_have_specific_kinds(data, kind):
    with pytest.raises(ImageLoadError) as e:
        decode_image(data, "x.jpg")
    assert e.value.kind == kind, str(e.value)
    assert "x.jpg" in str(e.value)


def test_huge_declared_size_refused_before_decoding():
    # a 20000×20000 PNG header with a tiny body: must be refused from the header alone
    img = Image.new("L", (20000, 20000))
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=1)
    with pytest.raises(ImageLoadError) as e:
        decode_image(buf.getvalue(), "big.png")
    assert e.value.kind == "too_large"


@pytest.mark.parametrize("make", [
    pytest.param(lambda: _png(RGB[:, :, 0]), id="grayscale"),
    pytest.param(lambda: _png(np.dstack([RGB, np.full(RGB.shape[:2], 128, np.uint8)])), id="rgba"),
    pytest.param(lambda: _png((RGB[:, :, 0].astype(np.uint16) * 257)), id="16-bit"),
    pytest.param(lambda: _jpeg(Image.fromarray(RGB).convert("CMYK")), id="cmyk-jpeg"),
])
def test_odd_but_valid_images_load_as_bgr(make):
    img = decode_image(make(), "ok")
    assert img.bgr.dtype == np.uint8 and img.bgr.shape == (64, 80, 3)


def test_exif_rotation_is_applied():
    im = Image.fromarray(RGB)
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90° CW on display
    data = _jpeg(im, exif=exif.tobytes())
    out = decode_image(data, "rot.jpg")
    assert out.bgr.shape[:2] == (80, 64)


def test_animated_gif_first_frame():
    frames = [Image.fromarray(np.full((40, 50, 3), v, np.uint8)) for v in (10, 200)]
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:])
    out = decode_image(buf.getvalue(), "anim.gif")
    assert out.bgr.shape == (40, 50, 3)


def test_exif_focal_length_is_read():
    im = Image.fromarray(RGB)
    exif = Image.Exif()
    ifd = exif.get_ifd(0x8769)
    ifd[0xA405] = 28
    data = _jpeg(im, exif=exif.tobytes())
    out = decode_image(data, "f.jpg")
    assert out.exif.get("FocalLengthIn35mmFilm") == 28.0


@pytest.mark.parametrize("decoder", ["simplejpeg", "opencv"])
@pytest.mark.parametrize("mode, kw", [
    pytest.param("RGB", {"subsampling": 2}, id="rgb-420"),
    pytest.param("RGB", {"subsampling": 0}, id="rgb-444"),
    pytest.param("RGB", {"subsampling": 2, "progressive": True}, id="rgb-progressive"),
    pytest.param("L", {"subsampling": 0}, id="grey"),
])
def test_plain_jpeg_decodes_to_the_same_pixels_as_pil(mode, kw, decoder, monkeypatch):
    import signscale.build.load as load

    rng = np.random.default_rng(1)
    src = Image.fromarray(rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)).convert(mode)
    data = _jpeg(src, quality=90, **kw)
    if decoder == "simplejpeg":
        assert load._jpeg_damage("a.jpg", data)[0] is not None  # the fast path is the one taken
    else:  # the fallback, as where simplejpeg refuses the data or is missing
        monkeypatch.setattr(load, "_jpeg_damage", lambda name, data: (None, None))
    pil = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))[:, :, ::-1]
    assert np.array_equal(decode_image(data, "a.jpg").bgr, pil)


def test_bundled_photo_decodes_to_the_same_pixels_by_every_path():
    import signscale.build.load as load
    from signscale.workspace import sample_images_dir

    data = sorted((sample_images_dir() / "images").glob("*.jpg"))[0].read_bytes()
    fast = decode_image(data, "s.jpg").bgr
    pil = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))[:, :, ::-1]
    assert fast.shape == (720, 1280, 3) and np.array_equal(fast, pil)
    assert np.array_equal(load._jpeg_damage("s.jpg", data)[0], pil)


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.99])
def test_jpeg_cut_short_is_truncated_not_decoded(keep):
    data = _jpeg(Image.fromarray(np.random.default_rng(2).integers(0, 256, (64, 80, 3), dtype=np.uint8)))
    with pytest.raises(ImageLoadError) as e:
        decode_image(data[:int(len(data) * keep)], "cut.jpg")
    assert e.value.kind == "truncated", str(e.value)


@pytest.mark.parametrize("dtype, hi", [(np.uint16, 65535), (np.uint16, 200), (np.int32, 1 << 20), (np.int32, -5)])
def test_grey_16_and_32_bit_convert_in_pieces_to_the_whole_arrays_values(dtype, hi, monkeypatch):
    from signscale.build import load

    rng = np.random.default_rng(7)
    arr = rng.integers(min(hi, 0), max(hi, 1), size=(37, 53), endpoint=True).astype(dtype)
    whole = arr.astype(np.float64)  # the conversion before it went piece by piece
    top = whole.max()
    want = np.clip(whole / (top if top > 255 else 255.0) * 255.0, 0, 255).astype(np.uint8)
    monkeypatch.setattr(load, "_GRAY_PIECE_PX", 53 * 4)  # 4 rows a piece: 10 pieces
    got = load._gray_to_rgb8(arr)
    assert got.dtype == np.uint8 and got.shape == (37, 53, 3)
    for c in range(3):
        np.testing.assert_array_equal(got[..., c], want)


def test_running_out_of_memory_while_converting_is_a_too_large_load_error(monkeypatch):
    from signscale.build import load

    def no_memory(arr):
        raise MemoryError("Unable to allocate 488. MiB")

    monkeypatch.setattr(load, "_gray_to_rgb8", no_memory)
    with pytest.raises(ImageLoadError) as e:
        decode_image(_png((RGB[:, :, 0].astype(np.uint16) * 257)), "deep.png")
    assert e.value.kind == "too_large" and "out of memory" in str(e.value) and "deep.png" in str(e.value)


def test_a_decoder_raising_something_else_is_this_images_load_row(tmp_path, monkeypatch):
    from signscale.build import pipeline
    from signscale.build.cameras import CameraTable
    from signscale.build.inputs import InputItem
    from signscale.workspace import RunDir

    def broken(data, name):
        raise SystemError("a codec's internal error")

    monkeypatch.setattr(pipeline, "decode_image", broken)
    p = tmp_path / "a.png"
    p.write_bytes(_png(RGB))
    ctx = pipeline.BuildContext(run=RunDir(tmp_path / "o"), models_dir=tmp_path, cameras=CameraTable())
    res = pipeline.process_image(InputItem("a.png", str(p)), ctx)
    assert res.signs == [] and len(res.failures) == 1
    f = res.failures[0]
    assert (f["stage"], f["error"]) == ("load", "decode_error") and "SystemError" in f["message"]


def _exif_jpeg(orientation: int, mode: str = "RGB") -> bytes:
    src = Image.fromarray(np.random.default_rng(3).integers(0, 256, (48, 72, 3), dtype=np.uint8)).convert(mode)
    ex = Image.Exif()
    ex[0x0112] = orientation
    return _jpeg(src, quality=90, exif=ex.tobytes())


@pytest.mark.parametrize("orientation", range(1, 9))
@pytest.mark.parametrize("mode", ["RGB", "L"])
def test_exif_oriented_jpeg_decodes_turned_as_pil_turns_it(orientation, mode, monkeypatch):
    from PIL import ImageOps

    import signscale.build.load as load

    data = _exif_jpeg(orientation, mode)
    im = Image.open(io.BytesIO(data))
    pil = np.asarray(ImageOps.exif_transpose(im).convert("RGB"))[:, :, ::-1]
    fast = decode_image(data, "o.jpg").bgr
    assert fast.flags.c_contiguous and fast.shape == pil.shape and np.array_equal(fast, pil)
    # and PIL's own path, where simplejpeg refuses the data for a harmless reason or is missing
    monkeypatch.setattr(load, "_jpeg_damage", lambda name, data: (None, None))
    assert np.array_equal(decode_image(data, "o.jpg").bgr, pil)


def _scan_bounds(data: bytes) -> tuple[int, int]:
    """(first byte of the entropy-coded data, position of the EOI marker) of a baseline JPEG."""
    sos = data.index(b"\xff\xda")
    return sos + 2 + int.from_bytes(data[sos + 2:sos + 4], "big"), data.rindex(b"\xff\xd9")


@pytest.mark.parametrize("seed", range(4))
def test_jpeg_with_garbage_inside_its_image_data_is_corrupt_not_sized(seed):
    # what a bad sector or a broken upload does: the file is whole but part of its scan is noise;
    # libjpeg would fill the rest of the image with grey and OpenCV or PIL decode it without a word
    data = bytearray(_jpeg(Image.fromarray(np.random.default_rng(4).integers(0, 256, (96, 128, 3), dtype=np.uint8)),
                           quality=90))
    a, b = _scan_bounds(bytes(data))
    rng = np.random.default_rng(seed)
    at = int(rng.integers(a, (a + b) // 2))
    data[at:at + 200] = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()
    with pytest.raises(ImageLoadError) as e:
        decode_image(bytes(data), "bad.jpg")
    assert e.value.kind in ("corrupt", "truncated") and "bad.jpg" in str(e.value) and "libjpeg" in str(e.value)


def test_jpeg_with_only_a_harmless_warning_still_decodes():
    # a stray marker and byte between the image data and the end marker (an encoder's quirk):
    # libjpeg warns "1 extraneous bytes before marker 0xd9", every pixel is there
    import signscale.build.load as load

    clean = _jpeg(Image.fromarray(RGB), quality=90)
    _, eoi = _scan_bounds(clean)
    data = clean[:eoi] + b"\xff\xd0\x12" + clean[eoi:]
    bgr, damage = load._jpeg_damage("w.jpg", data)
    assert bgr is None and damage is None  # refused by the strict decoder, but no lost pixels
    got = decode_image(data, "w.jpg").bgr
    assert np.array_equal(got, decode_image(clean, "c.jpg").bgr)


def test_png_whose_image_data_fails_its_crc_is_corrupt():
    data = bytearray(_png(RGB))
    i = data.index(b"IDAT") + 4 + 40
    data[i:i + 16] = bytes(16)  # zeros inside the compressed pixels: PIL would decode garbage rows
    with pytest.raises(ImageLoadError) as e:
        decode_image(bytes(data), "bad.png")
    assert e.value.kind == "corrupt" and "IDAT" in str(e.value) and "CRC" in str(e.value)
    assert decode_image(_png(RGB), "ok.png").bgr.shape == (64, 80, 3)  # a sound PNG passes the check


def test_file_over_the_byte_limit_is_too_large_and_says_the_limit(monkeypatch):
    from signscale.build import load

    monkeypatch.setattr(load, "MAX_BYTES", 100)
    data = _png(RGB)  # over the lowered limit; the build hands over at most limit + 1 bytes
    assert len(data) > 101
    with pytest.raises(ImageLoadError) as e:
        decode_image(data[:101], "big.png")
    assert e.value.kind == "too_large" and str(e.value).startswith("big.png: file is larger than the ")
    assert str(e.value).endswith("limit (100 bytes)") and "101" not in str(e.value)
