"""Stage 1c: undoing a straight motion blur, when nothing decodes in a frame smeared along one line.

A camera moving (or turning) during the exposure smears the frame along one direction by a
line kernel of some length (15-45 px on ``bench --hard --severe``). With the kernel known, a
Wiener filter restores the tag's edges well enough for libapriltag: on 40 such frames it
decoded 40 after the filter with the true kernel, 13 before. The kernel is estimated from the
frame itself (blind), in two steps:

1. direction: the blur removes gradients along the motion, so the gradients' structure tensor
   has its smaller eigenvector along it (each 64 px tile's tensor over its trace, summed: one
   vote a tile, so that a sharp bar in front of the smear does not turn it); the coherence
   (l1 - l2) / (l1 + l2) of the tensor summed over the frame says how one-sided the gradients are;
2. length: along the motion, the derivative of a frame blurred by a box of length L is the
   frame's own step at x minus the one at x - L, divided by L: its spectrum is the frame's
   times a comb with zeros every 1/L, so the cepstrum (the spectrum of the log spectrum,
   averaged over the rows) has a dip at L. The deepest dips (``candidates`` of them) are tried.
   On the severe bench's motion-blur frames (seed 100) this put the length within 1 px of the
   truth on 16 of 20 (the cepstrum of the frame itself 14, the derivative's autocorrelation
   10); with glare, occlusion, a partial view 12, 6 and 10 of 20; under low contrast 0.

The detector runs it last (``DetectorConfig.deblur_retry``, on by default): only on a frame
that every stage left without a good pose; a restored copy that decodes is then detected again
from the start, and where none decodes, the first one tried is, for the CNN and the cell reads
(``deblur_undecoded_pass``; docs/detector.md, "Undoing motion blur"; run first, on every frame
where nothing decoded, it made the median severe frame 1.8x slower).
"""

from __future__ import annotations

import numpy as np

from nestedtag.scene.degrade import motion_blur_kernel

__all__ = ["estimate_motion_blur", "gradient_coherence", "wiener_deblur"]

_MIN_LAG, _MAX_LAG = 8, 70  # blur lengths looked for, px
_MIN_SIDE = 160  # px: the cepstrum is read from the middle half of the frame, 2 lags a sample
_TILE_PX = 64  # the direction's tiles (_tile_tensor); chosen on seed 100 (16: worse than the
# whole frame, 64-180 alike)


def _products(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The products of a float32 frame's Sobel gradients: (x x, x y, y y), per pixel."""
    import cv2

    ix, iy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    return ix * ix, ix * iy, iy * iy


def _structure_tensor(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """(2, 2) mean structure tensor of the gradients' products (``_products``)."""
    return np.array([[np.mean(xx), np.mean(xy)], [np.mean(xy), np.mean(yy)]])


def _tile_tensor(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """(2, 2) sum over tiles of _TILE_PX of each tile's structure tensor over its trace: every
    tile one vote on the direction. Summed over the frame instead, the sharp edges of a bar in
    front of the smeared scene outweigh the smear and turn the direction towards the bar's
    (severe seed 100, motion blur + occlusion: within 5 deg of the truth on 6 of 40 frames,
    with 64 px tiles 26; motion blur alone 19 -> 27, + glare 15 -> 19, + partial 18 -> 26). The
    tiles are summed as whole blocks (1.4 ms at 720p): resized to one pixel a tile (INTER_AREA
    at a fractional factor) they had cost 11 ms."""
    h, w = xx.shape
    n, m = max(1, h // _TILE_PX), max(1, w // _TILE_PX)
    th, tw = h // n, w // m  # whole tiles (the frame's last rows and columns left out)

    def tiles(p):  # each tile's sum
        return p[:n * th, :m * tw].reshape(n, th, m, tw).sum(axis=(1, 3))

    a, b, c = tiles(xx), tiles(xy), tiles(yy)
    trace = np.maximum(a + c, 1e-6)
    return np.array([[np.sum(a / trace), np.sum(b / trace)], [np.sum(b / trace), np.sum(c / trace)]])


def _coherence(w: np.ndarray) -> float:
    """(l1 - l2) / (l1 + l2) of a structure tensor's eigenvalues (ascending)."""
    return float((w[1] - w[0]) / max(w[1] + w[0], 1e-9))


def gradient_coherence(gray: np.ndarray) -> float:
    """How one-sided the frame's gradients are, in [0, 1] (step 1 below, without the length):
    a frame smeared along one direction scores high. Video tracking compares it with the
    decoded frame's (pipeline.py, _TRACK_MAX_COHERENCE_GAIN)."""
    import cv2

    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    return _coherence(np.linalg.eigvalsh(_structure_tensor(*_products(g))))


def estimate_motion_blur(gray: np.ndarray, candidates: int = 2,
                         min_coherence: float = 0.0) -> tuple[list[int], float, float]:
    """(lengths px, strongest first; angle deg as for ``scene.degrade.motion_blur_kernel``,
    counter-clockwise on screen from the x axis; coherence in [0, 1])
    of the straight motion blur that best explains the frame. No lengths when the frame's
    derivative shows no dip in 8-70 px, or when the coherence is under ``min_coherence`` (then
    they are not looked for: the direction costs 12 ms at 720p here, the length 8 more); none,
    and coherence 0, for a frame under 160 px a side."""
    import cv2

    if min(gray.shape[:2]) < _MIN_SIDE:
        return [], 0.0, 0.0
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    products = _products(g)  # computed once: the coherence and the direction both read them
    coherence = _coherence(np.linalg.eigvalsh(_structure_tensor(*products)))
    _, v = np.linalg.eigh(_tile_tensor(*products))  # ascending: v[:, 0] along the motion
    screen = float(np.degrees(np.arctan2(v[1, 0], v[0, 0])) % 180)  # clockwise on screen (y down)
    if coherence < min_coherence:
        return [], (180.0 - screen) % 180.0, coherence
    h, wd = g.shape
    # turn the frame so the motion runs along x, then the derivative along x, row by row
    r = cv2.warpAffine(g, cv2.getRotationMatrix2D((wd / 2, h / 2), screen, 1.0), (wd, h))
    d = np.diff(r[h // 4:3 * h // 4, wd // 4:3 * wd // 4], axis=1) * np.hanning(wd // 2 - 1).astype(np.float32)
    spec = cv2.dft(d, flags=cv2.DFT_ROWS | cv2.DFT_COMPLEX_OUTPUT)  # each row's spectrum (float32)
    logp = np.log(spec[..., 0] ** 2 + spec[..., 1] ** 2 + 1e-3).mean(axis=0)
    cep = np.fft.irfft(logp[: d.shape[1] // 2 + 1] - logp.mean())[:_MAX_LAG + 1]
    lags = np.arange(_MIN_LAG, _MAX_LAG)
    dips = [int(s) for s in lags if cep[s] < cep[s - 1] and cep[s] <= cep[s + 1]]
    dips.sort(key=lambda s: cep[s])
    return dips[:candidates], (180.0 - screen) % 180.0, coherence


def wiener_deblur(gray: np.ndarray, length: int, angle_deg: float, nsr: float = 0.01) -> np.ndarray:
    """The frame through a Wiener filter for a line kernel (``motion_blur_kernel``) of this
    length and angle: uint8.
    nsr: the noise-to-signal power ratio it assumes (0.003-0.01 decoded 40 of 40 true-kernel
    frames, 0.03 35)."""
    import cv2

    h, w = gray.shape
    k = motion_blur_kernel(int(length), angle_deg)
    n = k.shape[0]
    # padded to sizes the DFT is fast at, the frame's edge replicated (less wrap-around ringing)
    H, W = cv2.getOptimalDFTSize(h + n), cv2.getOptimalDFTSize(w + n)
    f = cv2.copyMakeBorder(gray.astype(np.float32), 0, H - h, 0, W - w, cv2.BORDER_REPLICATE)
    K = np.zeros((H, W), np.float32)
    K[:n, :n] = k
    K = np.roll(K, (-(n // 2), -(n // 2)), axis=(0, 1))  # centred on the origin: no shift
    F = cv2.dft(f, flags=cv2.DFT_COMPLEX_OUTPUT)
    Kf = cv2.dft(K, flags=cv2.DFT_COMPLEX_OUTPUT)
    G = cv2.mulSpectrums(F, Kf, 0, conjB=True) / ((Kf[..., 0] ** 2 + Kf[..., 1] ** 2)[..., None] + nsr)
    out = cv2.idft(G, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)[:h, :w]
    return np.clip(np.round(out), 0, 255).astype(np.uint8)
