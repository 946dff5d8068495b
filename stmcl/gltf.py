"""glTF 2.0 binary (.glb): a BVH skeleton as a skinned rig with one animation per clip, for engines and DCC tools.

Blender, Unreal, Unity, Godot and three.js load glTF; BVH they load badly or not at all. The file holds one node
per joint (End Sites included, so every joint position of the BVH is a node's), its OFFSET as the node's
translation in metres, a small octahedron per joint skinned to it (importers make an armature of a skin's
joints only when a mesh uses it, and it shows the rig in any viewer), and per clip an animation: each joint's
local rotation as quaternions, and translations where the BVH has position channels, at the clip's frame times
(LINEAR; the samples are the BVH's frames). glTF is Y-up, right-handed, in metres: every stage here works Y-up
in centimetres, so lengths are multiplied by ``scale`` = 0.01.
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct
from collections.abc import Iterable

import numpy as np

from .bvh import Skeleton
from .errors import StmclError
from .run import atomic_writer
from .skeleton import local_rotations, local_translations, quat_from_matrix

METRES_PER_CM = 0.01
OCTAHEDRON = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float32)
OCTAHEDRON_FACES = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
                            dtype=np.uint32)


class GltfError(StmclError):
    """A motion that cannot be written as glTF (no frames, a bad name)."""


def node_names(skeleton: Skeleton) -> list[str]:
    """The joints' names, made unique (glTF does not require it, but importers key bones by name)."""
    seen: dict[str, int] = {}
    out = []
    for name in skeleton.names:
        n = seen.get(name, 0)
        seen[name] = n + 1
        out.append(name if n == 0 else f"{name}.{n}")
    return out


def rest_positions(skeleton: Skeleton) -> np.ndarray:
    """Global joint positions [J, 3] of the rest pose (OFFSETs chained, no rotation): the skin's bind pose."""
    out = np.zeros((len(skeleton.joints), 3))
    for n, j in enumerate(skeleton.joints):
        out[n] = j.offset + (out[j.parent] if j.parent >= 0 else 0.0)
    return out


def local_quaternions(skeleton: Skeleton, values: np.ndarray) -> np.ndarray:
    """Every joint's local rotation [F, J, 4] as glTF holds it, (x, y, z, w), each frame's sign nearest the one
    before (:func:`continuous`): the .glb's rotation channels and the runtime graph's poses."""
    return continuous(quat_from_matrix(local_rotations(skeleton, values)))[..., [1, 2, 3, 0]]


def continuous(q: np.ndarray) -> np.ndarray:
    """Quaternions [F, ..., 4] with each frame's sign chosen nearest the one before, so that an importer's
    interpolation between two frames never takes the long way round."""
    q = q.copy()
    for f in range(1, len(q)):
        flip = np.sum(q[f] * q[f - 1], axis=-1) < 0
        q[f][flip] *= -1
    return q


class _Blob:
    """The glb's one binary buffer, its views and accessors."""

    def __init__(self, gltf):
        self.gltf, self.parts, self.size = gltf, [], 0

    def add(self, array: np.ndarray, kind: str, component: int, target=None, bounds: bool = False) -> int:
        import pygltflib  # pygltflib: ~0.05 s to import, only for .glb files

        data = np.ascontiguousarray(array).tobytes()
        self.gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=self.size, byteLength=len(data),
                                                          target=target))
        self.parts.append(data + b"\0" * (-len(data) % 4))
        self.size += len(data) + (-len(data) % 4)
        accessor = pygltflib.Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=component,
                                      count=len(array), type=kind)
        if bounds:
            flat = np.asarray(array).reshape(len(array), -1)
            accessor.min, accessor.max = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.gltf.accessors.append(accessor)
        return len(self.gltf.accessors) - 1

    def finish(self) -> bytes:
        import pygltflib  # pygltflib: ~0.05 s to import, only for .glb files

        blob = b"".join(self.parts)
        self.gltf.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
        return blob


def _rig(gltf, blob: _Blob, skeleton: Skeleton, scale: float) -> list[int]:
    """Joint nodes, the skin and its octahedra mesh; returns the joints' node indices."""
    import pygltflib  # pygltflib: ~0.05 s to import, only for .glb files

    names, J = node_names(skeleton), len(skeleton.joints)
    for n, j in enumerate(skeleton.joints):
        children = [k for k, c in enumerate(skeleton.joints) if c.parent == n]
        gltf.nodes.append(pygltflib.Node(name=names[n], translation=(j.offset * scale).tolist(),
                                         children=children or None))
    rest = rest_positions(skeleton) * scale
    extent = float(np.ptp(rest, axis=0).max()) if J > 1 else 1.0
    radius = max(0.015 * extent, 1e-4)
    vertices = (rest[:, None, :] + radius * OCTAHEDRON[None]).reshape(-1, 3).astype(np.float32)
    faces = (OCTAHEDRON_FACES[None] + 6 * np.arange(J, dtype=np.uint32)[:, None, None]).reshape(-1)
    joints = np.zeros((J * 6, 4), dtype=np.uint16)
    joints[:, 0] = np.repeat(np.arange(J), 6)
    weights = np.zeros((J * 6, 4), dtype=np.float32)
    weights[:, 0] = 1.0
    inverse_bind = np.tile(np.eye(4, dtype=np.float32), (J, 1, 1))
    inverse_bind[:, 3, :3] = -rest  # column-major: the translation is the fourth column, stored fourth
    attributes = pygltflib.Attributes(
        POSITION=blob.add(vertices, "VEC3", pygltflib.FLOAT, pygltflib.ARRAY_BUFFER, bounds=True),
        JOINTS_0=blob.add(joints, "VEC4", pygltflib.UNSIGNED_SHORT, pygltflib.ARRAY_BUFFER),
        WEIGHTS_0=blob.add(weights, "VEC4", pygltflib.FLOAT, pygltflib.ARRAY_BUFFER))
    indices = blob.add(faces, "SCALAR", pygltflib.UNSIGNED_INT, pygltflib.ELEMENT_ARRAY_BUFFER)
    gltf.meshes.append(pygltflib.Mesh(name="joints", primitives=[pygltflib.Primitive(attributes=attributes,
                                                                                  indices=indices)]))
    roots = [n for n, j in enumerate(skeleton.joints) if j.parent < 0]
    gltf.skins.append(pygltflib.Skin(name="skeleton", joints=list(range(J)), skeleton=roots[0],
                                     inverseBindMatrices=blob.add(inverse_bind, "MAT4", pygltflib.FLOAT)))
    gltf.nodes.append(pygltflib.Node(name="joints", mesh=0, skin=0))
    return roots + [len(gltf.nodes) - 1]


def _animation(gltf, blob: _Blob, skeleton: Skeleton, name: str, values: np.ndarray, fps: float,
               position_channels: str, scale: float, extras: dict | None):
    """One clip as an animation: rotation channels of the joints that rotate, translation channels of those
    with position channels."""
    import pygltflib  # pygltflib: ~0.05 s to import, only for .glb files

    F = len(values)
    if F < 1:
        raise GltfError(f"clip {name!r} has no frames")
    times = blob.add((np.arange(F) / fps).astype(np.float32), "SCALAR", pygltflib.FLOAT, bounds=True)
    rot = local_quaternions(skeleton, values)
    trans = local_translations(skeleton, values, position_channels) * scale
    samplers, channels = [], []
    for n, j in enumerate(skeleton.joints):
        kinds = [("rotation", rot[:, n], "VEC4")] if any(c.endswith("rotation") for c in j.channels) else []
        kinds += [("translation", trans[:, n], "VEC3")] if any(c.endswith("position") for c in j.channels) else []
        for path, data, kind in kinds:
            out = blob.add(data.astype(np.float32), kind, pygltflib.FLOAT)
            samplers.append(pygltflib.AnimationSampler(input=times, output=out, interpolation="LINEAR"))
            channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1,
                                                       target=pygltflib.AnimationChannelTarget(node=n, path=path)))
    gltf.animations.append(pygltflib.Animation(name=name, samplers=samplers, channels=channels,
                                               extras=extras or {}))


def write_glb(path, skeleton: Skeleton, clips: Iterable[tuple[str, np.ndarray]], fps: float,
              position_channels: str = "replace", scale: float = METRES_PER_CM, extras: dict | None = None,
              clip_extras: list[dict] | None = None) -> int:
    """Write ``clips`` [(name, channel values [F, C])] of ``skeleton`` at ``fps`` as one .glb, atomically;
    ``extras`` goes into the scene's extras, ``clip_extras[k]`` into animation k's. Returns the bytes written."""
    import pygltflib  # pygltflib: ~0.05 s to import, only for .glb files

    if os.path.splitext(os.fspath(path))[1].lower() != ".glb":
        raise GltfError(f"{path}: a glTF binary is named .glb")
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator="stmcl"))
    blob = _Blob(gltf)
    scene_nodes = _rig(gltf, blob, skeleton, scale)
    for k, (name, values) in enumerate(clips):
        _animation(gltf, blob, skeleton, name, np.asarray(values, dtype=np.float64), fps, position_channels, scale,
                   clip_extras[k] if clip_extras else None)
    gltf.scenes.append(pygltflib.Scene(name="stmcl", nodes=scene_nodes, extras=extras or {}))
    gltf.scene = 0
    binary = blob.finish()
    with atomic_writer(path) as f:
        return glb_container(f, json.dumps(plain(gltf), separators=(",", ":"), allow_nan=False), binary)


def plain(value):
    """pygltflib's objects as the JSON glTF holds: its fields by name, None and empty values left out (what
    ``GLTF2.save_to_bytes`` writes). Ours because pygltflib's own conversion deep-copies every leaf: on a
    third of a library (5,319 animations, ~150 k objects) it was 25 of the .glb's 29 s and most of its 1.8 GB."""
    kind = type(value)
    if value is None or kind in (int, float, str, bool):
        return value
    if kind in (list, tuple):
        return [plain(v) for v in value]
    if kind is dict:
        return {k: plain(v) for k, v in value.items()}
    names = _FIELD_NAMES.get(kind)
    if names is None:  # a dataclass's fields; pygltflib's Attributes is a plain class: its attributes
        names = _FIELD_NAMES[kind] = ([f.name for f in dataclasses.fields(value)] if dataclasses.is_dataclass(value)
                                      else None)
    items = vars(value).items() if names is None else ((n, getattr(value, n)) for n in names)
    return _kept({k: plain(v) for k, v in items})


_FIELD_NAMES: dict[type, list[str] | None] = {}


def _kept(fields: dict) -> dict:
    return {k: v for k, v in fields.items() if v is not None and not (isinstance(v, (list, dict, str)) and not v)}


def glb_container(f, text: str, binary: bytes) -> int:
    """The GLB container (glTF 2.0 spec, "Binary glTF Layout") written to the file ``f``: a 12-byte header, the
    JSON chunk padded with spaces and the BIN chunk padded with zeros, each to 4 bytes. Returns its size."""
    data = text.encode("utf-8")
    data += b" " * (-len(data) % 4)
    binary += b"\0" * (-len(binary) % 4)
    size = 12 + 8 + len(data) + 8 + len(binary)
    f.write(struct.pack("<4sII", b"glTF", 2, size))
    f.write(struct.pack("<I4s", len(data), b"JSON") + data)
    f.write(struct.pack("<I4s", len(binary), b"BIN\0"))
    f.write(binary)
    return size


__all__ = ["GltfError", "METRES_PER_CM", "local_quaternions", "node_names", "rest_positions", "write_glb"]
