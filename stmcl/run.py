"""The run folder: atomic writes so a killed job never leaves a file that looks finished."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import shutil
import stat
import tempfile
from typing import Any

import numpy as np

from ._version import __version__
from .errors import RunError
from .inputs import checked_input, file_sha256, read_input_bytes
from .schemas import validate


def _umask() -> int:
    """The process's umask, read from /proc where it can be (Linux): elsewhere reading it means setting
    it for a moment, and a file another thread creates in that moment (a tile saved while the images'
    writer runs) would get the wrong permissions."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def temp_folder(prefix: str, where) -> str:
    """A new hidden folder in ``where`` to build outputs in before one rename: permissions from the umask
    (mkdtemp's 0700 would hide the renamed folder from the user's group)."""
    folder = tempfile.mkdtemp(prefix=prefix, dir=where)
    os.chmod(folder, 0o777 & ~_umask())
    return folder


@contextlib.contextmanager
def atomic_path(path):
    """A temporary name in ``path``'s folder, for writers that take a file name (OpenEXR): it becomes
    ``path`` only when the block ends without an error, and nothing is left behind otherwise."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    # the name ends in random letters, never in path's own ending: a temporary file that a killed process
    # left behind matches no pattern for the finished files (*.tile, *.csv, *.exr)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{os.path.basename(path)}-", dir=folder)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp's 0600 would hide outputs from the user's group
        os.close(fd)
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None and exc.errno:  # a failed write names no file
            raise OSError(exc.errno, exc.strerror, path) from exc
        raise


@contextlib.contextmanager
def atomic_writer(path, fsync: bool = True):
    """A binary file to write in parts; it appears at ``path`` (fsynced unless ``fsync`` is False: for
    files that are checked on reading anyway) only when the block ends without an error, and leaves
    nothing behind otherwise."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            yield fh
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())


def atomic_save_figure(fig, path, **savefig) -> None:
    """A matplotlib figure written to ``path`` atomically, as every output is (``savefig``: its options, e.g.
    ``format``), then closed."""
    import matplotlib.pyplot as plt  # matplotlib: ~0.4 s to import, pictures only

    try:
        with atomic_writer(path) as fh:
            fig.savefig(fh, **savefig)
    finally:
        plt.close(fig)


def atomic_write_bytes(path, data: bytes, fsync: bool = True) -> None:
    """Write to a temporary name in the same folder, fsync (unless told not to), then rename over ``path``."""
    with atomic_writer(path, fsync) as fh:
        fh.write(data)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


# what each stage writes into RUN, in pipeline order: rewriting one stage's outputs makes the later ones stale
STAGE_OUTPUTS = (("match", ("manifest.json", "matches.parquet", "matches.csv", "overview.png", "distances")),
                 ("graph", ("graph.json", "graph.png")),
                 ("snap", ("clips",)),
                 ("view", ("view.html",)))


def later_outputs(run_path, stage: str) -> list[str]:
    """The outputs of the stages after ``stage`` that RUN holds (paths)."""
    stages = [s for s, _ in STAGE_OUTPUTS]
    later = [os.path.join(os.fspath(run_path), n) for _, outs in STAGE_OUTPUTS[stages.index(stage) + 1:] for n in outs]
    return [path for path in later if os.path.lexists(path)]


def remove_later_outputs(run_path, stage: str) -> list[str]:
    """Remove what later stages made from ``stage``'s old outputs (rerun with --force), and say so."""
    gone = later_outputs(run_path, stage)
    for path in gone:
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.unlink(path)
        logging.getLogger(__name__).warning("removed %s: made from the %s outputs this run replaces", path, stage)
    return gone


RUN_NAMES = {name for _, outs in STAGE_OUTPUTS for name in outs} | {".lock", ".tiles"}  # and .partial-*


def is_inside(path, folder) -> bool:
    """Whether ``path`` (links resolved) lies in ``folder``."""
    return (os.path.realpath(path) + os.sep).startswith(os.path.realpath(folder) + os.sep)


def check_outputs(outputs, error, run=None, own=(), inputs=()) -> None:
    """Refuse, before anything is written, an output that would replace what it must not: a folder, a device,
    FIFO or socket (atomic writes would put a regular file in its place), a file the command reads, a file of
    RUN other than the stage's own outputs, two outputs on one file, or a folder that does not exist.

    ``outputs``: (option, path) pairs, a None path skipped; ``error``: the stage's StmclError class;
    ``run``: the run folder the command reads; ``own``: names in RUN this stage writes (e.g. "view.html");
    ``inputs``: the other files it reads (the corpus clips, a --path CSV)."""
    read = {os.path.realpath(os.fspath(p)) for p in inputs if p}
    seen: dict[str, str] = {}
    for option, path in outputs:
        if not path:
            continue
        path = os.fspath(path)
        real, what = os.path.realpath(path), f"{option} {path}"
        if real in seen:
            raise error(f"{what}: the same file as {seen[real]}; give each output its own name")
        seen[real] = option
        try:
            mode = os.stat(path).st_mode
        except FileNotFoundError:
            mode = None
        except OSError as exc:
            raise error(f"{what}: cannot use ({exc.strerror or exc})") from None
        if mode is not None and stat.S_ISDIR(mode):
            raise error(f"{what}: is a folder; give a file name")
        if mode is not None and not stat.S_ISREG(mode):
            raise error(f"{what}: is not a regular file (a device, FIFO or socket); stmcl writes new or regular "
                        "files only")
        folder = os.path.dirname(real)
        if not os.path.isdir(folder):
            raise error(f"{what}: folder {os.path.dirname(os.path.abspath(path))} does not exist")
        if not os.access(folder, os.W_OK):
            raise error(f"{what}: folder {os.path.dirname(os.path.abspath(path))} is not writable")
        if real in read:
            raise error(f"{what}: is a file this command reads; write elsewhere")
        if run is not None and is_inside(path, run):
            inside = os.path.relpath(real, os.path.realpath(run))
            first = inside.split(os.sep)[0]
            if inside not in own and (first in RUN_NAMES or first.startswith(".partial-")):
                raise error(f"{what}: is the run's own {first}; write elsewhere (outside {run} or another name)")


class RunFolder:
    """A run folder: outputs are built in ``RUN/.partial-<pid>/`` and moved in when complete.

    ``manifest.json`` is moved in last: a run is finished exactly when it exists, so a killed
    job never leaves a result that looks finished.
    """

    MANIFEST = "manifest.json"

    def __init__(self, path, force: bool = False):
        self.path = os.fspath(path)
        if os.path.exists(self.path) and not os.path.isdir(self.path):
            raise RunError(f"{self.path}: exists and is not a folder; give a run folder with -o")
        if os.path.exists(os.path.join(self.path, self.MANIFEST)) and not force:
            raise RunError(f"{self.path}: holds a finished run (manifest.json); use --force to replace it "
                           "or choose another -o")
        self.force = force

    def begin(self) -> str:
        self.created = not os.path.exists(self.path)
        os.makedirs(self.path, exist_ok=True)
        self.remove_dead_partials()
        self.partial = temp_folder(f".partial-{os.getpid()}-", self.path)
        return self.partial

    def remove_dead_partials(self) -> list[str]:
        """Remove the partial folders of runs whose process is gone; their paths."""
        gone = []
        for name in sorted(os.listdir(self.path)) if os.path.isdir(self.path) else []:
            if name.startswith(".partial-"):
                pid = name.split("-")[1]
                if not (pid.isdigit() and pid_alive(int(pid))):
                    partial = os.path.join(self.path, name)
                    if os.path.exists(os.path.join(partial, self.COMMITTING)):
                        self._move_in(partial)  # killed while moving its outputs in: finish that, don't undo it
                        logging.getLogger(__name__).warning("finished moving in the outputs of %s, a run killed "
                                                            "while it moved them", partial)
                    shutil.rmtree(partial, ignore_errors=True)
                    gone.append(partial)
        return gone

    COMMITTING = ".committing"  # in a partial folder: its outputs are complete and being moved into RUN

    def commit(self, names: list[str]) -> None:
        """Move the named outputs from the partial folder into RUN; manifest.json last. A marker written first
        lets the next run finish a commit that a kill interrupted (:meth:`remove_dead_partials`)."""
        made = {n: os.path.lexists(os.path.join(self.partial, n)) for n in names}
        atomic_write_text(os.path.join(self.partial, self.COMMITTING),
                          "".join(f"{'made' if m else 'none'} {n}\n" for n, m in made.items()))
        self._move_in(self.partial)
        shutil.rmtree(self.partial, ignore_errors=True)

    def _move_in(self, partial) -> None:
        """What ``partial`` holds into RUN (replacing the old outputs and the later stages' ones), manifest last."""
        if not os.path.lexists(os.path.join(partial, self.MANIFEST)):
            return  # moved in already: the run is finished
        with open(os.path.join(partial, self.COMMITTING), encoding="utf-8") as fh:
            made = {line[5:]: line[:4] == "made" for line in fh.read().split("\n") if line}
        manifest = os.path.join(self.path, self.MANIFEST)
        if os.path.exists(manifest):
            os.unlink(manifest)  # from here on the old run no longer looks finished
        remove_later_outputs(self.path, "match")  # a graph of the old run would not fit the new one
        for name in [n for n in made if n != self.MANIFEST] + [self.MANIFEST]:
            src, dst = os.path.join(partial, name), os.path.join(self.path, name)
            if made[name] and not os.path.lexists(src):
                continue  # moved in before a kill
            if os.path.isdir(dst) and not os.path.islink(dst):
                shutil.rmtree(dst)
            elif os.path.lexists(dst):
                os.unlink(dst)  # an old run's output this run does not replace must not linger
            if made[name]:
                os.replace(src, dst)

    def abort(self) -> None:
        """Remove the partial folder; but once its outputs were being moved in (the marker), finish that
        instead: a half-moved run is neither the old nor the new one (a SIGTERM can land between two renames)."""
        partial = getattr(self, "partial", None)
        if partial and os.path.exists(os.path.join(partial, self.COMMITTING)):
            try:
                self._move_in(partial)
            except Exception:  # noqa: BLE001 - left for the next run, which finishes it (remove_dead_partials)
                logging.getLogger(__name__).warning("%s: could not finish moving the outputs in; the next run on %s "
                                                    "will", partial, self.path)
                return
        if partial:
            shutil.rmtree(partial, ignore_errors=True)
        if getattr(self, "created", False):
            try:
                os.rmdir(self.path)  # we made it and nothing else is in it
            except OSError:
                pass


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid lives on this host (one we may not signal counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_json(file, error, what: str):
    """The JSON in ``file``; ``error`` (a StmclError class) with a message starting ``what`` when the file
    cannot be read ("cannot read", with the reason) or is not UTF-8 JSON ("not valid JSON")."""
    data = read_input_bytes(file, lambda reason: error(f"{what}: {reason}"))
    try:
        return json.loads(data.decode("utf-8"))
    except ValueError as exc:  # not JSON, not UTF-8
        raise error(f"{what}: not valid JSON ({exc})") from None
    except RecursionError:  # nested deeper than the parser's stack
        raise error(f"{what}: not valid JSON (nested too deep)") from None


def read_manifest(path) -> dict:
    """The manifest of a finished match run; RunError when RUN has none (or it does not parse)."""
    path = os.fspath(path)
    if not os.path.isdir(path):
        raise RunError(f"{path}: no such run folder (make one with `stmcl match CORPUS --threshold T -o {path}`)")
    file = os.path.join(path, RunFolder.MANIFEST)
    if not os.path.exists(file):
        raise RunError(f"{path}: no finished match stage here (no manifest.json); run `stmcl match … -o {path}` first")
    manifest = read_json(file, RunError, f"{file}: not a manifest written by stmcl match")
    check_manifest(manifest, file)
    return manifest


def check_manifest(manifest, file) -> None:
    """RunError naming the file and the field when manifest.json is not one this stmcl can read: its
    version first, then its schema (stmcl/schemas/manifest.schema.json), then the window and its weights."""
    if not isinstance(manifest, dict):
        raise RunError(f"{file}: not a manifest written by stmcl match (a JSON object was expected)")
    version = manifest.get("version")
    major = str(version).split(".")[0] if isinstance(version, str) else None
    if major is None or not major.isdigit() or major != __version__.split(".")[0]:
        raise RunError(f"{file}: written by stmcl version {version!r}, which this stmcl {__version__} cannot read; "
                       "rerun `stmcl match`")
    validate(manifest, "manifest", file, RunError)
    if manifest["weights"]["window_half"] != manifest["window_half"]:
        raise RunError(f"{file}: 'window_half' {manifest['window_half']} disagrees with its weights' "
                       f"{manifest['weights']['window_half']}")
    if len(manifest["weights"]["time_weights"]) != 2 * manifest["window_half"] + 1:
        raise RunError(f"{file}: {len(manifest['weights']['time_weights'])} time weights for a window of "
                       f"{2 * manifest['window_half'] + 1} frames")


def read_graph(path, needs: str = "stmcl graph", clip_frames=None) -> dict:
    """RUN/graph.json; RunError naming the stage to run when it is missing or does not parse. With
    ``clip_frames`` (the manifest's frames per clip) its hubs and edges are checked against the corpus."""
    path = os.fspath(path)
    file = os.path.join(path, "graph.json")
    if not os.path.exists(file):
        raise RunError(f"{path}: no graph here (no graph.json); run `{needs} {path}` first")
    graph = read_json(file, RunError, f"{file}: not a graph written by stmcl graph")
    version = graph.get("version") if isinstance(graph, dict) else None
    if isinstance(version, str) and version.split(".")[0] != __version__.split(".")[0]:
        raise RunError(f"{file}: written by stmcl version {version!r}, which this stmcl {__version__} cannot read; "
                       f"rerun `stmcl graph {path}`")
    validate(graph, "graph", file, RunError)  # stmcl/schemas/graph.schema.json
    if clip_frames is not None:
        check_graph(graph, clip_frames, file)
    return graph


def check_graph(graph: dict, clip_frames: list[int], file: str = "graph.json") -> None:
    """A graph.json edited by hand into inconsistency gets a clear error naming the file, not a crash later:
    hubs and edges (as graph.schema.json describes them) against each other and the corpus."""
    hubs = {h["id"]: h for h in graph["hubs"]}
    if len(hubs) != len(graph["hubs"]):
        raise RunError(f"{file}: two hubs have one id")
    edges = graph["edges"]
    if not hubs or not edges:
        raise RunError(f"{file}: has no hubs or no edges; rerun stmcl graph")
    members = {}  # hub id → its members' (clip, frame)
    for h in hubs.values():
        for m in [*h["members"], h["medoid"]]:
            if any(isinstance(m[k], bool) or not isinstance(m[k], int) for k in ("clip", "frame")):
                raise RunError(f"{file}: hub {h['id']}: member {m!r} does not name a clip and frame by whole numbers")
        frames = members[h["id"]] = {(m["clip"], m["frame"]) for m in h["members"]}
        medoid = (h["medoid"]["clip"], h["medoid"]["frame"])
        if medoid not in frames:
            raise RunError(f"{file}: hub {h['id']}: its medoid {medoid} is not one of its members")
        for c, f in frames:
            if not (0 <= c < len(clip_frames) and 0 <= f < clip_frames[c]):
                raise RunError(f"{file}: hub {h['id']}: member (clip {c}, frame {f}) is not in the corpus")
    ids = set()
    for e in edges:
        eid, a, b, c, s, t = e["id"], e["from"], e["to"], e["clip"], e["start"], e["end"]
        for name, value in (("id", eid), ("from", a), ("to", b), ("clip", c), ("start", s), ("end", t)):
            if isinstance(value, bool) or not isinstance(value, int):  # the schema's integer takes 0.0
                raise RunError(f"{file}: edge {eid}: {name} {value!r} is not a whole number")
        if eid in ids:
            raise RunError(f"{file}: edge id {eid} repeated")
        ids.add(eid)
        if a not in hubs or b not in hubs:
            raise RunError(f"{file}: edge {eid}: hub {a if a not in hubs else b} does not exist")
        if not (0 <= c < len(clip_frames) and 0 <= s < t < clip_frames[c]):
            raise RunError(f"{file}: edge {eid}: frames {s}..{t} are not a piece of clip {c}")
        if (c, s) not in members[a]:
            raise RunError(f"{file}: edge {eid}: it starts at (clip {c}, frame {s}), not a member of hub {a}")
        if (c, t) not in members[b]:
            raise RunError(f"{file}: edge {eid}: it ends at (clip {c}, frame {t}), not a member of hub {b}")


MATCH_INTS = ("clip_a", "frame_a", "clip_b", "frame_b")
MATCH_FLOATS = ("distance", "theta", "x0", "z0")


def read_matches(path, clip_frames=None, columns=None) -> dict:
    """RUN's matches as columns: clip_a, frame_a, clip_b, frame_b (int64), distance, theta, x0, z0 (float64),
    contacts_a, contacts_b (lists of codes); from matches.parquet, or from matches.csv in runs that have no
    Parquet file (made before it existed). ``columns``: only these (the Parquet file reads no others).
    With ``clip_frames`` (the manifest's frames per clip) every row must name frames of those clips; distances
    must be finite and ≥ 0, alignments finite, contact codes two of 'L'/'R'/'-'."""
    folder = os.fspath(path)
    if os.path.exists(os.path.join(folder, "matches.parquet")):
        file = os.path.join(folder, "matches.parquet")
        out = _read_matches_parquet(file, columns)
    else:
        file = os.path.join(folder, "matches.csv")
        out = _read_matches_csv(file)
    _check_matches(file, out, clip_frames)
    return out if columns is None else {k: out[k] for k in columns}


@contextlib.contextmanager
def _reading_parquet(file: str):
    """What pyarrow raises while reading matches.parquet, as a RunError that says which file and why."""
    import pyarrow as pa  # pyarrow: ~0.02 s to import, not needed at start-up

    try:
        yield
    except OSError as exc:
        if exc.strerror:
            raise RunError(f"{file}: cannot read ({exc.strerror})") from None
        raise RunError(f"{file}: not a stmcl matches file ({exc})") from None
    except pa.ArrowException as exc:
        raise RunError(f"{file}: not a stmcl matches file ({exc})") from None


def _open_matches_parquet(file: str, wanted: list):
    """matches.parquet as a ParquetFile with the ``wanted`` columns; RunError when it is not one."""
    import pyarrow.parquet as pq  # pyarrow.parquet: ~0.05 s to import, not needed at start-up

    checked_input(file, lambda reason: RunError(f"{file}: {reason}"), limit=None)
    with _reading_parquet(file):
        parquet = pq.ParquetFile(file)
        missing = [k for k in wanted if k not in parquet.schema_arrow.names]
    if missing:
        raise RunError(f"{file}: not a stmcl matches file (no column {missing[0]!r}); rerun `stmcl match`")
    return parquet


def _parquet_part(file: str, parquet, wanted: list, group: int | None = None) -> dict:
    """The ``wanted`` columns of one row group (all of them when ``group`` is None) as numpy arrays (ints
    int64, floats float64) or lists (contacts), their types checked."""
    import pyarrow as pa  # pyarrow: ~0.02 s to import, not needed at start-up

    with _reading_parquet(file):
        table = parquet.read(columns=wanted) if group is None else parquet.read_row_group(group, columns=wanted)
    out = {}
    for k in wanted:
        column = table.column(k)
        kind = column.type
        if pa.types.is_dictionary(kind):
            kind = kind.value_type
        ok = (pa.types.is_integer(kind) if k in MATCH_INTS else pa.types.is_floating(kind) if k in MATCH_FLOATS
              else pa.types.is_string(kind) or pa.types.is_large_string(kind))
        if not ok or column.null_count:
            raise RunError(f"{file}: not a stmcl matches file (column {k!r} is {column.type}"
                           f"{' with nulls' if column.null_count else ''}); rerun `stmcl match`")
        if k in MATCH_INTS:
            out[k] = column.to_numpy().astype(np.int64)
        elif k in MATCH_FLOATS:
            out[k] = column.to_numpy().astype(np.float64)
        else:
            out[k] = column.to_pylist()
    return out


def _read_matches_parquet(file: str, columns) -> dict:
    wanted = list(columns) if columns is not None else [*MATCH_INTS, *MATCH_FLOATS, "contacts_a", "contacts_b"]
    return _parquet_part(file, _open_matches_parquet(file, wanted), wanted)


def check_recorded(path, manifest: dict, name: str) -> None:
    """RunError when RUN/``name`` is not the file the match wrote: its SHA-256 differs from the one the manifest
    recorded (runs made before checksums were recorded are not checked)."""
    want = ((manifest.get("outputs") or {}).get("sha256") or {}).get(name)
    file = os.path.join(os.fspath(path), name)
    if want is None:
        return
    checked_input(file, lambda reason: RunError(f"{file}: {reason}"), limit=None)  # a FIFO is not hashed forever
    if file_sha256(file) != want:
        raise RunError(f"{file}: not the file the match wrote (its SHA-256 differs from manifest.json's); rerun "
                       "`stmcl match`")


def check_matches_binding(path, manifest: dict) -> None:
    """RunError when matches.parquet was written for other clips or settings than the manifest's (its metadata
    carries the clip names in order, the fps and the window): a manifest whose clips were reordered would
    otherwise name the wrong clips in every match. An older run's matches.csv carries none: not checked."""
    file = os.path.join(os.fspath(path), "matches.parquet")
    if not os.path.exists(file):
        return
    parquet = _open_matches_parquet(file, [])
    meta = (parquet.schema_arrow.metadata or {}).get(b"stmcl")
    try:
        bound = json.loads(meta) if meta else {}
    except ValueError:
        raise RunError(f"{file}: its stmcl metadata is not JSON; rerun `stmcl match`") from None
    names = [c["name"] for c in manifest["clips"]]
    if "clips" in bound and bound["clips"] != names:
        raise RunError(f"{file}: written for other clips (or another order) than manifest.json lists; rerun "
                       "`stmcl match`")
    for key, value in (("fps", f"{manifest['fps']:g}"), ("window_half", str(manifest["window_half"])),
                       ("weights", manifest["weights"]), ("position_channels", manifest.get("position_channels")),
                       ("threshold", repr(manifest["threshold"]["value"]))):
        if key in bound and bound[key] != value:
            said = (f"other {key} than manifest.json's" if isinstance(value, dict) else
                    f"{key} {bound[key]}, but manifest.json says {value}")
            raise RunError(f"{file}: written with {said}; rerun "
                           "`stmcl match`")


def read_match_frames(path, clip_frames) -> tuple:
    """RUN's matches as corpus-wide frame pairs (rows, cols): frame indices over the clips in order, int32 (int64
    past 2³¹ frames), in the file's order. Read a Parquet row group at a time, so that a library's hundreds of
    millions of matches take their two arrays and no more; checked as :func:`read_matches` checks them."""
    folder = os.fspath(path)
    starts = np.concatenate([[0], np.cumsum(np.asarray(clip_frames, dtype=np.int64))])
    kind = np.int32 if starts[-1] < 2**31 else np.int64
    file = os.path.join(folder, "matches.parquet")
    if not os.path.exists(file):
        out = read_matches(folder, clip_frames, MATCH_INTS)
        return ((starts[out["clip_a"]] + out["frame_a"]).astype(kind),
                (starts[out["clip_b"]] + out["frame_b"]).astype(kind))
    parquet = _open_matches_parquet(file, list(MATCH_INTS))
    total = parquet.metadata.num_rows
    rows, cols = np.empty(total, dtype=kind), np.empty(total, dtype=kind)
    done = 0
    for group in range(parquet.num_row_groups):
        part = _parquet_part(file, parquet, list(MATCH_INTS), group)
        _check_matches(file, part, clip_frames, done)
        k = len(part["clip_a"])
        rows[done:done + k] = starts[part["clip_a"]] + part["frame_a"]
        cols[done:done + k] = starts[part["clip_b"]] + part["frame_b"]
        done += k
    return rows[:done], cols[:done]


def _read_matches_csv(file: str) -> dict:
    checked_input(file, lambda reason: RunError(f"{file}: {reason}"), limit=None)
    try:
        with open(file, encoding="utf-8", newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise RunError(f"{file}: cannot read ({exc.strerror})") from None
    except (ValueError, csv.Error) as exc:  # not UTF-8; a field over csv's size limit
        raise RunError(f"{file}: not a stmcl matches file ({exc})") from None
    try:
        out: dict[str, Any] = {k: np.array([int(r[k]) for r in rows], dtype=np.int64) for k in MATCH_INTS}
        out.update({k: np.array([float(r[k]) for r in rows], dtype=np.float64) for k in MATCH_FLOATS})
        out["contacts_a"] = [r["contacts_a"] for r in rows]
        out["contacts_b"] = [r["contacts_b"] for r in rows]
    except (KeyError, ValueError, TypeError, OverflowError) as exc:  # OverflowError: a 30-digit frame
        raise RunError(f"{file}: not a stmcl matches file ({exc})") from None
    return out


def _check_matches(file: str, out: dict, clip_frames, offset: int = 0) -> None:
    """RunError naming the first bad row (1-based rows of data; the CSV's line numbers count its header);
    ``offset``: rows before these (a row group's)."""
    first = (2 if file.endswith(".csv") else 1) + offset

    def bad(mask, what):
        if np.any(mask):
            row = int(np.argmax(mask))
            raise RunError(f"{file}, row {row + first}: {what}; rerun `stmcl match`")

    for k in MATCH_FLOATS:
        if k in out:
            bad(~np.isfinite(out[k]), f"{k} is not a finite number")
    if "distance" in out:
        bad(out["distance"] < 0, "a negative distance")
    if "contacts_a" in out and "contacts_b" in out:
        codes = {"LR", "L-", "-R", "--"}
        bad(np.array([a not in codes or b not in codes for a, b in zip(out["contacts_a"], out["contacts_b"])],
                     bool), "contacts must be LR, L-, -R or --")
    if clip_frames is not None:
        frames = np.asarray(clip_frames, dtype=np.int64)
        for c, f in (("clip_a", "frame_a"), ("clip_b", "frame_b")):
            if c in out and f in out:
                bad((out[c] < 0) | (out[c] >= len(frames)), f"{c} is not a clip of the manifest's {len(frames)}")
                bad((out[f] < 0) | (out[f] >= frames[np.clip(out[c], 0, len(frames) - 1)]),
                    f"{f} is past the end of its clip")


__all__ = ["RunFolder", "atomic_path", "atomic_write_bytes", "atomic_write_json", "atomic_write_text", "atomic_writer",
           "check_graph", "check_manifest", "read_graph", "read_json", "read_manifest", "read_match_frames", "read_matches", "MATCH_INTS",
           "MATCH_FLOATS"]
