"""Stage 1c: undoing a straight motion blur, when nothing decodes in a frame smeared along one line.

A camera moving (or turning) during the exposure smears the frame along one direction by a line
kernel of some length (15-45 px on ``bench --hard --severe``). With the kernel known, a Wiener
filter restores the tag's edges well enough for libapriltag: on 40 such frames it decoded 40
after the filter with the true kernel, 13 before. The kernel is estimated from the frame itself
(blind), from its 2D cepstrum (the inverse transform of the log power spectrum, averaged over
192 px tiles): a line kernel of length L at angle a puts zeros across the motion every 1/L in
the spectrum, so the cepstrum dips at the lag (L cos a, -L sin a), direction and length in one
look; the deepest dips (``candidates`` of them) are tried. On 200 frames of severe seed 100 (40
each of motion blur alone, with occlusion, glare, a partial view, low contrast) it put the
kernel within 1 px and 5 deg of the truth on 39 / 39 / 40 / 40 / 2, where the estimate before it
(direction from the gradients' structure tensor, then length from the cepstrum of the derivative
along it, rows averaged) did on 24 / 15 / 24 / 28 / 5: a sharp bar or glare blob on top of the
smear turned the tensor's direction, while in the log spectrum averaged over the frame's tiles
the kernel's zeros still show (the bar crosses few tiles). The coherence of the gradients'
structure tensor gates the stage (below the gate no blur is looked for). The old two-step
estimate stays for the denoised copy of a foggy frame (``faint``), whose high frequencies the
denoising removed: there it found 7 of those 40 low contrast blurs within 2 px and 10 deg, the
2D cepstrum (band-limited or not) 3 or fewer. Beside it, a foggy frame's blur is searched for
(``faint_blurs``): a grid of kernels, each judged by how two-toned (black and white) the
window of the frame with the strongest gradients is once restored; 28 of those 40 kernels.

Before the filter, edges the blur cannot have made (a sharp bar or clipped glare blob in front of
the smear, which the filter would turn into stripes) are smeared by the kernel
(``sharp_edges_tapered``).

The detector runs it last (``DetectorConfig.deblur_retry``, on by default): only on a frame
that every stage left without a good pose; a restored copy that decodes is then detected again
from the start, and where none decodes, the first one tried is, for the CNN and the cell reads
(``deblur_undecoded_pass``; docs/detector.md, "Undoing motion blur"; run first, on every frame
where nothing decoded, it made the median severe frame 1.8x slower).
"""

from __future__ import annotations

import numpy as np

from nestedtag.scene.degrade import motion_blur_kernel

__all__ = ["estimate_motion_blur", "faint_blurs", "gradient_coherence", "same_blur", "sharp_edges_tapered",
           "wiener_deblur"]

_MIN_LAG, _MAX_LAG = 8, 70  # blur lengths looked for, px
_MIN_SIDE = 160  # px: the smallest frame read (the 2D cepstrum's tiles are at least this; the faint
# frame's row cepstrum reads the middle half, 2 lags a sample)
_CEP_TILE = 192  # px: the 2D cepstrum's tiles (_cepstrum_blurs); 128-256 alike on seed 100
# a faint frame's blur searched (faint_blurs), each value chosen on seed 100's 40 low contrast + motion
# blur frames on its prototype (kernels within 1 px and 5 deg / 2 px and 10 deg of the truth; the
# search as it is: 17 / 28):
_FAINT_ROI = 256  # px: the window searched (denoised at 4 px: 192 gave 10 / 15, 256 7 / 20)
_FAINT_SIGMA = 3.0  # px: its denoising (2: 19 / 24, 2.5: 20 / 26, 3: 18 / 26, 4 as the foggy try's copy: 7 / 20)
_FAINT_NSR = 0.05  # the Wiener filter's noise-to-signal ratio while searching (0.02 and 0.1 no better)
_FAINT_LENGTHS = range(15, 47, 4)  # the coarse grid's lengths (px; the fine one goes 2 px further)
_FAINT_ANGLE_STEP = 6  # deg, the coarse grid's
_FAINT_MIN_STANDOUT = 2.5  # the strongest window's gradient energy over the median window's, at least:
# open water 1.6-2.4 (20 frames, with and without fog), low contrast + motion blur frames 1.8-34
# (10 % under 2.5, seed 9425), foggy clutter 3.3-33
_FAINT_TOPS = 2  # the coarse grid's best distinct kernels searched finely (3 and 4: no more found)
_TILE_PX = 64  # a faint frame's direction tiles (_tile_tensor); chosen on seed 100 (16: worse than
# the whole frame, 64-180 alike)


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


def _cepstrum_blurs(g: np.ndarray, candidates: int) -> list[tuple[int, float]]:
    """[(length px, angle deg)] of the deepest dips of the frame's 2D cepstrum (the inverse
    transform of its log power spectrum, averaged over _CEP_TILE px tiles that overlap by
    half), at lags _MIN_LAG-_MAX_LAG px. A line kernel of length L at angle a multiplies the
    spectrum by a sinc whose zeros run across the motion every 1/L, so the log spectrum is
    periodic along the motion and the cepstrum dips at the lag (L cos a, -L sin a) on screen:
    direction and length in one look (the textbook blind estimate of a straight blur)."""
    import cv2

    T = _CEP_TILE if min(g.shape) >= _CEP_TILE else _MIN_SIDE
    win = np.outer(np.hanning(T), np.hanning(T)).astype(np.float32)
    h, w = g.shape
    logp = np.zeros((T, T // 2 + 1), np.float32)  # the half spectrum a real tile's is (rfft2's)
    n = 0
    for y in range(0, h - T + 1, T // 2):
        for x in range(0, w - T + 1, T // 2):
            t = g[y:y + T, x:x + T]
            f = cv2.dft((t - t.mean()) * win, flags=cv2.DFT_COMPLEX_OUTPUT)[:, :T // 2 + 1]
            m = cv2.magnitude(f[..., 0], f[..., 1])
            logp += cv2.log(m * m + 1e-3)
            n += 1
    logp /= n
    cep = np.fft.fftshift(np.fft.irfft2(logp - logp.mean(), s=(T, T)))
    yy, xx = np.mgrid[-(T // 2):T - T // 2, -(T // 2):T - T // 2]
    r = np.hypot(xx, yy)
    search = np.where((r >= _MIN_LAG) & (r <= _MAX_LAG) & (yy >= 0), cep, np.inf)  # symmetric: half
    out = []
    for _ in range(candidates):
        i, j = np.unravel_index(np.argmin(search), search.shape)
        if not np.isfinite(search[i, j]):
            break
        # the dip's centre to a fraction of a lag, a parabola each way (lags <= _MAX_LAG < T / 2 - 1:
        # its neighbours are in the array)
        dy = float(yy[i, j]) + _vertex(*cep[i - 1:i + 2, j])
        dx = float(xx[i, j]) + _vertex(*cep[i, j - 1:j + 2])
        out.append((int(round(np.hypot(dx, dy))), float((180.0 - np.degrees(np.arctan2(dy, dx))) % 180.0)))
        search[max(0, i - 3):i + 4, max(0, j - 3):j + 4] = np.inf  # the next dip elsewhere
    return out


def _vertex(a: float, b: float, c: float) -> float:
    """Offset in [-0.5, 0.5] of the minimum of the parabola through (-1, a), (0, b), (1, c)."""
    den = a - 2 * b + c
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den > 0 else 0.0


def estimate_motion_blur(gray: np.ndarray, candidates: int = 2, min_coherence: float = 0.0,
                         faint: bool = False) -> tuple[list[tuple[int, float]], float]:
    """([(length px, angle deg)] strongest first, the angle as for
    ``scene.degrade.motion_blur_kernel``: counter-clockwise on screen from the x axis;
    coherence in [0, 1]) of the straight motion blur that best explains the frame. None
    when the coherence is under ``min_coherence`` (then they are not looked for: the
    gradients cost about 20 ms at 720p here, the 2D cepstrum about 16 more); none, and coherence 0,
    for a frame under 160 px a side. faint: a denoised copy of a foggy frame, read by direction
    then length (``_row_cepstrum_blurs``) rather than by the 2D cepstrum (``_cepstrum_blurs``)."""
    import cv2

    if min(gray.shape[:2]) < _MIN_SIDE:
        return [], 0.0
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    products = _products(g)  # computed once: the coherence and a faint frame's direction read them
    coherence = _coherence(np.linalg.eigvalsh(_structure_tensor(*products)))
    if coherence < min_coherence:
        return [], coherence
    if not faint:
        return _cepstrum_blurs(gray.astype(np.float32), candidates), coherence
    return _row_cepstrum_blurs(g, products, candidates), coherence


def _row_cepstrum_blurs(g: np.ndarray, products, candidates: int) -> list[tuple[int, float]]:
    """A faint frame's blur in two steps (the estimate before the 2D cepstrum, kept where that one
    fails: on a denoised foggy copy, whose high frequencies the denoising removed, it found 7 of 40
    blurs of seed 100's low contrast + motion blur frames, the 2D cepstrum 2-3):

    1. direction: the blur removes gradients along the motion, so the gradients' structure tensor
       has its smaller eigenvector along it (each 64 px tile's tensor over its trace, summed: one
       vote a tile, so that a sharp bar in front of the smear does not turn it);
    2. length: along the motion, the derivative of a frame blurred by a box of length L is the
       frame's own step at x minus the one at x - L, divided by L: its spectrum is the frame's
       times a comb with zeros every 1/L, so the cepstrum (averaged over the rows) dips at L."""
    import cv2

    _, v = np.linalg.eigh(_tile_tensor(*products))  # ascending: v[:, 0] along the motion
    screen = float(np.degrees(np.arctan2(v[1, 0], v[0, 0])) % 180)  # clockwise on screen (y down)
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
    angle = (180.0 - screen) % 180.0
    return [(n, angle) for n in dips[:candidates]]


def faint_blurs(gray: np.ndarray, candidates: int = 2) -> list[tuple[int, float]]:
    """[(length px, angle deg)] of a foggy frame's straight blur, best first, by search: the
    kernels of a grid, each tried on the window of the frame where the gradients are strongest
    (the pad, most likely), judged by how two-toned the window is once restored.

    At 3-10 % contrast under sensor noise the blur leaves too little in the spectrum for the
    cepstra to read (``estimate_motion_blur``), and the gradients' structure tensor on a tag
    points along the tag's own edges, not the motion. A printed tag is black and white: restored
    with the right kernel its window has two grey levels again, with a wrong one the filter's
    ringing and the smear spread them. Two-toned is Otsu's measure (``_two_toned``). The window
    (_FAINT_ROI) is the frame denoised (_FAINT_SIGMA); the grid is coarse on it at half size
    (_FAINT_LENGTHS, every _FAINT_ANGLE_STEP deg), then fine at full size (1 px, 2 deg) around the
    coarse grid's _FAINT_TOPS best distinct kernels: about 135 ms at 720p here.
    On seed 100's 40 low contrast + motion blur frames (severe bench, where it was chosen) it put
    the kernel within 2 px and 10 deg of the truth on 28, within 1 px and 5 deg on 17; the
    two-step estimate for faint frames (``estimate_motion_blur(faint=True)``) on 7 and 2. The
    lengths searched are the severe bench's (13-45 px): a shorter blur is the plain try's."""
    import cv2

    h, w = gray.shape[:2]
    S = min(_FAINT_ROI, h, w) // 2 * 2
    if S < _MIN_SIDE:
        return []
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), _FAINT_SIGMA)
    gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1)
    energy = cv2.boxFilter(gx * gx + gy * gy, -1, (S // 2, S // 2))
    if energy.max() <= _FAINT_MIN_STANDOUT * float(np.median(energy)):
        return []  # no window stands out from the rest (open water, fog, a blank frame): no pad to judge by
    y, x = np.unravel_index(np.argmax(energy), energy.shape)
    x0, y0 = int(np.clip(x - S // 2, 0, w - S)), int(np.clip(y - S // 2, 0, h - S))
    win = g[y0:y0 + S, x0:x0 + S]
    if win.std() < 1.0:
        return []  # under a grey level: nothing there (a black frame; a pad at 3 % contrast varies by 3-4)

    def best(kernels, scores, n, dl, da):  # the n best, each apart from the ones before it
        out = []
        for _, L, a in sorted(((sc, L, a) for sc, (L, a) in zip(scores, kernels)), reverse=True):
            if not any(same_blur((L, a), b, dl, da) for b in out):
                out.append((L, a))
                if len(out) == n:
                    break
        return out

    grid = [(L, float(a)) for L in _FAINT_LENGTHS for a in range(0, 180, _FAINT_ANGLE_STEP)]
    small = cv2.resize(win, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    tops = best(grid, _restored_two_tones(small, [(L / 2, a) for L, a in grid]), _FAINT_TOPS, 4, 9)
    grid = [(L, float(a % 180)) for L0, a0 in tops for L in range(L0 - 2, L0 + 3) for a in np.arange(a0 - 4, a0 + 5, 2)]
    # at full size every other pixel is scored: as good, 4x fewer
    return [(int(L), float(a)) for L, a in best(grid, _restored_two_tones(win, grid, step=2), candidates, 3, 6)]


def same_blur(a: tuple[float, float], b: tuple[float, float], length_px: float, angle_deg: float) -> bool:
    """Whether two blurs (length px, angle deg) are within length_px and angle_deg of each other
    (the angle a line's: modulo 180 deg)."""
    return abs(a[0] - b[0]) <= length_px and abs((a[1] - b[1] + 90) % 180 - 90) <= angle_deg


def _restored_two_tones(win: np.ndarray, kernels, step: int = 1) -> np.ndarray:
    """(k,) how two-toned (``_two_toned``) the square window is restored by each kernel [(length
    px, angle deg)]: a Wiener filter (_FAINT_NSR) through the kernel's spectrum, a line of length
    L along the motion m = (cos a, -sin a) on screen: sinc(L f.m). The window's edge (an eighth a
    side, where the taper and the wrap-around are) is left out, and only every ``step``-th pixel
    scored."""
    n = win.shape[0]
    taper = (np.outer(np.hanning(n), np.hanning(n)) ** 0.25).astype(np.float32)
    F = np.fft.rfft2((win - win.mean()) * taper)  # complex64 (numpy >= 2 keeps the precision)
    fy, fx = np.fft.fftfreq(n).astype(np.float32)[:, None], np.fft.rfftfreq(n).astype(np.float32)[None, :]
    L, a = (np.array(x, np.float32)[:, None, None] for x in zip(*kernels))
    a = np.radians(a)
    K = np.sinc(L * (fx * np.cos(a) - fy * np.sin(a)))  # (k, n, n // 2 + 1)
    restored = np.fft.irfft2(F * (K / (K * K + np.float32(_FAINT_NSR))), s=(n, n))
    m = n // 8
    return _two_toned(restored[:, m:-m:step, m:-m:step].reshape(len(kernels), -1))


def _two_toned(x: np.ndarray) -> np.ndarray:
    """(k,) Otsu's measure of how two-toned each row of values (k, n) is: the best threshold's
    between-class variance over the variance, in [0, 1] (1 for two levels, 0.75 for a uniform
    spread; 64 bins between each row's extremes)."""
    bins = 64
    lo, hi = x.min(axis=1, keepdims=True), x.max(axis=1, keepdims=True)
    span = np.maximum(hi - lo, 1e-9)
    q = np.minimum(((x - lo) * (bins / span)).astype(np.int32), bins - 1)
    hist = np.bincount((q + bins * np.arange(len(x))[:, None]).ravel(), minlength=bins * len(x)).reshape(len(x), bins)
    p = hist / x.shape[1]
    c = lo + (np.arange(bins) + 0.5) * span / bins
    w0, m0 = np.cumsum(p, axis=1), np.cumsum(p * c, axis=1)
    between = (m0[:, -1:] * w0 - m0) ** 2 / np.maximum(w0 * (1 - w0), 1e-12)
    return between[:, :-1].max(axis=1) / np.maximum(x.var(axis=1), 1e-9)


def sharp_edges_tapered(gray: np.ndarray, length: int, angle_deg: float, ratio: float) -> np.ndarray:
    """float32 frame with the edges the blur cannot have made smeared as if it had.

    Something in front of the smear that did not move with the scene (a bar or a landing leg
    fixed to the camera, a glare blob clipped at white) keeps sharp edges, and a Wiener filter
    for the scene's blur turns each into stripes a kernel's length apart, over the tag beside it.
    A frame blurred by a line of length L cannot change faster along the motion than its grey
    range over L a pixel; where it does by more than ``ratio`` times that, within half a kernel's
    length of it along the motion, the frame is replaced by itself blurred once more by the kernel:
    the filter then restores that part as the smeared edge it was, without the stripes.
    In the detector (the kernel as estimated), severe seeds 300 / 301, 100 frames each: motion
    blur + occlusion 73 -> 78 right poses, + glare 77 -> 88, wrong as before (the ratio chosen
    there on a prototype of this function, which gave 79 / 88 at 4: 2 gave 73 / 80, 3 75 on
    occlusion, 6 74 and a wrong pose more, 9 74); fresh seeds
    9301-9303 (all classes, three pads, 300 frames each) +4 / +1 / +4, wrong -1 / -2 / 0."""
    import cv2

    g = gray.astype(np.float32)
    k = motion_blur_kernel(int(length), angle_deg)
    s = cv2.GaussianBlur(g, (0, 0), 1.0)  # against the sensor noise
    a = np.radians(angle_deg)  # the motion on screen: (cos a, -sin a), y down
    along = (cv2.Sobel(s, cv2.CV_32F, 1, 0, ksize=3) * np.cos(a) - cv2.Sobel(s, cv2.CV_32F, 0, 1, ksize=3) * np.sin(a)) / 8
    lo, hi = np.percentile(g[::4, ::4], [1, 99])
    sharp = (np.abs(along) > ratio * max(float(hi - lo), 1.0) / length).astype(np.float32)
    if not sharp.any():
        return g
    # half a kernel's length either way along the motion from a sharp pixel (two on that line: all of it), softened
    weight = cv2.GaussianBlur(np.clip(cv2.filter2D(sharp, -1, k) * (length / 2), 0, 1), (0, 0), 2.0)
    reblurred = cv2.filter2D(g, -1, k, borderType=cv2.BORDER_REPLICATE)
    return g + weight * (reblurred - g)


def wiener_deblur(gray: np.ndarray, length: int, angle_deg: float, nsr: float = 0.01,
                  sharp_ratio: float = 0.0) -> np.ndarray:
    """The frame through a Wiener filter for a line kernel (``motion_blur_kernel``) of this
    length and angle: uint8.
    nsr: the noise-to-signal power ratio it assumes (0.003-0.01 decoded 40 of 40 true-kernel
    frames, 0.03 35).
    sharp_ratio: > 0, edges the blur cannot have made are first smeared by it
    (``sharp_edges_tapered``); 0: the frame as it is."""
    import cv2

    h, w = gray.shape
    k = motion_blur_kernel(int(length), angle_deg)
    n = k.shape[0]
    src = sharp_edges_tapered(gray, length, angle_deg, sharp_ratio) if sharp_ratio > 0 else gray.astype(np.float32)
    # padded to sizes the DFT is fast at, the frame's edge replicated (less wrap-around ringing)
    H, W = cv2.getOptimalDFTSize(h + n), cv2.getOptimalDFTSize(w + n)
    f = cv2.copyMakeBorder(src, 0, H - h, 0, W - w, cv2.BORDER_REPLICATE)
    K = np.zeros((H, W), np.float32)
    K[:n, :n] = k
    K = np.roll(K, (-(n // 2), -(n // 2)), axis=(0, 1))  # centred on the origin: no shift
    F = cv2.dft(f, flags=cv2.DFT_COMPLEX_OUTPUT)
    Kf = cv2.dft(K, flags=cv2.DFT_COMPLEX_OUTPUT)
    G = cv2.mulSpectrums(F, Kf, 0, conjB=True) / ((Kf[..., 0] ** 2 + Kf[..., 1] ** 2)[..., None] + nsr)
    out = cv2.idft(G, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)[:h, :w]
    return np.clip(np.round(out), 0, 255).astype(np.uint8)
