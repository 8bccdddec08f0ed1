"""sRGB transfer curve and 8-bit PNG IO (npr_mi.images) against the IEC 61966-2-1 formulas written out here."""
import imageio.v3 as iio
import numpy as np
import pytest

from npr_mi.images import decode_srgb, encode_srgb, read_png, to_uint8, write_png


def iec_encode(x):
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def test_encode_and_decode_follow_the_iec_curve():
    x = np.array([0.0, 0.001, 0.0031308, 0.01, 0.18, 0.5, 0.9, 1.0])
    np.testing.assert_allclose(encode_srgb(x), iec_encode(x), atol=1e-6)
    # literal values: the linear segment and mid grey
    np.testing.assert_allclose(encode_srgb([0.001, 0.5]), [0.01292, 0.7353570], atol=1e-6)
    np.testing.assert_allclose(decode_srgb(iec_encode(x)), x, atol=1e-6)
    # clipped to [0, 1], NaN reads as 0; float32 out
    out = encode_srgb([-1.0, 2.0, np.nan, np.inf])
    assert out.dtype == np.float32 and out.tolist() == [0.0, 1.0, 0.0, 1.0]


def iec_decode(v):
    v = np.asarray(v, np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


@pytest.mark.parametrize("top", [255, 65535])
def test_decoding_whole_images_of_8_and_16_bit_codes_is_the_curve(top):
    """Large arrays of k/255 (k/65535) codes, as read_png makes them, decode to the IEC curve;
    one value off the codes (or a NaN) and the array still decodes value by value."""
    rng = np.random.default_rng(top)
    codes = rng.integers(0, top + 1, (256, 300, 3))
    x = codes.astype(np.float32) / top
    y = decode_srgb(x)
    assert y.dtype == np.float32 and y.shape == x.shape
    np.testing.assert_allclose(y, iec_decode(x), rtol=1e-6, atol=1e-7)
    for odd in (0.5, np.nan, 1.5):
        z = x.copy()
        z[7, 9, 1] = odd
        w = decode_srgb(z)
        np.testing.assert_allclose(w[7, 9, 1], iec_decode(np.clip(np.nan_to_num(odd), 0, 1)), rtol=1e-6)
        np.testing.assert_array_equal(np.delete(w.ravel(), 7 * 900 + 27 + 1),
                                      np.delete(y.ravel(), 7 * 900 + 27 + 1))


def test_to_uint8_encodes_colour_not_alpha_and_not_data():
    rgba = np.array([[[0.5, 0.18, 0.0, 0.5]]])
    np.testing.assert_array_equal(to_uint8(rgba), [[[188, 118, 0, 128]]])  # 255·0.73536, 255·0.46135
    np.testing.assert_array_equal(to_uint8(rgba, srgb=False), [[[128, 46, 0, 128]]])
    grey_alpha = np.array([[[0.5, 0.25]]])
    np.testing.assert_array_equal(to_uint8(grey_alpha), [[[188, 64]]])
    assert to_uint8(np.full((2, 3), 0.5)).tolist() == [[188] * 3] * 2
    with pytest.raises(ValueError, match="image: expected"):
        to_uint8(np.zeros((2, 2, 5)))


def test_png_round_trip_and_layouts(tmp_path):
    rng = np.random.default_rng(0)
    rgba = rng.uniform(0, 1, (5, 7, 4))
    p = write_png(tmp_path / "a.png", rgba)
    stored = iio.imread(p)
    assert stored.dtype == np.uint8 and stored.shape == (5, 7, 4)
    np.testing.assert_array_equal(stored[..., :3], np.round(255 * iec_encode(rgba[..., :3])))
    np.testing.assert_array_equal(stored[..., 3], np.round(255 * rgba[..., 3]))
    back = read_png(p, linear=True)
    assert back.dtype == np.float32 and back.shape == (5, 7, 4)
    # one 8-bit step of the encoded value, decoded: at most ~0.0125 in linear units near 1
    assert np.abs(back[..., :3] - rgba[..., :3]).max() < 0.013
    assert np.abs(back[..., 3] - rgba[..., 3]).max() <= 0.5 / 255 + 1e-6
    np.testing.assert_allclose(read_png(p), stored / 255.0, atol=1e-7)  # as stored
    # a boolean mask is written as 0/255 grey, data maps without the curve
    m = write_png(tmp_path / "m.png", np.eye(3, dtype=bool))
    assert iio.imread(m).tolist() == (np.eye(3) * 255).astype(int).tolist()
    n = write_png(tmp_path / "n.png", np.full((2, 2, 3), 0.5), srgb=False)
    assert np.all(iio.imread(n) == 128)
    # 16-bit files are read too
    iio.imwrite(tmp_path / "w.png", np.full((2, 2), 65535, np.uint16))
    assert np.all(read_png(tmp_path / "w.png") == 1.0)


def test_read_errors_name_the_file_and_failed_writes_leave_nothing(tmp_path):
    with pytest.raises(ValueError, match="missing.png: not a readable image"):
        read_png(tmp_path / "missing.png")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="bad.png: not a readable image"):
        read_png(tmp_path / "bad.png")
    (tmp_path / "bad.png").unlink()
    with pytest.raises(ValueError):
        write_png(tmp_path / "o.png", np.zeros((2, 2, 6)))
    assert list(tmp_path.iterdir()) == []
