"""Blender's own glTF importer reading a .glb: run as `blender -b --factory-startup --python THIS -- FILE.glb OUT.json`.

Writes, per imported action (one per glTF animation), every key frame's bone head positions in world space
(Blender's Z-up coordinates, as the importer turns glTF's Y-up), so a test can compare them with stmcl's FK.
"""

import json
import sys

import bpy

path, out = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path, import_shading="FLAT")  # NORMALS (the default) fails on numpy 1.24 (np.bool)
armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
result = {"armatures": len(armatures), "fps": bpy.context.scene.render.fps,
          "meshes": sum(o.type == "MESH" for o in bpy.data.objects), "actions": {}}
if armatures:
    arm = armatures[0]
    for action in bpy.data.actions:
        arm.animation_data.action = action
        keys = sorted({k.co.x for fc in action.fcurves for k in fc.keyframe_points})
        frames = []
        for x in keys:
            bpy.context.scene.frame_set(int(x), subframe=x - int(x))
            frames.append({pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones})
        result["actions"][action.name] = {"keys": keys, "frames": frames}
with open(out, "w") as f:
    json.dump(result, f)
