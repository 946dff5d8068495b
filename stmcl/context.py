"""A finished match run, opened once: what graph, snap, synth and view read from a run folder.

The manifest is read and checked when the context opens; the corpus, the cloud spec, the features and
the contact model are derived from it the first time a stage asks, and only once. It sits after match
in the pipeline (it reads what match wrote) and below the stages that use it.
"""

from __future__ import annotations

import os
from functools import cached_property

import numpy as np

from .clouds import make_features, spec_from_description
from .contacts import ContactModel
from .corpus import load_corpus_from_manifest
from .engine.alignment import pairs_from_features, square_from_features
from .errors import RunError
from .run import check_matches_binding, check_recorded, read_graph, read_manifest, read_match_frames, read_matches


class RunContext:
    """RUN's manifest and everything derived from it; see the module docstring."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self.manifest = read_manifest(self.path)

    @classmethod
    def of(cls, run) -> "RunContext":
        """``run`` itself when it is a context already (what it derived is kept), else the folder opened."""
        return run if isinstance(run, cls) else cls(run)

    # --- what the manifest says ---------------------------------------------------------------

    @property
    def fps(self) -> float:
        return float(self.manifest["fps"])

    @property
    def threshold(self) -> float:
        """The match threshold T (squared corpus units, as D)."""
        return float(self.manifest["threshold"]["value"])

    @cached_property
    def clip_names(self) -> list[str]:
        return [c["name"] for c in self.manifest["clips"]]

    @cached_property
    def clip_paths(self) -> list[str]:
        """The corpus's BVH files as the manifest names them (no output may replace one)."""
        return [c["path"] for c in self.manifest["clips"]]

    @cached_property
    def clip_frames(self) -> list[int]:
        return [c["frames"] for c in self.manifest["clips"]]

    @cached_property
    def clip_starts(self) -> np.ndarray:
        """Corpus frame index of each clip's first frame, plus the total (the manifest's, as the corpus's)."""
        return np.concatenate([[0], np.cumsum(np.array(self.clip_frames, dtype=np.int64))])

    @property
    def position_channels(self) -> str:
        return self.manifest.get("position_channels", "replace")

    @cached_property
    def spec(self):
        """The cloud spec (window and weights) the distances were computed with."""
        return spec_from_description(self.manifest["weights"])

    @property
    def window(self) -> int:
        """Frames in one window, 2h + 1."""
        return self.spec.window

    @property
    def min_gap(self) -> int:
        """Frames two matches (or hub members) of one clip stay apart; the window unless match said otherwise."""
        return int(self.manifest.get("min_gap", self.spec.window))

    # --- what is derived from it, once ----------------------------------------------------------

    @cached_property
    def corpus(self):
        """The corpus the run was made from, checked against each file's recorded sha256."""
        return load_corpus_from_manifest(self.manifest)

    @cached_property
    def features(self):
        """The per-frame cloud features of the whole corpus, as match computed them."""
        return make_features(self.corpus.cloud_positions(), self.corpus.frame_counts, self.spec)

    @cached_property
    def contact_model(self):
        """The feet and thresholds match detected contacts with; None when the run has none."""
        description = self.manifest.get("contacts")
        return ContactModel.from_description(description, self.corpus.skeleton.names) if description else None

    def alignments(self, rows, cols):
        """(D, θ, x0, z0) of the frame pairs (rows[k], cols[k]), corpus-wide frame indices, as match computed them."""
        return pairs_from_features(self.features, self.features, np.asarray(rows), np.asarray(cols))

    def alignment_square(self, frames, cols=None):
        """(D, θ) between every two of ``frames`` ([n, n] each), as :meth:`alignments` gives each pair; with
        ``cols``, between each of frames and each of cols."""
        return square_from_features(self.features, np.asarray(frames), cols)

    # --- the files later stages wrote ----------------------------------------------------------

    def matches(self, columns=None) -> dict:
        """The run's matches (matches.parquet, or an older run's matches.csv), checked against the manifest's
        clips and count; ``columns``: only these."""
        self._check_matches_file()
        out = read_matches(self.path, self.clip_frames, columns)
        self._check_count(len(next(iter(out.values()))) if out else None)
        return out

    def match_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The matches as corpus-wide frame pairs (rows, cols): :func:`stmcl.run.read_match_frames`, checked
        against the manifest's clips and count."""
        self._check_matches_file()
        rows, cols = read_match_frames(self.path, self.clip_frames)
        self._check_count(len(rows))
        return rows, cols

    @property
    def _matches_name(self) -> str:
        """The matches file the readers read: matches.parquet, or an older run's matches.csv."""
        return "matches.parquet" if os.path.exists(self.file("matches.parquet")) else "matches.csv"

    def _check_matches_file(self) -> None:
        """The matches file is the one the match wrote (its checksum) for this manifest (clips and settings)."""
        if os.path.exists(self.file(self._matches_name)):
            check_recorded(self.path, self.manifest, self._matches_name)
        check_matches_binding(self.path, self.manifest)

    def _check_count(self, count) -> None:
        """RunError when the matches file holds another number of matches than the manifest counts (halved,
        doubled or swapped after the match)."""
        want = self.manifest["counts"]["matches"]
        if count is not None and count != want:
            raise RunError(f"{self.file(self._matches_name)}: {count} matches, but manifest.json counts {want}: the file is not "
                           "the one this match wrote; rerun `stmcl match`")

    def graph(self, needs: str = "stmcl graph") -> dict:
        """graph.json, checked against the manifest's clips (``needs``: the command that makes it)."""
        return read_graph(self.path, needs, self.clip_frames)

    def file(self, *parts) -> str:
        return os.path.join(self.path, *parts)


__all__ = ["RunContext"]
