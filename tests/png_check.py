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
    # 8-bit channels (PNG's own): the checks below work on integers, fast on large figures
    rgb = (np.asarray(img[..., :3], np.float32) * 255).round().astype(np.int32)
    ink = np.any(rgb < round(0.85 * 255), axis=-1).mean()  # pixels that are not (near) white
    assert 0.01 < ink < 0.6, (path, ink)  # a blank canvas has 0, a filled one ~1
    packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]  # one integer per colour
    assert len(np.unique(packed)) > 30
    for name in colours:  # each drawn in at least min_pixels pixels
        want = np.asarray(mcolors.to_rgb(name)) * 255
        n = int(np.sum(np.all(np.abs(rgb - want) < 0.03 * 255, axis=-1)))
        assert n >= min_pixels, (path, name, n)
    return img
