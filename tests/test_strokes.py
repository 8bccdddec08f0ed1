"""Line weights (Eq. 11) and stroke intensities (Eq. 12–14)."""
import numpy as np
import pytest

from npr_mi.edges.strokes import depth_range, line_weight, stroke_intensity, strokes


def brute_force(width, style):
    """Σ_c max(w_c − dist(x, c), 0) clamped to 1, summed edge pixel by edge pixel."""
    h, w = width.shape
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.zeros((h, w))
    for cy, cx in zip(*np.nonzero(width > 0)):
        d = np.hypot(yy - cy, xx - cx) if style == "euclidean" else np.abs(yy - cy) + np.abs(xx - cx)
        out += np.maximum(width[cy, cx] - d, 0.0)
    return np.minimum(out, 1.0)


def test_eq11_line_weight():
    d = np.array([2.0, 2.5, 3.0, 1.0, 9.0, np.nan])
    w = line_weight(d, a=1.0, b=3.0, d_min=2.0, d_max=3.0)
    np.testing.assert_allclose(w, [1.0, 2.0, 3.0, 1.0, 3.0, 3.0])  # clamped outside, NaN -> far
    # thinner with distance
    np.testing.assert_allclose(line_weight(d[:3], 4.0, 0.0, 2.0, 3.0), [4.0, 2.0, 0.0])
    # a = b: constant; d_max = d_min: defined (= a)
    np.testing.assert_allclose(line_weight(d, 2.0, 2.0, 2.0, 3.0), 2.0)
    np.testing.assert_allclose(line_weight(d, 1.0, 3.0, 2.5, 2.5), 1.0)
    with pytest.raises(ValueError, match="d_min"):
        line_weight(d, 1, 2, 3.0, 2.0)
    with pytest.raises(ValueError, match="a"):
        line_weight(d, -1, 2, 2.0, 3.0)


def test_depth_range():
    d = np.array([[0.0, 2.0], [np.inf, 5.0]])
    assert depth_range(d) == (2.0, 5.0)
    assert depth_range(d, mask=np.array([[0, 1], [0, 0]], bool)) == (2.0, 2.0)
    assert depth_range(np.zeros((3, 3))) == (0.0, 0.0)


@pytest.mark.parametrize("style", ["euclidean", "manhattan"])
def test_spot_profile(style):
    w = np.zeros((11, 11), np.float32)
    w[5, 5] = 2.5
    I = stroke_intensity(w, style)
    assert I[5, 5] == 1.0 and I[5, 6] == 1.0           # 2.5, 1.5 -> clamped
    assert I[5, 7] == pytest.approx(0.5)               # 2.5 - 2
    assert I[5, 8] == 0.0
    if style == "euclidean":
        assert I[6, 7] == pytest.approx(2.5 - np.sqrt(5.0))
        assert I[6, 6] == 1.0                          # 2.5 - 1.414 > 1
    else:
        assert I[6, 7] == 0.0                          # 2.5 - 3 < 0
        assert I[6, 6] == pytest.approx(0.5)
    # symmetric spot
    np.testing.assert_allclose(I, I[::-1, ::-1])
    np.testing.assert_allclose(I, I.T)


@pytest.mark.parametrize("style", ["euclidean", "manhattan"])
def test_sum_of_spots_matches_brute_force(style):
    rng = np.random.default_rng(3)
    w = np.where(rng.random((24, 31)) < 0.08, rng.uniform(0.2, 3.2, (24, 31)), 0.0).astype(np.float32)
    I = stroke_intensity(w, style)
    np.testing.assert_allclose(I, brute_force(w, style), atol=1e-5)
    # two faint spots add up (Eq. 14 sums before clamping)
    w2 = np.zeros((5, 5), np.float32)
    w2[2, 1] = w2[2, 3] = 1.4
    I2 = stroke_intensity(w2, style)
    assert I2[2, 2] == pytest.approx(0.8)  # 0.4 + 0.4


def test_zero_width_and_bad_values():
    assert not stroke_intensity(np.zeros((8, 8))).any()
    lines = np.zeros((8, 8), bool)
    lines[4, 2:6] = True
    assert not strokes(lines, a=0.0).any()
    w = np.full((8, 8), np.nan, np.float32)
    w[3, 3] = np.inf
    assert np.all(stroke_intensity(w) == 0)
    with pytest.raises(ValueError, match="style"):
        stroke_intensity(np.zeros((4, 4)), "chebyshev")
    with pytest.raises(ValueError, match="width"):
        stroke_intensity(np.zeros((4, 4, 2)))


def test_strokes_by_depth():
    lines = np.zeros((20, 40), bool)
    lines[10, 5:35] = True
    depth = np.tile(np.linspace(2.0, 4.0, 40), (20, 1))
    I = strokes(lines, depth, a=3.0, b=1.0, d_range=(2.0, 4.0))
    # near end (left) draws a wider stroke than the far end (right)
    assert I[8, 7] > 0 and I[8, 32] == 0
    # constant width needs no depth; d_max = d_min is defined
    Ic = strokes(lines, a=2.0)
    assert np.all(Ic[10, 5:35] == 1.0) and Ic[11, 20] == 1.0 and Ic[12, 20] == 0.0
    Id = strokes(lines, np.full((20, 40), 3.0), a=1.0, b=3.0)
    np.testing.assert_allclose(Id, strokes(lines, a=1.0))
    with pytest.raises(ValueError, match="depth"):
        strokes(lines, a=1.0, b=2.0)
