"""Contact-sheet panels: what each column shows."""
import numpy as np

from npr_mi.data.sheet import COLUMNS, view_panels


def test_panels_of_a_synthetic_view():
    h = w = 8
    img = np.zeros((h, w, 4), np.float32)
    img[2:6, 2:6] = [0.2, 0.2, 0.2, 1.0]
    mask = (img[..., 3] > 0).astype(np.float32)
    gt = {"mask": mask, "albedo": np.full((h, w, 3), 0.5, np.float32) * mask[..., None],
          "depth": np.where(mask > 0, np.linspace(3, 4, w)[None, :], 0).astype(np.float32),
          "normal": np.where(mask[..., None] > 0, [0, 0, 1.0], 0).astype(np.float32),
          "roughness": 0.3 * mask, "silhouette": np.zeros((h, w), bool), "crease": np.zeros((h, w), bool),
          "border": np.zeros((h, w), bool)}
    gt["silhouette"][2, 2:6] = True
    gt["crease"][4, 3] = True
    p = view_panels(img, gt)
    assert tuple(p) == COLUMNS
    for k, v in p.items():
        assert v.shape == (h, w, 3) and np.all((v >= 0) & (v <= 1)), k
    np.testing.assert_allclose(p["rgb"][0, 0], 1.0)  # transparent -> white
    assert p["rgb"][3, 3, 0] < 0.6  # sRGB of 0.2 is ~0.48
    np.testing.assert_allclose(p["normal"][3, 3], [0.5, 0.5, 1.0])
    np.testing.assert_allclose(p["roughness"][3, 3], 0.3)
    np.testing.assert_allclose(p["lines"][2, 3], 0.0)  # silhouette black
    np.testing.assert_allclose(p["lines"][4, 3], [0.85, 0.1, 0.1])  # crease red
    np.testing.assert_allclose(p["lines"][0, 0], 1.0)
    assert not np.allclose(p["depth"][3, 2], p["depth"][3, 5])  # depth varies across the object
    assert set(view_panels(img, None)) == {"rgb"}
