"""Corpus-wide frame indices: every stage numbers the corpus's frames clip after clip, and this says which clip
holds a frame (a leaf: the engine, the corpus and the stages after them read it)."""

from __future__ import annotations

import numpy as np


def clip_of_frames(clip_starts, frames=None) -> np.ndarray:
    """The clip index of each corpus-wide frame (clips' first frames ``clip_starts``, plus the total; a clip of no
    frames holds none); without ``frames``, of every frame of the corpus, in order."""
    starts = np.asarray(clip_starts, dtype=np.int64)
    if frames is None:
        return np.repeat(np.arange(len(starts) - 1, dtype=np.int32), np.diff(starts))
    return np.searchsorted(starts, frames, side="right") - 1


__all__ = ["clip_of_frames"]
