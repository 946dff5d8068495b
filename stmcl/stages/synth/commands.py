"""Steering by scripted commands (time, heading, speed) and how fast the motion answered."""

from __future__ import annotations

import math

import numpy as np

from ... import floor
from ...bvh import is_number
from .common import _csv_rows, _round, _start_hub, _wrap, number, SynthError
from .graph import SnappedGraph
from .walks import Walk


def read_commands_csv(path) -> dict:
    """time, heading (degrees) and/or speed per row: header ``time,heading[,speed]`` or ``time,speed``;
    without a header two columns are time,heading. An empty cell keeps the previous value."""
    cells = [[c.strip() for c in r] for r in _csv_rows(path, "--commands")]
    rows = [(n, r) for n, r in enumerate(cells, 1) if any(r) and not r[0].startswith("#")]
    if not rows:
        raise SynthError(f"--commands {path}: no data rows")
    header = ["time", "heading"]
    if not is_number(rows[0][1][0]):
        header = [c.lower() for c in rows[0][1]]
        rows = rows[1:]
        if header[:1] != ["time"] or not set(header[1:]) <= {"heading", "speed"} or len(header) < 2 \
                or len(set(header)) != len(header):
            raise SynthError(f"--commands {path}: header must be time,heading / time,speed / time,heading,speed, "
                             f"not {','.join(header)!r}")
    cols: dict[str, list[float]] = {k: [] for k in header}
    for n, r in rows:
        if len(r) != len(header):
            raise SynthError(f"--commands {path}, line {n}: {len(r)} values; expected {len(header)} "
                             f"({','.join(header)})")
        for k, c in zip(header, r):
            if c == "" and k != "time":
                if not cols[k]:
                    raise SynthError(f"--commands {path}, line {n}: the first {k} is empty (an empty cell keeps the "
                                     "value before it, and there is none)")
                cols[k].append(np.nan)
                continue
            try:
                v = number(c)
            except ValueError:
                raise SynthError(f"--commands {path}, line {n}: {k} {c!r} is not a number") from None
            if not math.isfinite(v):
                raise SynthError(f"--commands {path}, line {n}: {k} must be a finite number, not {c!r}")
            if k in ("time", "speed") and v < 0:
                raise SynthError(f"--commands {path}, line {n}: {k} must not be negative ({c})")
            cols[k].append(v)
    if not rows:
        raise SynthError(f"--commands {path}: no data rows")
    t = np.array(cols["time"])
    if np.any(np.diff(t) < 0):
        raise SynthError(f"--commands {path}: times must not decrease")
    return {k: np.array(v) for k, v in cols.items()}


def plan_commands(g: SnappedGraph, commands: dict, duration: float | None = None, start: int | None = None,
                  lookahead: int = 2):
    """At each hub, the out-edge (with the best follow-up within ``lookahead`` edges) that best serves
    the command active at that moment: heading error after the edge, speed error of the edge."""
    times = commands["time"]
    n = len(times)
    heading = commands.get("heading", np.full(n, np.nan))
    speed = commands.get("speed", np.full(n, np.nan))
    # empty cells keep the previous value
    for arr in (heading, speed):
        for i in range(1, n):
            if np.isnan(arr[i]):
                arr[i] = arr[i - 1]
    end = float(times[-1] + 3.0) if duration is None else float(duration)
    if not (math.isfinite(end) and end > 0):
        raise SynthError(f"--duration must be a positive number of seconds, not {duration!r}")
    hub = _start_hub(g, start) if start is not None else g.moving_start_hub()
    W: np.ndarray = np.zeros(3)
    last, t, edges, choice_times, choice_cmd = -1, 0.0, [], [], []
    spd = g.speed
    vscale = max(g.typical_speed, 1e-9)

    def err(Wend, e, c):
        h = heading[c]
        eh = np.abs(_wrap(Wend[..., 0] - math.radians(h))) / np.pi if not np.isnan(h) else 0.0
        es = np.abs(spd[e] - speed[c]) / vscale if not np.isnan(speed[c]) else 0.0
        return eh + es

    while t < end - 1e-9:
        c = int(np.searchsorted(times, t + 1e-9, side="right") - 1)
        cand = g.succ[last] if last >= 0 else g.out_edges[hub]
        Ms = g.succ_M[last] if last >= 0 else np.zeros((len(cand), 3))
        if c < 0:  # before the first command: keep going the cheapest way (longest edge, lowest id)
            k = int(np.argmax(g.seconds[cand]))
        else:
            Ws = np.stack(floor.compose(tuple(np.broadcast_to(W, (len(cand), 3)).T), tuple(Ms.T)), -1)
            Wend = np.stack(floor.compose(tuple(Ws.T), tuple(g.disp[cand].T)), -1)
            score = err(Wend, cand, c)
            if lookahead > 1:
                follow = np.zeros(len(cand))
                for i, e in enumerate(cand):
                    nxt = g.succ[e]
                    W2 = np.stack(floor.compose(tuple(np.broadcast_to(Ws[i], (len(nxt), 3)).T),
                                                tuple(g.succ_M[e].T)), -1)
                    W2e = np.stack(floor.compose(tuple(W2.T), tuple(g.disp[nxt].T)), -1)
                    follow[i] = err(W2e, nxt, c).min()
                score = score + 0.5 * follow
            k = int(np.argmin(score))
        e = int(cand[k])
        W = floor.compose(tuple(W), tuple(Ms[k])) if last >= 0 else W
        W = np.array(W, dtype=np.float64)
        edges.append(e)
        choice_times.append(t)
        choice_cmd.append(c)
        t += float(g.seconds[e])
        last = e
    frames = int(round(end * g.fps)) + 1
    return Walk(edges, floor.identity(), frames), {"choice_times": choice_times, "choice_command": choice_cmd,
                                           "heading": heading, "speed": speed, "duration": end,
                                           "command_times": times,
                                           "start_hub": int(g.edges.source[edges[0]])}


def command_report(g: SnappedGraph, walk: Walk, info: dict, psi: np.ndarray) -> list[dict]:
    """Per command: latency (command time → start of the first clip chosen while it is active; None if
    a later command came first) and settle time (until the facing heading is within 20° and the chosen
    edges' speed within 25 % of the command; None if not before the next command)."""
    heading, speed, ct = info["heading"], info["speed"], info["command_times"]
    choice_t = np.asarray(info["choice_times"])
    choice_c = np.asarray(info["choice_command"])
    frame_t = np.arange(len(psi)) / g.fps
    sp = g.speed[np.asarray(walk.edges)]
    rows = []
    for c in range(len(ct)):
        nxt = ct[c + 1] if c + 1 < len(ct) else np.inf
        row = {"time": _round(ct[c], 3), "heading": None if np.isnan(heading[c]) else _round(heading[c], 2),
               "speed": None if np.isnan(speed[c]) else _round(speed[c], 3)}
        mine = np.nonzero(choice_c == c)[0]
        row["latency"] = _round(choice_t[mine[0]] - ct[c], 3) if len(mine) else None
        settle: float | None = 0.0
        if not np.isnan(heading[c]):
            ok = (frame_t >= ct[c]) & (frame_t < nxt) & (np.abs(np.degrees(_wrap(psi - math.radians(heading[c]))))
                                                         <= 20)
            settle = frame_t[np.argmax(ok)] - ct[c] if np.any(ok) else None
        if settle is not None and not np.isnan(speed[c]):
            ok = (choice_t >= ct[c]) & (choice_t < nxt) & (np.abs(sp - speed[c]) <= 0.25 * max(speed[c], 1e-9))
            settle = max(settle, choice_t[np.argmax(ok)] - ct[c]) if np.any(ok) else None
        row["settle"] = _round(settle, 3)
        rows.append(row)
    return rows
