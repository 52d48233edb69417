"""One check for the figure tests: a PNG is a drawn figure, not an empty canvas.

It is decoded by matplotlib (so it is a whole PNG), has the pixel size its figsize and dpi
give (savefig without a tight bounding box), is mostly background with a real share of
ink, and shows the named colours (the data lines, not only axes and text).
"""

import matplotlib.colors as mcolors
import matplotlib.image as mpimg
import numpy as np


def assert_drawn_png(path, *, figsize=None, dpi=None, colours=(), min_pixels=100):
    img = mpimg.imread(str(path))  # (height, width, 3 or 4), floats in [0, 1]
    assert img.ndim == 3 and img.shape[2] in (3, 4), img.shape
    if figsize is not None:
        w, h = figsize
        assert img.shape[:2] == (round(h * dpi), round(w * dpi)), (path, img.shape)
    rgb = np.asarray(img[..., :3], np.float64)
    ink = np.any(rgb < 0.85, axis=-1).mean()  # pixels that are not (near) white
    assert 0.01 < ink < 0.6, (path, ink)  # a blank canvas has 0, a filled one ~1
    assert len(np.unique((rgb * 255).round().astype(np.uint8).reshape(-1, 3), axis=0)) > 30
    for name in colours:  # each drawn in at least min_pixels pixels
        want = np.asarray(mcolors.to_rgb(name))
        n = int(np.sum(np.all(np.abs(rgb - want) < 0.03, axis=-1)))
        assert n >= min_pixels, (path, name, n)
    return img
