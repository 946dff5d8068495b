"""BlockImages' writer thread and write_exr: bit-identical blocks, sorted entries, errors, close()."""

from __future__ import annotations

import errno
import os
import threading
import time

import numpy as np
import pytest

from stmcl import images
from stmcl.images import BlockImages, _Writer, clip_pair_pieces, read_exr, write_exr

STARTS = np.array([0, 5, 12, 20, 23])
NAMES = ["walk", "run", "kick", "bow"]
ATTRS = {"stmcl_version": "test", "units": "cm²"}


def distances(seed=0) -> np.ndarray:
    n = int(STARTS[-1])
    d = np.random.default_rng(seed).random((n, n), dtype=np.float32) * 1e4
    d[3, 4] = np.float32(1e-38)  # a denormal and an exact zero survive too
    d[0, 0] = 0.0
    return d


def pieces(d, side=4, seed=1) -> list:
    """Every tile's clip-pair pieces (as the tiles deliver them), in shuffled order."""
    clip_of = np.repeat(np.arange(len(STARTS) - 1), np.diff(STARTS))
    n = d.shape[0]
    out = []
    for r0 in range(0, n, side):
        for c0 in range(0, n, side):
            rows, cols = np.arange(r0, min(n, r0 + side)), np.arange(c0, min(n, c0 + side))
            out += clip_pair_pieces(d[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1], rows, cols, clip_of, STARTS)
    order = np.random.default_rng(seed).permutation(len(out))
    return [out[i] for i in order]


def expected_entries() -> list:
    k = len(STARTS) - 1
    return [{"file": f"distances/{a:04d}_{b:04d}.exr", "clip_a": a, "clip_b": b} for a in range(k) for b in range(a, k)]


def writer_threads() -> list:
    return [t for t in threading.enumerate() if t.name == "stmcl-exr-writer"]


def slow_write_exr(monkeypatch, delay=0.02, fail_at=None, error=None):
    """Make every block write take ``delay`` s (and the ``fail_at``-th raise ``error``)."""
    real, count = images.write_exr, [0]

    def slow(path, d, attributes, **kw):
        count[0] += 1
        time.sleep(delay)
        if fail_at is not None and count[0] == fail_at:
            raise error
        real(path, d, attributes, **kw)

    monkeypatch.setattr(images, "write_exr", slow)
    return count


def test_blocks_written_on_the_thread_are_bit_identical(tmp_path):
    d = distances()
    blocks = BlockImages(tmp_path, NAMES, STARTS, ATTRS, queue_bytes=1)  # at most one block queued: put waits
    for piece in pieces(d):
        blocks.add_piece(*piece)
    assert blocks._writer.thread.name == "stmcl-exr-writer"
    entries = blocks.finish()
    assert entries == expected_entries()  # sorted, although the blocks completed in another order
    assert not blocks._writer.thread.is_alive()
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(e["file"]) for e in entries)
    import OpenEXR

    for e in entries:
        a, b = e["clip_a"], e["clip_b"]
        got, header = read_exr(tmp_path / os.path.basename(e["file"]))
        want = d[STARTS[a]:STARTS[a + 1], STARTS[b]:STARTS[b + 1]]
        assert got.dtype == np.float32 and got.shape == want.shape
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
        assert header["clip_a"] == NAMES[a] and header["clip_b"] == NAMES[b] and header["units"] == "cm²"
        assert header["compression"] == getattr(OpenEXR, images.EXR_COMPRESSION)
    assert blocks.finish() == entries  # finish twice: the same list
    blocks.close()  # and close after finish: nothing happens
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(e["file"]) for e in entries)


@pytest.mark.parametrize("break_folder", ["removed", "file"])
def test_a_write_error_surfaces_from_finish_as_oserror(tmp_path, break_folder):
    folder = tmp_path / "distances"
    folder.mkdir()
    blocks = BlockImages(folder, NAMES, STARTS, ATTRS)
    folder.rmdir()
    if break_folder == "file":
        folder.write_text("not a folder")
    for piece in pieces(distances()):
        try:
            blocks.add_piece(*piece)
        except OSError:  # the error may surface early, from a later add_piece; then finish raises it again
            break
    with pytest.raises(OSError) as info:
        blocks.finish()
    assert info.value.errno == (errno.ENOENT if break_folder == "removed" else errno.ENOTDIR)
    assert isinstance(info.value, FileNotFoundError if break_folder == "removed" else NotADirectoryError)
    assert not blocks._writer.thread.is_alive()
    assert blocks.written == []


def test_the_writer_error_keeps_its_type_and_later_blocks_are_not_written(tmp_path, monkeypatch):
    error = ValueError("boom")
    slow_write_exr(monkeypatch, delay=0.0, fail_at=2, error=error)
    blocks = BlockImages(tmp_path, NAMES, STARTS, ATTRS)
    with pytest.raises(ValueError) as info:
        for piece in pieces(distances()):
            blocks.add_piece(*piece)
        blocks.finish()
    assert info.value is error
    assert len(blocks.written) == 1  # the first block only: nothing after the failure
    assert not blocks._writer.thread.is_alive()
    with pytest.raises(ValueError):
        blocks.finish()  # still the same error


def test_close_without_finish_stops_the_thread_and_leaves_no_temporary_files(tmp_path, monkeypatch):
    slow_write_exr(monkeypatch, delay=0.05)
    blocks = BlockImages(tmp_path, NAMES, STARTS, ATTRS)
    for piece in pieces(distances()):
        blocks.add_piece(*piece)
    assert blocks._writer.thread.is_alive()
    blocks.close()
    assert not blocks._writer.thread.is_alive()
    assert not any(name.startswith(".tmp") for name in os.listdir(tmp_path))
    assert len(os.listdir(tmp_path)) < len(expected_entries())  # the queued blocks were dropped
    written = sorted(os.listdir(tmp_path))
    time.sleep(0.1)
    assert sorted(os.listdir(tmp_path)) == written  # and nothing is written afterwards
    blocks.close()  # twice: fine
    with pytest.raises(RuntimeError, match="closed"):
        blocks.finish()
    with pytest.raises(RuntimeError, match="closed"):
        blocks.add_piece(*pieces(distances())[0])


def test_context_manager_closes(tmp_path, monkeypatch):
    slow_write_exr(monkeypatch, delay=0.02)
    with pytest.raises(KeyError):
        with BlockImages(tmp_path, NAMES, STARTS, ATTRS) as blocks:
            for piece in pieces(distances()):
                blocks.add_piece(*piece)
            raise KeyError("a failing run")
    assert not blocks._writer.thread.is_alive()
    assert not any(name.startswith(".tmp") for name in os.listdir(tmp_path))


def test_disabled_starts_no_thread(tmp_path):
    before = writer_threads()
    blocks = BlockImages(tmp_path, NAMES, STARTS, ATTRS, enabled=False)
    for piece in pieces(distances()):
        blocks.add_piece(*piece)
    assert blocks._writer is None and writer_threads() == before
    assert blocks.finish() == [] and os.listdir(tmp_path) == []
    blocks.close()


def test_incomplete_blocks_still_raise(tmp_path):
    blocks = BlockImages(tmp_path, NAMES, STARTS, ATTRS)
    for piece in pieces(distances())[:-1]:
        blocks.add_piece(*piece)
    with pytest.raises(RuntimeError, match="incomplete"):
        blocks.finish()
    blocks.close()


def test_queue_is_bounded_by_bytes():
    block = np.zeros((64, 64), np.float32)
    seen, done = [], []

    def write(key, d):
        time.sleep(0.01)
        done.append(key)

    writer = _Writer(write, limit=3 * block.nbytes)
    for i in range(12):
        writer.put(i, block)
        seen.append(writer.queued)
    writer.finish()
    assert max(seen) <= 3 * block.nbytes
    assert done == list(range(12)) and writer.queued == 0 and not writer.thread.is_alive()
    big = _Writer(write, limit=1)  # a block larger than the limit still passes, alone
    for i in range(3):
        big.put(i, block)
        assert big.queued <= block.nbytes
    big.finish()


def test_write_exr_maps_io_errors_and_removes_the_temporary_file(tmp_path):
    d = distances()
    with pytest.raises(FileNotFoundError):
        write_exr(tmp_path / "missing" / "x.exr", d, ATTRS)
    write_exr(tmp_path / "x.exr", d, ATTRS)
    got, _ = read_exr(tmp_path / "x.exr")
    assert np.array_equal(got.view(np.uint32), d.view(np.uint32))
    assert os.listdir(tmp_path) == ["x.exr"]
    full = RuntimeError('Failed to write pixel data to image file "f". No space left on device.')
    err = images._as_os_error(full, "f")
    assert isinstance(err, OSError) and err.errno == errno.ENOSPC and err.filename == "f"
    assert images._as_os_error(RuntimeError("some other failure"), "f") is None
    assert images._as_os_error(ValueError("No space left on device"), "f") is None
