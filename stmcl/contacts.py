"""Foot contacts: which joints are feet, when a foot is planted, and the legs that plant it.

One model for every stage: ``stmcl match`` keeps only matches whose feet agree (contact_states),
``stmcl graph`` keeps hub members whose feet land and lift with the medoid's (foot_plants), ``stmcl snap``
pins the planted joints (planted_joints, find_legs). A foot joint is planted when it is low (within 6 %
of the body height of the floor) and slow (under 15 % of the body height per second horizontally).
A leaf module: it imports no stage.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import RunError

if TYPE_CHECKING:
    from .corpus import Corpus

log = logging.getLogger(__name__)

FLICKER_FRAMES = 2  # a contact dropping out for at most this many frames, the joint standing still, is one


class ContactError(RunError):
    """Feet that cannot be found or named (``--feet``)."""


FOOT_PATTERN = re.compile(r"(foot|toe|ankle)", re.IGNORECASE)


def _side(name: str) -> str | None:
    """'L', 'R' or None from a joint name: Left/Right anywhere, or an L/R word (Foot_L, LFoot, l_toe)."""
    low = name.lower()
    if "left" in low:
        return "L"
    if "right" in low:
        return "R"
    words = [w.lower() for w in re.split(r"[^A-Za-z]+|(?<=[a-z])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", name) if w]
    if "l" in words:
        return "L"
    if "r" in words:
        return "R"
    return None


def find_feet(names: list[str], given: str | None = None) -> dict[str, list[int]]:
    """{'L': [joint indices], 'R': [...]}: by --feet 'L=a,b;R=c,d' / 'a,b,c,d', or by name."""
    index = {n: i for i, n in enumerate(names)}
    feet: dict[str, list[int]] = {"L": [], "R": []}
    if given:
        for part in [p for p in re.split(r"[;,]", given) if p.strip()]:
            part = part.strip()
            side = None
            if "=" in part:
                side, part = (x.strip() for x in part.split("=", 1))
                side = side.upper()[:1]
            if part not in index:
                raise ContactError(f"--feet: unknown joint {part!r}")
            side = side or _side(part)
            if side not in feet:
                raise ContactError(f"--feet: cannot tell the side of {part!r}; write L=NAME or R=NAME")
            feet[side].append(index[part])
    else:
        for n, name in enumerate(names):
            if FOOT_PATTERN.search(name) and not name.endswith("_End"):
                side = _side(name)
                if side:
                    feet[side].append(n)
    if not feet["L"] or not feet["R"]:
        raise ContactError("cannot find the feet by name (Foot/Toe/Ankle with Left/Right or L/R); "
                         "give them with --feet L=LeftFoot,LeftToe;R=RightFoot,RightToe")
    return feet


@dataclass
class ContactModel:
    feet: dict
    floor: float
    height_limit: float
    speed_limit: float  # length units per second
    body_height: float

    def describe(self, names) -> dict:
        return {"feet": {s: [names[i] for i in v] for s, v in self.feet.items()}, "floor": self.floor,
                "height_limit": self.height_limit, "speed_limit": self.speed_limit,
                "body_height": self.body_height}

    @classmethod
    def from_description(cls, d: dict, names) -> "ContactModel":
        """The model a run recorded with describe() (the manifest's "contacts")."""
        index = {n: i for i, n in enumerate(names)}
        return cls({s: [index[j] for j in v] for s, v in d["feet"].items()}, d["floor"], d["height_limit"],
                   d["speed_limit"], d["body_height"])


def horizontal_speed(positions: np.ndarray, fps: float) -> np.ndarray:
    """Per-frame floor-plane speed of points [F, ..., 3]: the slower of the steps on either side of a
    frame (robust at the ends of a plant), one-sided at a clip's ends; zero for a one-frame clip."""
    speed = np.zeros(positions.shape[:-1])
    if positions.shape[0] > 1:
        step = np.linalg.norm(np.diff(positions[..., [0, 2]], axis=0), axis=-1) * fps
        speed[0], speed[-1] = step[0], step[-1]
        speed[1:-1] = np.minimum(step[:-1], step[1:])
    return speed


def contact_model(corpus: Corpus, feet: dict, height_fraction=0.06, speed_fraction=0.15) -> ContactModel:
    """Floor = 1% quantile of foot heights over the corpus (an exporter's vertical offset is harmless);
    thresholds scale with body height (98% quantile of the highest joint above that floor):
    planted = height < 6% of body height (≈10 cm) and horizontal speed < 15% of it per second (≈25 cm/s)."""
    pos = corpus.positions
    foot_joints = feet["L"] + feet["R"]
    floor = float(np.quantile(pos[:, foot_joints, 1], 0.01))
    body = float(np.quantile(pos[:, :, 1].max(axis=1), 0.98) - floor)
    body = body if body > 0 else 1.0
    return ContactModel(feet, floor, height_fraction * body, speed_fraction * body, body)


def contact_states(corpus: Corpus, model: ContactModel) -> np.ndarray:
    """Per corpus frame a string 'LR', 'L-', '-R' or '--' (planted feet)."""
    out = []
    for clip in corpus.clips:
        pos = clip.positions
        vel = horizontal_speed(pos, corpus.fps)
        planted = {}
        for side, joints in model.feet.items():
            low = pos[:, joints, 1] - model.floor < model.height_limit
            slow = vel[:, joints] < model.speed_limit
            planted[side] = np.any(low & slow, axis=1)
        out += [("L" if a else "-") + ("R" if b else "-") for a, b in zip(planted["L"], planted["R"])]
    return np.array(out)


RISE_FRACTION = 0.25  # a joint rising faster than this share of the speed limit is lifting off


@dataclass
class Leg:
    hip: int
    knee: int
    ankle: int
    toe: int | None


def find_legs(skeleton, feet: dict) -> dict[str, Leg]:
    """Per side, the ankle (the foot joint highest in the hierarchy), its knee and hip, and a toe below it."""
    depth = skeleton.depths
    legs = {}
    for side, joints in feet.items():
        joints = [j for j in joints if not skeleton.joints[j].end_site]
        if not joints:
            continue
        ankle = min(joints, key=lambda j: (depth[j], j))
        knee = skeleton.joints[ankle].parent
        hip = skeleton.joints[knee].parent if knee >= 0 else -1
        if knee < 0 or hip < 0:
            log.warning("no two-bone chain above %s: foot plants of side %s are not cleaned",
                        skeleton.joints[ankle].name, side)
            continue
        toes = [j for j in joints if j != ankle and skeleton.joints[j].parent == ankle]
        legs[side] = Leg(hip, knee, ankle, toes[0] if toes else None)
    return legs


def plant_intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(a, b)] inclusive runs of True."""
    out, start = [], None
    for t, m in enumerate(mask):
        if m and start is None:
            start = t
        if not m and start is not None:
            out.append((start, t - 1))
            start = None
    if start is not None:
        out.append((start, len(mask) - 1))
    return out


def planted_joints(positions: np.ndarray, legs: dict, model, fps: float) -> dict:
    """{side: {joint: bool[F]}}: the match stage's rule (low, slow horizontally), per foot joint, and
    not rising — a heel lifting about planted toes is not planted, so it is not pinned down; a
    contact dropping out for a frame or two where the joint stays put is one contact."""
    out: dict[str, dict[int, np.ndarray]] = {}
    n = positions.shape[0]
    for side, leg in legs.items():
        out[side] = {}
        for j in [leg.ankle] + ([leg.toe] if leg.toe is not None else []):
            p = positions[:, j]
            speed = horizontal_speed(p, fps)
            rise = np.zeros(n)
            if n > 1:
                up = np.diff(p[:, 1]) * fps
                rise[:-1] = up
                rise[-1] = up[-1]
            down = ((p[:, 1] - model.floor < model.height_limit) & (speed < model.speed_limit)
                    & (rise < RISE_FRACTION * model.speed_limit))
            out[side][j] = _fill_flicker(down, p, model.speed_limit / fps)
    return out


def _fill_flicker(down: np.ndarray, p: np.ndarray, step: float, gap: int = FLICKER_FRAMES) -> np.ndarray:
    """A contact that drops out for at most ``gap`` frames while the joint stays where it stood
    (within the slow-speed limit per frame) is one contact: pinned as one, not as two."""
    out = down.copy()
    runs = plant_intervals(down)
    for (_, b0), (a1, _) in zip(runs, runs[1:]):
        if a1 - b0 - 1 <= gap and np.linalg.norm((p[a1] - p[b0])[[0, 2]]) <= step * (a1 - b0):
            out[b0 + 1:a1] = True
    return out


def foot_plants(corpus, model) -> np.ndarray:
    """Per corpus frame, which foot joints (ankle, toe of each leg) are planted, as `stmcl snap` pins
    them: a bit per joint."""
    legs = find_legs(corpus.skeleton, model.feet)
    out = []
    for clip in corpus.clips:
        down = planted_joints(clip.positions, legs, model, corpus.fps)
        masks = [m for side in sorted(down) for _, m in sorted(down[side].items())]
        out.append(sum(m.astype(np.int64) << i for i, m in enumerate(masks)) if masks
                   else np.zeros(clip.frames, np.int64))
    return np.concatenate(out)
