"""The interface every frame source has (video, images, cameras, streams, bags): one module below
both ``sources`` and ``bags``, so that a bag is a FrameSource like the rest."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

__all__ = ["FrameSource"]


class FrameSource:
    """Base: iterate for frames; ``len()`` is the frame count where known (else 0).

    ``bad_frames`` counts frames that could not be decoded and were skipped (a run goes on).
    """

    live = False
    dropped = 0
    bad_frames = 0

    def __iter__(self) -> Iterator[tuple[int, float, np.ndarray]]:  # pragma: no cover - interface
        raise NotImplementedError

    def __len__(self) -> int:
        return 0

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
