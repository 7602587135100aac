"""ctypes binding to Debian's libapriltag 3.3 (``libapriltag3``), tagCustom48h12 only.

Why ctypes and not the ``apriltag``/``pupil-apriltags`` wheels: Debian ships the
reference C library, and binding it directly keeps one source of truth for the
decoder that the pad generator, the tests and the benchmark all compare against.

The struct layouts below mirror ``/usr/include/apriltag/apriltag.h`` 3.3.0
exactly; ``tests/test_apriltag.py`` compiles a small C program against the
installed headers and compares every ``sizeof`` and field offset.

Pixel convention: OpenCV's, pixel centres at integer coordinates. libapriltag
puts pixel centres at +0.5; :meth:`AprilTagDetector.detect` subtracts that half
pixel once, here, so every corner in nestedtag is in OpenCV's convention.

Corner order of a detection (libapriltag's own): the corners wrap
counter-clockwise *in the image* (x right, y down) starting at the tag's
bottom-left as printed: ``corners[0]`` bottom-left, ``[1]`` bottom-right,
``[2]`` top-right, ``[3]`` top-left. In the pad frame P (x right, y up) these are
``(-s/2,-s/2), (s/2,-s/2), (s/2,s/2), (-s/2,s/2)`` for a tag of size ``s``;
:mod:`nestedtag.pad` builds object points in this order.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import threading
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, ImageError, NestedtagError

__all__ = [
    "AprilTagDetector",
    "AprilTagLibraryError",
    "Detection",
    "DetectorParams",
    "Family",
    "load_family",
    "tag_image",
]

LIBRARY_SONAME = "libapriltag.so.3"
UTILS_SONAME = "libapriltag-utils.so.3"  # image_u8_* live here; same Debian package
FAMILY_NAME = "tagCustom48h12"
INSTALL_HINT = "sudo apt-get install libapriltag3"


class AprilTagLibraryError(NestedtagError, ImportError):
    """libapriltag is missing or is not the expected version."""


# --- struct layouts (apriltag.h, common/image_types.h, common/zarray.h, common/matd.h)


class _ApriltagFamily(ctypes.Structure):
    _fields_ = [
        ("ncodes", ctypes.c_uint32),
        ("codes", ctypes.POINTER(ctypes.c_uint64)),
        ("width_at_border", ctypes.c_int),
        ("total_width", ctypes.c_int),
        ("reversed_border", ctypes.c_bool),
        ("nbits", ctypes.c_uint32),
        ("bit_x", ctypes.POINTER(ctypes.c_uint32)),
        ("bit_y", ctypes.POINTER(ctypes.c_uint32)),
        ("h", ctypes.c_uint32),
        ("name", ctypes.c_char_p),
        ("impl", ctypes.c_void_p),
    ]


class _QuadThreshParams(ctypes.Structure):
    _fields_ = [
        ("min_cluster_pixels", ctypes.c_int),
        ("max_nmaxima", ctypes.c_int),
        ("critical_rad", ctypes.c_float),
        ("cos_critical_rad", ctypes.c_float),
        ("max_line_fit_mse", ctypes.c_float),
        ("min_white_black_diff", ctypes.c_int),
        ("deglitch", ctypes.c_int),
    ]


class _PthreadMutex(ctypes.Union):
    # glibc x86_64/aarch64: 40 bytes, 8-byte aligned. Checked against the header in tests.
    _fields_ = [("_size", ctypes.c_char * 40), ("_align", ctypes.c_long)]


class _ApriltagDetector(ctypes.Structure):
    _fields_ = [
        ("nthreads", ctypes.c_int),
        ("quad_decimate", ctypes.c_float),
        ("quad_sigma", ctypes.c_float),
        ("refine_edges", ctypes.c_bool),
        ("decode_sharpening", ctypes.c_double),
        ("debug", ctypes.c_bool),
        ("qtp", _QuadThreshParams),
        ("tp", ctypes.c_void_p),
        ("nedges", ctypes.c_uint32),
        ("nsegments", ctypes.c_uint32),
        ("nquads", ctypes.c_uint32),
        ("tag_families", ctypes.c_void_p),
        ("wp", ctypes.c_void_p),
        ("mutex", _PthreadMutex),
    ]


class _Matd(ctypes.Structure):
    _fields_ = [("nrows", ctypes.c_uint), ("ncols", ctypes.c_uint)]  # double data[] follows


class _ApriltagDetection(ctypes.Structure):
    _fields_ = [
        ("family", ctypes.POINTER(_ApriltagFamily)),
        ("id", ctypes.c_int),
        ("hamming", ctypes.c_int),
        ("decision_margin", ctypes.c_float),
        ("H", ctypes.POINTER(_Matd)),
        ("c", ctypes.c_double * 2),
        ("p", (ctypes.c_double * 2) * 4),
    ]


class _Zarray(ctypes.Structure):
    _fields_ = [
        ("el_sz", ctypes.c_size_t),
        ("size", ctypes.c_int),
        ("alloc", ctypes.c_int),
        ("data", ctypes.c_void_p),
    ]


class _ImageU8(ctypes.Structure):
    _fields_ = [
        ("width", ctypes.c_int32),
        ("height", ctypes.c_int32),
        ("stride", ctypes.c_int32),
        ("buf", ctypes.POINTER(ctypes.c_uint8)),
    ]


STRUCTS = {
    "apriltag_family": _ApriltagFamily,
    "apriltag_quad_thresh_params": _QuadThreshParams,
    "apriltag_detector": _ApriltagDetector,
    "apriltag_detection": _ApriltagDetection,
    "zarray": _Zarray,
    "image_u8": _ImageU8,
}
"""C struct name -> ctypes mirror; the layout test iterates over this."""

_lib = None
_lib_lock = threading.Lock()


def _load_library() -> ctypes.CDLL:
    global _lib
    with _lib_lock:
        if _lib is not None:
            return _lib
        try:
            lib = ctypes.CDLL(LIBRARY_SONAME)
        except OSError:
            found = ctypes.util.find_library("apriltag")
            if found is None:
                raise AprilTagLibraryError(
                    f"{LIBRARY_SONAME} (libapriltag 3) is not installed; "
                    f"install it with: {INSTALL_HINT}"
                ) from None
            lib = ctypes.CDLL(found)
        try:
            lib.tagCustom48h12_create  # noqa: B018 - raises AttributeError when missing
        except AttributeError:
            raise AprilTagLibraryError(
                f"the loaded libapriltag has no tagCustom48h12 family; "
                f"install libapriltag 3.x with: {INSTALL_HINT}"
            ) from None
        P = ctypes.POINTER
        lib.tagCustom48h12_create.restype = P(_ApriltagFamily)
        lib.tagCustom48h12_destroy.argtypes = [P(_ApriltagFamily)]
        lib.apriltag_detector_create.restype = P(_ApriltagDetector)
        lib.apriltag_detector_destroy.argtypes = [P(_ApriltagDetector)]
        lib.apriltag_detector_add_family_bits.argtypes = [
            P(_ApriltagDetector), P(_ApriltagFamily), ctypes.c_int]
        lib.apriltag_detector_detect.argtypes = [P(_ApriltagDetector), P(_ImageU8)]
        lib.apriltag_detector_detect.restype = P(_Zarray)
        lib.apriltag_detections_destroy.argtypes = [P(_Zarray)]
        lib.apriltag_to_image.argtypes = [P(_ApriltagFamily), ctypes.c_int]
        lib.apriltag_to_image.restype = P(_ImageU8)
        try:
            utils = ctypes.CDLL(UTILS_SONAME)
        except OSError:
            raise AprilTagLibraryError(
                f"{UTILS_SONAME} is missing (it ships with libapriltag3); "
                f"install it with: {INSTALL_HINT}"
            ) from None
        utils.image_u8_destroy.argtypes = [P(_ImageU8)]
        lib.image_u8_destroy = utils.image_u8_destroy
        lib._utils = utils
        _lib = lib
        return lib


# --- the family


@dataclass(frozen=True)
class Family:
    """The tag family's code book and bit layout, copied out of libapriltag.

    bit_x, bit_y : (nbits,) int, cell of each code bit relative to the border's
        first cell (may be negative: tagCustom48h12 has data outside its border).
    """

    name: str
    codes: tuple[int, ...]
    nbits: int
    bit_x: tuple[int, ...]
    bit_y: tuple[int, ...]
    width_at_border: int
    total_width: int
    reversed_border: bool
    min_hamming: int

    @property
    def ncodes(self) -> int:
        return len(self.codes)


_family_cache: Family | None = None


def load_family() -> Family:
    """Return tagCustom48h12 as a :class:`Family` (loads libapriltag once)."""
    global _family_cache
    if _family_cache is None:
        lib = _load_library()
        fam_p = lib.tagCustom48h12_create()
        f = fam_p.contents
        try:
            _family_cache = Family(
                name=f.name.decode(),
                codes=tuple(f.codes[i] for i in range(f.ncodes)),
                nbits=int(f.nbits),
                # declared uint32_t but holding small negative ints (data outside the border)
                bit_x=tuple(ctypes.c_int32(f.bit_x[i]).value for i in range(f.nbits)),
                bit_y=tuple(ctypes.c_int32(f.bit_y[i]).value for i in range(f.nbits)),
                width_at_border=int(f.width_at_border),
                total_width=int(f.total_width),
                reversed_border=bool(f.reversed_border),
                min_hamming=int(f.h),
            )
        finally:
            lib.tagCustom48h12_destroy(fam_p)
    return _family_cache


def tag_image(tag_id: int) -> np.ndarray:
    """libapriltag's own ``apriltag_to_image``: (total_width, total_width) uint8, 0 or 255."""
    fam = load_family()
    if not 0 <= tag_id < fam.ncodes:
        raise ConfigError(f"tag id {tag_id} is outside {fam.name}'s range 0..{fam.ncodes - 1}")
    lib = _load_library()
    fam_p = lib.tagCustom48h12_create()
    try:
        im_p = lib.apriltag_to_image(fam_p, tag_id)
        im = im_p.contents
        flat = np.ctypeslib.as_array(im.buf, shape=(im.height * im.stride,))
        out = flat.reshape(im.height, im.stride)[:, : im.width].copy()
        lib.image_u8_destroy(im_p)
    finally:
        lib.tagCustom48h12_destroy(fam_p)
    return out


# --- detection


@dataclass(frozen=True)
class DetectorParams:
    """libapriltag detector settings (field names as in ``apriltag_detector_t``).

    max_hamming: bits corrected when decoding. Default 1 on purpose: with 2,
        libapriltag builds a quick-decode table for tagCustom48h12 that takes
        about 4.5 GB and 8 s to set up (measured figures in docs/apriltag.md).
    min_white_black_diff: local contrast (grey levels) below which libapriltag skips a
        region before segmenting it (``qtp.min_white_black_diff``); 5 is libapriltag's
        default, kept here so the plain detector is the benchmark's raw peer. The
        :class:`~nestedtag.detect.Detector` raises it to 30 (see docs/detector.md).
    """

    quad_decimate: float = 2.0
    quad_sigma: float = 0.0
    nthreads: int = 1
    refine_edges: bool = True
    decode_sharpening: float = 0.25
    max_hamming: int = 1
    min_white_black_diff: int = 5

    def __post_init__(self) -> None:
        if not self.quad_decimate >= 1.0:
            raise ConfigError(f"quad_decimate must be >= 1 (1 = full resolution), got {self.quad_decimate}")
        if self.quad_decimate != 1.5 and self.quad_decimate != int(self.quad_decimate):
            # libapriltag decimates by the whole part but scales the quads back by the value given
            # (image_u8_decimate; apriltag.c), so 2.5 would misplace every corner
            raise ConfigError(f"quad_decimate must be a whole number or 1.5 (libapriltag's only other "
                              f"case), got {self.quad_decimate}")
        if self.quad_sigma < 0:
            raise ConfigError(f"quad_sigma must be >= 0 (0 = no blur), got {self.quad_sigma}")
        if self.nthreads < 1:
            raise ConfigError(f"nthreads must be >= 1, got {self.nthreads}")
        if self.decode_sharpening < 0:
            raise ConfigError(f"decode_sharpening must be >= 0, got {self.decode_sharpening}")
        if not 0 <= self.min_white_black_diff <= 255:
            raise ConfigError(f"min_white_black_diff must be in 0..255 grey levels, got {self.min_white_black_diff}")
        if self.max_hamming not in (0, 1, 2, 3):
            raise ConfigError(
                f"max_hamming must be 0, 1, 2 or 3, got {self.max_hamming}; "
                "1 is the default, 2 costs about 4.5 GB of memory"
            )


@dataclass(frozen=True)
class Detection:
    """One decoded tag.

    corners : (4, 2) float pixels, order bottom-left, bottom-right, top-right,
        top-left of the tag as printed (counter-clockwise in the image).
    center : (2,) float pixels.
    homography : (3, 3) maps tag coordinates in [-1, 1]^2 (x right, y down as
        printed) to pixels.
    """

    id: int
    hamming: int
    decision_margin: float
    corners: np.ndarray
    center: np.ndarray
    homography: np.ndarray


def as_gray_u8(image: np.ndarray) -> np.ndarray:
    """Gray, BGR or BGRA uint8 (any strides) -> C-contiguous (H, W) uint8.

    Raises ImageError (a ValueError) for anything else, naming what came and what is accepted.
    """
    import cv2  # local: cv2 import is slow and only needed here

    if not isinstance(image, np.ndarray):
        raise TypeError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageError(
            f"image must be uint8, got {image.dtype}; convert with "
            "np.clip(img * 255, 0, 255).astype(np.uint8) for [0, 1] floats"
        )
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGRA2GRAY)
    elif image.ndim != 2:
        raise ImageError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got shape {image.shape}")
    if image.shape[0] < 8 or image.shape[1] < 8:
        raise ImageError(f"image is too small to hold a tag: shape {image.shape}, need at least 8x8")
    return np.ascontiguousarray(image)


_HALF_PIXEL = 0.5
_SHIFT_HALF_PIXEL = np.array([[1.0, 0.0, -_HALF_PIXEL], [0.0, 1.0, -_HALF_PIXEL], [0.0, 0.0, 1.0]])


class AprilTagDetector:
    """Owns one libapriltag detector with tagCustom48h12; not thread-safe (one per thread).

    >>> det = AprilTagDetector()            # doctest: +SKIP
    >>> [d.id for d in det.detect(gray)]    # doctest: +SKIP
    """

    def __init__(self, params: DetectorParams = DetectorParams()) -> None:
        self.params = params
        self._lib = _load_library()
        self._family = self._lib.tagCustom48h12_create()
        self._td = self._lib.apriltag_detector_create()
        td = self._td.contents
        td.quad_decimate = params.quad_decimate
        td.quad_sigma = params.quad_sigma
        td.nthreads = params.nthreads
        td.refine_edges = params.refine_edges
        td.decode_sharpening = params.decode_sharpening
        td.qtp.min_white_black_diff = params.min_white_black_diff
        self._lib.apriltag_detector_add_family_bits(self._td, self._family, params.max_hamming)

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Decode every tagCustom48h12 tag in a gray/BGR/BGRA uint8 image."""
        if self._td is None:
            raise RuntimeError("detector is closed")
        gray = as_gray_u8(image)
        h, w = gray.shape
        im = _ImageU8(w, h, w, gray.ctypes.data_as(ctypes.POINTER(ctypes.c_uint8)))
        zarr_p = self._lib.apriltag_detector_detect(self._td, ctypes.byref(im))
        try:
            z = zarr_p.contents
            ptrs = (ctypes.POINTER(_ApriltagDetection) * z.size).from_address(z.data) if z.size else []
            out = []
            for p in ptrs:
                d = p.contents
                hm = d.H.contents
                data = (ctypes.c_double * (hm.nrows * hm.ncols)).from_address(
                    ctypes.addressof(hm) + ctypes.sizeof(_Matd))
                H = np.array(data[:], dtype=float).reshape(3, 3)
                out.append(Detection(
                    id=int(d.id),
                    hamming=int(d.hamming),
                    decision_margin=float(d.decision_margin),
                    corners=np.array([[d.p[i][0], d.p[i][1]] for i in range(4)]) - _HALF_PIXEL,
                    center=np.array([d.c[0], d.c[1]]) - _HALF_PIXEL,
                    homography=_SHIFT_HALF_PIXEL @ H,
                ))
        finally:
            self._lib.apriltag_detections_destroy(zarr_p)
        return out

    def close(self) -> None:
        if self._td is not None:
            self._lib.apriltag_detector_destroy(self._td)
            self._lib.tagCustom48h12_destroy(self._family)
            self._td = None

    def __enter__(self) -> AprilTagDetector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: the library may be gone
            pass
