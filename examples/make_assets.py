"""Draw the example assets: star.png (a five-pointed star, Pillow) and ring.csv (a seeded ring of points).

Run from anywhere: ``python examples/make_assets.py``; the files go next to this script.
"""

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

HERE = Path(__file__).resolve().parent


def star_png(path: Path, size: int = 64) -> Path:
    """A black five-pointed star on white, ``size`` x ``size`` pixels, one point up."""
    c, r_out, r_in = size / 2, 0.47 * size, 0.19 * size
    ang = np.pi / 2 + np.arange(10) * np.pi / 5
    rad = np.where(np.arange(10) % 2 == 0, r_out, r_in)
    # Image rows grow downwards: y flips.
    pts = [(float(c + r * np.cos(a)), float(c - r * np.sin(a))) for r, a in zip(rad, ang)]
    im = Image.new("L", (size, size), 255)
    ImageDraw.Draw(im).polygon(pts, fill=0)
    im.save(path, optimize=True)
    return path


def ring_csv(path: Path, n: int = 400, seed: int = 0) -> Path:
    """``n`` points uniform on the annulus 0.7 <= |x - (0, 1)| <= 1 (seeded), as CSV x,y."""
    rng = np.random.default_rng(seed)
    rho = np.sqrt(rng.uniform(0.7**2, 1.0, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    pts = np.column_stack([rho * np.cos(phi), 1.0 + rho * np.sin(phi)])
    np.savetxt(path, pts, delimiter=",", header="x,y", comments="", fmt="%.6f")
    return path


if __name__ == "__main__":
    print(star_png(HERE / "star.png"))
    print(ring_csv(HERE / "ring.csv"))
