"""Hubs: which match sets become hubs of the graph, and which of their members they keep.

Greedy, as the paper: hand-picked poses first, then the remaining match set that covers the most
distinct clips (then members); a member goes when it is farther than T from its set's medoid or when
its motion disagrees with the others' (the cut through it would jump). Frames are corpus-wide indices.
"""

from __future__ import annotations

import heapq
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..agreement import peeling
from ..errors import RunError
from ..graph_model import GraphEdges
from ..matchsets import MatchSets, PairMemo, medoid_of
from ..run import read_json


class GraphError(RunError):
    """Bad graph input or a graph that cannot be built (no hubs, nothing left after pruning)."""


@dataclass
class Hub:
    id: int
    seed: int  # the frame whose match set it is
    members: np.ndarray  # corpus frames
    medoid: int
    distance_to_medoid: np.ndarray
    outliers: list = field(default_factory=list)  # [(frame, distance to the medoid, reason)] dropped
    by_hand: bool = False
    splits_long_edge: bool = False  # added inside an edge that was too long (two members suffice)
    joins_components: int = 0  # members added to join strongly connected components (HubChooser.join_components)


def block_frames(frames: np.ndarray, clip_of: np.ndarray, clip_starts: np.ndarray, gap: int) -> np.ndarray:
    """Every frame within the min gap of one of ``frames`` in the same clip."""
    out = []
    for f in frames:
        c = clip_of[f]
        lo, hi = max(clip_starts[c], f - gap + 1), min(clip_starts[c + 1], f + gap)
        out.append(np.arange(lo, hi))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def one_per_neighbourhood(members: np.ndarray, closeness: np.ndarray, seed: int, clip_of: np.ndarray,
                          gap: int) -> np.ndarray:
    """The members kept when each goes that lies within the min gap of an earlier one in its clip, in the order
    seed first, then closest to it (then frame): sorted. Only members with a clip neighbour within the gap can
    go, so only those are walked in that order (a set's members are mostly alone in their neighbourhoods)."""
    m = np.asarray(members, dtype=np.int64)
    if len(m) < 2:
        return m
    clip = clip_of[m]  # m is sorted, so each clip's members are neighbours in it
    near = (np.diff(m) < gap) & (clip[1:] == clip[:-1])
    crowded = np.zeros(len(m), dtype=bool)
    crowded[1:] |= near
    crowded[:-1] |= near
    if not crowded.any():
        return m
    keep = ~crowded
    kept: dict = {}  # clip → its crowded members kept so far
    order = np.lexsort((m, closeness, m != seed))
    for k in order[crowded[order]]:
        same_clip = kept.setdefault(int(clip[k]), [])
        if all(abs(int(m[k]) - f) >= gap for f in same_clip):
            same_clip.append(int(m[k]))
            keep[k] = True
    return m[keep]


class HubChooser:
    """Greedy hubs: hand-picked first, then the best remaining match set (distinct clips, then members);
    then, for responsive graphs, extra hubs inside edges that are too long (:meth:`split_long_edges`).

    A member already taken (or within the min gap of a taken member in its clip) is not
    available; members farther than T from the set's medoid are dropped unless keep_outliers, and
    so, one at a time, is the member whose motion disagrees most with the others
    (``disagreement(members, medoid)``, see :class:`MotionAgreement`) while that exceeds ``motion_bound``.
    ``memo``, a :class:`PairMemo` of ``distance``'s alignments when given, computes each candidate set's
    pairs at once.
    """

    def __init__(self, sets: MatchSets, distance, threshold: float, gap: int, keep_outliers: bool = False,
                 disagreement=None, motion_bound: float = float("inf"), memo: PairMemo | None = None):
        self.sets, self.distance, self.threshold, self.gap = sets, distance, threshold, gap
        self.keep_outliers, self.disagreement, self.motion_bound = keep_outliers, disagreement, motion_bound
        self.memo = memo
        self.available = np.ones(len(sets.members), dtype=bool)
        self.hubs: list[Hub] = []

    # Sets of at least PEEL_FROM members drop their disagreeing members by a peeling of one cut matrix, checked
    # again exactly once PEEL_SHARE of them have gone, the medoid moved, or it passes: the one-at-a-time loop
    # costs O(J·M³) for a set that fails, which on a whole library's sets of a thousand members was graph's time.
    # They must first agree around their seed (_agree_around), before their pair table.
    PEEL_FROM = 64
    PEEL_SHARE = 0.25

    def make(self, seed: int, hand: bool, min_members: int) -> Hub | None:
        """The hub of seed's match set (available members only), or None when too few members stay."""
        sets, gap, available, distance = self.sets, self.gap, self.available, self.distance
        m = sets.members[seed]
        m = m[available[m]]
        if not available[seed]:
            return None
        most_alike: Any = getattr(self.disagreement, "most_alike", None)
        feet_decide = (most_alike is not None and not hand and not self.keep_outliers
                       and np.isfinite(self.motion_bound))
        if feet_decide and most_alike(m) < min_members:
            return None  # as below, before the set's pair table: the members only go from here
        closeness = (self.memo.distances_from(seed, m) if self.memo is not None
                     else distance(np.full(len(m), seed), m))
        m = one_per_neighbourhood(m, closeness, seed, sets.clip_of, gap)
        outliers = []
        if feet_decide and most_alike(m) < min_members:
            return None  # every member left must land and lift its feet as the medoid does: too few can
        if (feet_decide and hasattr(self.disagreement, "cuts") and len(m) >= self.PEEL_FROM
                and not self._agree_around(m, seed, min_members)):
            return None
        if self.memo is not None:
            self.memo.prepare(m)

        def motion(m, medoid):  # each member's worst cut
            if self.disagreement is None or len(m) <= 1:
                return np.zeros(len(m))
            dev = self.disagreement(m, medoid)
            dev[hand & (m == seed)] = 0.0
            return dev

        fewest = 1 if hand else min_members
        while True:  # drop members farther than T from the medoid until none is (a hand-picked seed stays)
            if len(m) < fewest:
                return None  # what remains would be dropped below anyway: stop dropping
            square = self.memo.square(m) if self.memo is not None else None
            mi, row = medoid_of(m, distance, square)
            far = (row > self.threshold) & ~(hand & (m == seed))
            if self.keep_outliers:
                outliers = [(int(f), float(d), "distance") for f, d in zip(m[far], row[far])]
                outliers += [(int(f), float(d), "motion") for f, d, x in zip(m, row, motion(m, m[mi]))
                             if x > self.motion_bound]
                break
            if far.any():
                outliers += [(int(f), float(d), "distance") for f, d in zip(m[far], row[far])]
                m = m[~far]
                continue
            if square is not None and hasattr(self.disagreement, "around") and len(m) > 1:
                dropped = self._drop_around(m, mi, square, hand & (m == seed), fewest)
                if not dropped:
                    break
                outliers += [(int(m[k]), float(row[k]), "motion") for k in dropped]
                m = np.delete(m, dropped)
                continue
            dev = motion(m, m[mi])  # no pair table or no per-medoid checks: one member at a time
            worst = int(np.argmax(dev))
            if dev[worst] <= self.motion_bound:
                break
            outliers.append((int(m[worst]), float(row[worst]), "motion"))
            m = np.delete(m, worst)
        if len(m) < fewest:
            return None
        return Hub(len(self.hubs), int(seed), m, int(m[mi]), row, outliers, hand)

    def _drop_around(self, m: np.ndarray, mi: int, square: np.ndarray, keep: np.ndarray, fewest: int) -> list[int]:
        """The members (indices into m) that the drop loop of :meth:`make` drops, in order, while the medoid m[mi]
        stays: each check from the same turned terms (:class:`CutsAround`), the medoid from the members'
        distances (``square``) after each drop, the same decisions to the bit at a fraction of a full pass's
        cost. Empty when the members pass; it stops where the medoid moves or fewer than ``fewest`` are left
        (the caller then checks again from the top), or after a peeling (a large set: :func:`peeling`'s loop)."""
        around = self.disagreement.around(m, int(m[mi]))
        return around.drop_loop(square, mi, keep, fewest, self.motion_bound, self.PEEL_FROM, self.PEEL_SHARE)

    def _agree_around(self, m: np.ndarray, seed: int, min_members: int) -> bool:
        """Whether min_members of a large set can move alike around its seed (the drop loop below, with the seed
        standing in for the medoid and the members that plant their feet as it does): a set that cannot is
        dropped before its pair table, O(n²) alignments, which on a whole library was most of a failing set's
        cost. The seed matched every member, so it is near the medoid, and a medoid turns the members by about
        one rotation more, which moves no member's cuts against the others'."""
        feet = self.disagreement.feet
        same = m[feet[m] == feet[seed]] if feet is not None else m
        if len(same) < min_members:
            return True  # the seed's feet are not the set's: the exact loop decides
        around, alive = self.disagreement.around(same, seed), np.ones(len(same), dtype=bool)
        while alive.sum() >= min_members:
            dev, matrix = around.cuts(alive)  # every member plants its feet as the seed: a matrix
            worst = int(np.argmax(dev))
            if dev[worst] <= self.motion_bound:
                return True
            index = np.flatnonzero(alive)  # then a peeling of this matrix (no medoid yet: the seed stands in)
            went = peeling(matrix, None, np.zeros(len(index), dtype=bool), worst, min_members, self.PEEL_SHARE,
                           self.motion_bound)
            alive[index[went]] = False
        return False

    def take(self, hub: Hub) -> None:
        self.hubs.append(hub)
        self.available[hub.members] = False
        self.available[block_frames(hub.members, self.sets.clip_of, self.sets.clip_starts, self.gap)] = False

    def choose(self, min_members: int = 3, max_hubs: int | None = None, by_hand: list[int] | None = None,
               hubs_only: bool = False, progress=None) -> list[Hub]:
        """Hand-picked hubs, then (unless hubs_only) greedy ones until no set of min_members is left;
        ``progress(steps, length)`` wraps the greedy steps (one per candidate set taken from the queue)."""
        sets, available = self.sets, self.available
        for seed in by_hand or []:
            if not available[seed]:
                raise GraphError(f"hand-picked hub at corpus frame {seed} lies within the min gap of an earlier "
                                 "hub's member; pick poses farther apart")
            hub = self.make(seed, True, min_members)
            assert hub is not None  # a hand-picked seed is never dropped: its hub keeps it at least
            self.take(hub)
        if hubs_only:
            return self.hubs
        clips, counts = sets.scores()
        heap = [(-int(c), -int(k), int(f)) for f, (c, k) in enumerate(zip(clips, counts)) if k >= min_members]
        heapq.heapify(heap)
        steps = self._greedy(heap, min_members, max_hubs)
        for _ in progress(steps, len(heap)) if progress is not None else steps:
            pass
        return self.hubs

    def _greedy(self, heap: list, min_members: int, max_hubs: int | None):
        """The greedy hubs from the queue of (−clips, −members, frame), best first; yields after each step."""
        sets, available = self.sets, self.available
        while heap and (max_hubs is None or len(self.hubs) < max_hubs):
            neg_clips, neg_count, f = heapq.heappop(heap)
            yield f
            if not available[f]:
                continue
            clips, count = sets.score(f, available)
            if (clips, count) != (-neg_clips, -neg_count):  # stale score: requeue with the current one
                if count >= min_members:
                    heapq.heappush(heap, (-clips, -count, f))
                continue
            hub = self.make(f, False, min_members)
            if hub is None:
                available[f] = False
                continue
            self.take(hub)

    def split_long_edges(self, max_frames: int, max_hubs: int | None = None, min_members: int = 2) -> int:
        """Extra hubs inside edges longer than max_frames, longest edge first: at the frame of the edge whose
        available match set is best (distinct clips, then members; then nearest the middle), at least the
        min gap from the edge's ends. Two members suffice (``--min-members`` is for the greedy hubs): such a
        hub joins its clip to another one, so the character can leave the long clip there. Returns how many."""
        sets, gap = self.sets, max(self.gap, 1)
        added, tried = 0, np.zeros(len(sets.members), dtype=bool)
        while max_hubs is None or len(self.hubs) < max_hubs:
            edges = build_edges(self.hubs, sets.clip_of, sets.clip_starts)
            long = np.flatnonzero(edges.frames > max_frames)
            long = long[np.lexsort((edges.clip[long], -edges.frames[long]))]  # longest first, then by clip
            hub = None
            for clip, start, end in zip(*(a[long].tolist() for a in (edges.clip, edges.start, edges.end))):
                c0 = int(sets.clip_starts[clip])
                inside = np.arange(c0 + start + gap, c0 + end - gap + 1)
                inside = inside[self.available[inside] & ~tried[inside]]
                middle = c0 + (start + end) / 2
                scored = sorted((*(-x for x in sets.score(int(f), self.available)), abs(f - middle), int(f))
                                for f in inside)
                for neg_clips, neg_count, _, f in scored:
                    if -neg_count < min_members:
                        continue  # sorted by clips first: a later frame may still have members enough
                    tried[f] = True
                    hub = self.make(f, False, min_members)
                    if hub is not None:
                        break
                if hub is not None:
                    break
            if hub is None:
                return added
            hub.splits_long_edge = True
            self.take(hub)
            added += 1
        return added

    JOIN_TRIES = 64  # candidates tried per component and join (each a motion-agreement check)

    def join_components(self, max_frames: int | None = None) -> int:
        """Join strongly connected components: a hub of one gets a member inside an edge of another, at a
        frame that matched one of its members (it is in that member's match set), lies within T of its
        medoid, is available (the min gap from every hub frame) and moves like its members (the rules every
        member meets). That member splits the other component's edge, so each reaches the other and they
        become one. The first component (most frames) is joined with the others, the largest first; edges
        longer than ``max_frames`` count for nothing (pruning drops them). Returns how many members joined."""
        sets, added = self.sets, 0
        rejected: set[tuple[int, int]] = set()  # (hub, frame) pairs whose motion disagreed
        while True:
            edges = build_edges(self.hubs, sets.clip_of, sets.clip_starts)
            if max_frames is not None:
                edges = edges.take(edges.frames <= max_frames)
            components = edges.strong_components(len(self.hubs))
            if len(components) < 2 or not self._join_one(components, edges, rejected):
                return added
            added += 1

    def _join_one(self, components: list, edges: GraphEdges, rejected: set) -> bool:
        """Add the best joining member to a hub (see join_components); False when no candidate passes."""
        sets, available = self.sets, self.available
        inside = np.full(len(sets.members), -1, dtype=np.int64)  # frame → the component whose edge holds it
        comp_of = np.full(len(self.hubs), -1, dtype=np.int64)
        for n, c in enumerate(components):
            comp_of[list(c.hubs)] = n
            held = edges.take([edges.index_of(i) for i in c.edges])
            for clip, start, end in zip(held.clip.tolist(), held.start.tolist(), held.end.tolist()):
                c0 = int(sets.clip_starts[clip])
                inside[c0 + start + 1:c0 + end] = n
        hub_ids: list[int] = []
        found: list[np.ndarray] = []
        for hub in self.hubs:
            k = int(comp_of[hub.id])
            if k < 0:
                continue
            near = np.unique(np.concatenate([sets.members[f] for f in hub.members]))
            near = near[available[near] & (inside[near] >= 0) & (inside[near] != k)]
            near = near[(inside[near] == 0) | (k == 0)]  # every join involves the first component
            hub_ids += [hub.id] * len(near)
            found.append(near)
        if not hub_ids:
            return False
        hubs, frames = np.array(hub_ids), np.concatenate(found)
        d = np.asarray(self.distance(np.array([self.hubs[i].medoid for i in hubs]), frames), dtype=np.float64)
        other = np.maximum(comp_of[hubs], inside[frames])  # the component joined to the first
        order = [i for i in np.lexsort((frames, d, other)) if d[i] <= self.threshold
                 and (int(hubs[i]), int(frames[i])) not in rejected]
        tries: Counter = Counter()
        for i in order:
            if tries[other[i]] >= self.JOIN_TRIES:
                continue
            tries[other[i]] += 1
            hub, g = self.hubs[int(hubs[i])], int(frames[i])
            members = np.append(hub.members, g)
            if (not self.keep_outliers and self.disagreement is not None
                    and float(np.max(self.disagreement(members, hub.medoid))) > self.motion_bound):
                rejected.add((hub.id, g))
                continue
            keep = np.argsort(members)
            hub.members = members[keep]
            hub.distance_to_medoid = np.append(hub.distance_to_medoid, d[i])[keep]
            hub.joins_components += 1
            available[g] = False
            available[block_frames(np.array([g]), sets.clip_of, sets.clip_starts, self.gap)] = False
            return True
        return False


def choose_hubs(sets: MatchSets, distance, threshold: float, gap: int, min_members: int = 3,
                max_hubs: int | None = None, by_hand: list[int] | None = None, hubs_only: bool = False,
                keep_outliers: bool = False, disagreement=None, motion_bound: float = float("inf")) -> list[Hub]:
    """:meth:`HubChooser.choose` in one call (no long-edge splitting)."""
    chooser = HubChooser(sets, distance, threshold, gap, keep_outliers, disagreement, motion_bound)
    return chooser.choose(min_members, max_hubs, by_hand, hubs_only)


def suggest(sets: MatchSets, count: int, gap: int, min_members: int = 1) -> list[int]:
    """The best candidate frames (distinct clips, then members), none within the min gap of an earlier one's members."""
    clips, sizes = sets.scores()
    scored = np.lexsort((np.arange(len(clips)), -sizes, -clips))
    out: list[int] = []
    seen = np.zeros(len(sets.members), dtype=bool)
    for f in scored:
        if len(out) >= count or sizes[f] < min_members:
            break
        if seen[f]:
            continue
        out.append(int(f))
        seen[block_frames(sets.members[f], sets.clip_of, sets.clip_starts, gap)] = True
    return out


def build_edges(hubs: list[Hub], clip_of: np.ndarray, clip_starts: np.ndarray) -> GraphEdges:
    """Consecutive hub frames along each clip → directed edges (self-loops included), ids 0 … n−1 by frame."""
    hub_of = {}
    for h in hubs:
        for f in h.members:
            hub_of[int(f)] = h.id
    frames = np.array(sorted(hub_of), dtype=np.int64)
    hub_at = np.array([hub_of[f] for f in frames.tolist()], dtype=np.int64)
    same_clip = np.flatnonzero(clip_of[frames[:-1]] == clip_of[frames[1:]])
    a, b = frames[same_clip], frames[same_clip + 1]
    clip = clip_of[a].astype(np.int64)
    return GraphEdges(np.arange(len(a)), hub_at[same_clip], hub_at[same_clip + 1], clip, a - clip_starts[clip],
                      b - clip_starts[clip], np.full(len(a), -1))


def parse_hubs_file(path, clip_names: list[str], clip_frames: list[int], fps: float, clip_starts) -> list[int]:
    """Hand-picked poses → corpus frames. Entries: {"clip": name, "frame": n} or {"clip": name, "time": s}."""
    data = read_json(path, GraphError, f"--hubs {path}")
    if isinstance(data, dict) and "hubs" in data:
        data = data["hubs"]
    if not isinstance(data, list):
        raise GraphError(f"--hubs {path}: expected a list of {{\"clip\": name, \"frame\": n | \"time\": s}}")
    index = {n: i for i, n in enumerate(clip_names)}
    out = []
    for n, entry in enumerate(data):
        if not isinstance(entry, dict) or "clip" not in entry or ("frame" in entry) == ("time" in entry):
            raise GraphError(f"--hubs {path}: entry {n} must be {{\"clip\": name, \"frame\": n}} or "
                             f"{{\"clip\": name, \"time\": seconds}}, not {entry!r}")
        clip = entry["clip"]
        if clip not in index:
            raise GraphError(f"--hubs {path}: entry {n}: no clip named {clip!r} in this run")
        c = index[clip]
        frames = clip_frames[c]
        value = entry.get("frame", entry.get("time"))
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise GraphError(f"--hubs {path}: entry {n}: frame/time must be a finite number, not {value!r}")
        if "frame" in entry:
            if float(value) != int(value):
                raise GraphError(f"--hubs {path}: entry {n}: frame {value!r} is not a whole number")
            frame = int(value)
            ok = 0 <= frame < frames
        else:  # a time picks the nearest frame; the last frame covers half a frame past it
            ok = 0 <= value <= (frames - 0.5) / fps
            frame = min(int(round(value * fps)), frames - 1)
        if not ok:
            what = f"frame {value}" if "frame" in entry else f"time {value} s"
            raise GraphError(f"--hubs {path}: entry {n}: {what} is not in clip {clip!r} "
                             f"(frames 0–{frames - 1}, times 0–{(frames - 1) / fps:.3f} s)")
        out.append(int(clip_starts[c] + frame))
    return out


__all__ = ["GraphError", "Hub", "HubChooser", "build_edges", "choose_hubs", "one_per_neighbourhood", "parse_hubs_file",
           "suggest"]
