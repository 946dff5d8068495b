"""Motions planned on the snapped graph: random walks, path following, target reaching, steering.

A motion is a walk e1, e2, … in the snapped graph (``stmcl snap``): the snapped clip of e1, then
the clip of e2 rigidly aligned (rotation about y, floor translation) so that its first frame lands
on the previous clip's last frame, that shared frame written once, and so on.

Floor frames. A pose's *floor frame* is the floor transform T(ψ, x, z) (stmcl.pose's convention)
whose origin is the motion root's floor position and whose heading ψ is the root's facing
direction, ψ = atan2(f_x, f_z) (0 = facing +Z, 90° = facing +X). The facing axis f is the root-local
axis (±x, ±y, ±z) whose floor projection best follows the root's velocity over the snapped clips.
Floor frames are equivariant (frame(T·pose) = T·frame(pose)), so one number triple per clip end
describes where an edge takes the character: planning works on

    D_e      = F(e, first)⁻¹ · F(e, last)               edge displacement in its start frame
    M(e, e') = F(e, first)⁻¹ · A(e, e') · F(e', first)  start frame of e' in e's start frame

(A: the junction's alignment, the same one synthesis applies; M = D_e exactly when the two clips
share the hub pose, as snapped clips do) and on each edge's root trajectory in its start frame.
Planning never touches poses; only :func:`synthesize` does.

Headings are degrees in that convention everywhere in the CLI; lengths are corpus units.

The package, by concern: ``graph`` (loading the snapped graph, edge selections), ``walks`` (walks, their
synthesis, random walks), ``paths`` (path following), ``target``, ``commands`` (steering scripts),
``pictures`` (preview, GIF), ``stage`` (the ``stmcl synth`` stage); ``common`` holds what they share.
"""

from .commands import command_report, plan_commands, read_commands_csv  # noqa: F401
from .common import SynthError  # noqa: F401
from .graph import (SnappedGraph, clips_by_label, clips_by_pattern, load_graph, read_labels_csv,  # noqa: F401
                    restrict_edges)
from .paths import (FloorPath, PathSearch, path_progress, plan_path, read_path_csv,  # noqa: F401
                    shape_paths)
from .pictures import draw_gif, draw_preview, gif_timing, image_format, preview_title  # noqa: F401
from .stage import MODES, SynthMotion, SynthOptions, synth, synth_motion  # noqa: F401
from .target import parse_target, plan_target  # noqa: F401
from .walks import (Walk, frames_to_path_end, junction_frames, placements, plan_random_walk, root_track, synthesize,  # noqa: F401
                    walk_frames)

__all__ = ["MODES", "FloorPath", "PathSearch", "SnappedGraph", "SynthError", "SynthMotion", "SynthOptions", "Walk", "clips_by_label",
           "clips_by_pattern", "command_report", "draw_gif", "draw_preview", "gif_timing", "image_format",
           "junction_frames", "load_graph", "parse_target", "path_progress", "placements", "plan_commands",
           "plan_path", "plan_random_walk", "plan_target", "preview_title", "read_commands_csv", "read_labels_csv",
           "read_path_csv", "restrict_edges", "root_track", "shape_paths", "synth", "synth_motion", "synthesize", "walk_frames"]
