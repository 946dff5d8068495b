"""The matches files: matches.csv formatted by numpy a chunk at a time (:mod:`stmcl.numfmt`), matches.parquet a row
group at a time, both from one alignment call per row group."""

from __future__ import annotations

import contextlib
import json
import os

import numpy as np

from . import numfmt
from .corpus import Corpus
from .engine.minima import Matches
from .frames import clip_of_frames
from .run import atomic_writer


# --- matches.csv -------------------------------------------------------------------------------

MATCH_HEADER = "clip_a,frame_a,clip_b,frame_b,distance,theta,x0,z0,contacts_a,contacts_b"


CSV_CHUNK = 65_536  # rows formatted at a time: bounded memory, cache-sized temporaries


def matches_csv(corpus: Corpus, m: Matches, theta, x0, z0, contacts, chunk: int = CSV_CHUNK, header: bool = True):
    """matches.csv as byte chunks, sorted by (clip_a, frame_a, clip_b, frame_b); fixed float formats
    (byte-stable): D '.6g', θ (radians) '.6f', x0 and z0 '.4f'. Formatted by numpy, a chunk at a time."""
    starts = np.asarray(corpus.clip_starts, dtype=np.int64)
    words = np.frombuffer(np.asarray(contacts).astype("S2").tobytes(), dtype=np.uint8).reshape(-1, 2)
    if header:
        yield (MATCH_HEADER + "\n").encode()
    for k in range(0, len(m), chunk):
        rows, cols = m.rows[k:k + chunk].astype(np.int64), m.cols[k:k + chunk].astype(np.int64)
        ca, cb = clip_of_frames(starts, rows), clip_of_frames(starts, cols)
        yield numfmt.join_lines([
            numfmt.integers(ca), numfmt.integers(rows - starts[ca]), numfmt.integers(cb),
            numfmt.integers(cols - starts[cb]), numfmt.general6(m.distance[k:k + chunk]),
            numfmt.fixed(theta[k:k + chunk], 6), numfmt.fixed(x0[k:k + chunk], 4), numfmt.fixed(z0[k:k + chunk], 4),
            numfmt.table(rows, words), numfmt.table(cols, words)])


# --- matches.parquet -----------------------------------------------------------------------------

ROW_GROUP = 1 << 20  # matches per Parquet row group and per alignment call: bounded memory


def matches_schema(clip_names: list[str], provenance: dict):
    """The Arrow schema of matches.parquet: the CSV's columns, typed (clip and frame int32, the alignment float32,
    contacts a dictionary of the 4 codes); the clip names and the run's provenance in the file's metadata, so
    pandas, polars or DuckDB users need no manifest to read it."""
    import pyarrow as pa  # pyarrow: ~0.02 s to import, not needed at start-up

    codes = pa.dictionary(pa.int8(), pa.string())
    fields = [(k, pa.int32()) for k in ("clip_a", "frame_a", "clip_b", "frame_b")]
    fields += [(k, pa.float32()) for k in ("distance", "theta", "x0", "z0")]
    fields += [("contacts_a", codes), ("contacts_b", codes)]
    meta = {"stmcl": json.dumps({**provenance, "clips": clip_names, "theta": "radians",
                                 "sorted_by": MATCH_HEADER.split(",")[:4]})}
    return pa.schema(fields, metadata=meta)


def matches_table(corpus: Corpus, m: Matches, theta, x0, z0, codes: np.ndarray, dictionary, schema):
    """One row group of matches.parquet: ``m``'s matches in the CSV's order with their alignments; ``codes``: each
    frame's contact code, an index into ``dictionary``."""
    import pyarrow as pa  # pyarrow: ~0.02 s to import, not needed at start-up

    starts = np.asarray(corpus.clip_starts, dtype=np.int64)
    rows, cols = m.rows.astype(np.int64), m.cols.astype(np.int64)
    ca, cb = clip_of_frames(starts, rows), clip_of_frames(starts, cols)
    columns = [ca, rows - starts[ca], cb, cols - starts[cb]]
    columns = [pa.array(np.asarray(c, dtype=np.int32)) for c in columns]
    columns += [pa.array(np.asarray(c, dtype=np.float32)) for c in (m.distance, theta, x0, z0)]
    columns += [pa.DictionaryArray.from_arrays(pa.array(codes[f]), dictionary) for f in (rows, cols)]
    return pa.Table.from_arrays(columns, schema=schema)


def row_groups(chunks, size: int = ROW_GROUP):
    """Matches chunks (in order) regrouped into Matches of exactly ``size`` rows, the last fewer, one empty one
    for none: the row groups do not depend on how the matches came (byte-identical files)."""
    pending, held, given = [], 0, False
    for chunk in chunks:
        while len(chunk):
            take = size - held
            pending.append(chunk.select(slice(0, take)))
            chunk, held = chunk.select(slice(take, None)), held + min(take, len(chunk))
            if held == size:
                yield Matches.joined(pending)
                pending, held, given = [], 0, True
    if held or not given:
        yield Matches.joined(pending)


def write_matches_files(folder, corpus: Corpus, chunks, alignment, contacts, provenance: dict,
                        with_csv: bool) -> None:
    """matches.parquet (zstd) and, ``with_csv``, matches.csv, a row group at a time, each to a temporary name
    renamed when complete. ``chunks``: the sorted matches as Matches in order (a band at a time: all of them are
    never in memory at once). ``alignment(rows, cols)`` → (θ, x0, z0) is asked once per row group for both files
    (the alignments of every match at once would be the largest allocation of the run)."""
    import pyarrow as pa  # pyarrow: ~0.02 s to import, not needed at start-up
    import pyarrow.parquet as pq  # pyarrow.parquet: ~0.05 s to import, not needed at start-up

    schema = matches_schema([c.name for c in corpus.clips], provenance)
    names, codes = np.unique(np.asarray(contacts).astype(str), return_inverse=True)
    dictionary, codes = pa.array(names.tolist(), pa.string()), codes.astype(np.int8)
    with contextlib.ExitStack() as files:
        # dictionary encoding for the contact codes only: on the clips, frames and floats it cost 46 s instead of
        # 25 s of a library's 187 M rows and made the file larger (3.38 GB instead of 2.89; bench/NOTES.md)
        parquet = files.enter_context(pq.ParquetWriter(files.enter_context(
            atomic_writer(os.path.join(folder, "matches.parquet"))), schema, compression="zstd",
            use_dictionary=["contacts_a", "contacts_b"]))
        csv = files.enter_context(atomic_writer(os.path.join(folder, "matches.csv"))) if with_csv else None
        if csv is not None:
            csv.write((MATCH_HEADER + "\n").encode())
        for part in row_groups(chunks):  # an empty run still gets its (empty) row group
            theta, x0, z0 = alignment(part.rows, part.cols) if len(part) else (np.zeros(0),) * 3
            parquet.write_table(matches_table(corpus, part, theta, x0, z0, codes, dictionary, schema))
            if csv is not None and len(part):
                for text in matches_csv(corpus, part, theta, x0, z0, contacts, header=False):
                    csv.write(text)


def format_matches(corpus: Corpus, m: Matches, theta, x0, z0, contacts) -> str:
    """matches.csv as one string (tests, small runs): :func:`matches_csv` joined."""
    return b"".join(matches_csv(corpus, m, theta, x0, z0, contacts)).decode()


__all__ = ["MATCH_HEADER", "ROW_GROUP", "format_matches", "matches_csv", "matches_schema", "matches_table",
           "row_groups", "write_matches_files"]
