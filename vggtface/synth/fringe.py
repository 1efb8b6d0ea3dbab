"""A fringe of hair over the forehead, in every view of a capture: what a face parser does to it.

A parser's face mask stops at the hair, so where a fringe covers the forehead the mask is cut: in
view i the rows above

    c_i(x) = t_i + s (b_i - t_i) + 4 sin(2 pi x / 60 + phi)      (px)

are no longer face, with t_i, b_i the top and bottom rows of the view's face mask, s the fringe's
share of the face's height and phi a random phase. The hair is the parser's occluder mask: the
same rows (2 px lower, so that hair and face meet), over the face's columns widened by 15 px on
either side. No track reaches the covered forehead, since the tracks keep only the masked pixels.
The synthetic cameras are upright (their roll a few degrees at most), so rows stand for height.
"""

from __future__ import annotations

import numpy as np

WAVE_PX = 4.0
"""Amplitude (px) of the fringe's lower edge."""
WIDEN_PX = 15
"""How far (px) the hair reaches past the face's columns on either side."""


def fringe(mask: np.ndarray, share: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(The face mask [S,S] with the fringe cut out, the hair's occluder mask [S,S]), both float32 in
    [0,1], for a soft face mask [S,S] and the fringe's ``share`` of the face's height (module doc).
    A mask without face pixels is returned as it is, with no hair."""
    m = np.asarray(mask, dtype=np.float32)
    face = m > 0.5
    if not face.any() or share <= 0:
        return m.copy(), np.zeros_like(m)
    rows, cols = np.nonzero(face.any(1))[0], np.nonzero(face.any(0))[0]
    top, bottom = rows[0], rows[-1]
    x = np.arange(m.shape[1])
    cut = top + share * (bottom - top) + WAVE_PX * np.sin(2 * np.pi * x / 60.0 + rng.uniform(0, 2 * np.pi))
    y = np.arange(m.shape[0])[:, None] + 0.5
    below = 1.0 / (1.0 + np.exp(-(y - cut[None])))
    hair = (y < cut[None] + 2.0) & (x[None] >= cols[0] - WIDEN_PX) & (x[None] <= cols[-1] + WIDEN_PX)
    return (m * below).astype(np.float32), hair.astype(np.float32)
