# Run by `cargo xtask blender` as `blender --background --factory-startup --python THIS -- DIR NAME…`.
# For each NAME: imports DIR/NAME-take.glb (our GLB with a morph-weight animation), checks that
# the shape keys carry the names in DIR/NAME-take.json and that the animation's keys equal its
# weights to 1e-4; then imports DIR/NAME.glb and exports it again as DIR/NAME-blender.glb, a file
# no code of ours wrote, for xtask to read back. Prints one JSON line per check; exits 1 on failure.
import json
import sys

import bpy
import numpy

# Debian 12 pairs Blender 3.4 with NumPy 1.24, which dropped the `np.bool` alias its glTF add-on
# still uses.
if not hasattr(numpy, "bool"):
    numpy.bool = bool

args = sys.argv[sys.argv.index("--") + 1:]
folder, names = args[0], args[1:]
failed = False


def reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)


for name in names:
    expected = json.load(open(f"{folder}/{name}-take.json"))
    reset()
    bpy.ops.import_scene.gltf(filepath=f"{folder}/{name}-take.glb")
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    keys = meshes[0].data.shape_keys
    blocks = [b.name for b in keys.key_blocks][1:]  # the first is the basis
    names_ok = blocks == expected["names"]
    worst = 0.0
    frames = 0
    action = keys.animation_data.action if keys.animation_data else None
    if action is None:
        names_ok = False
    else:
        for curve in action.fcurves:
            # data_path is key_blocks["NAME"].value
            shape = curve.data_path.split('"')[1]
            column = expected["names"].index(shape)
            points = list(curve.keyframe_points)
            frames = max(frames, len(points))
            for f, point in enumerate(points):
                worst = max(worst, abs(point.co[1] - expected["weights"][f][column]))
                # The curve evaluated at the key's frame, as Blender plays it.
                worst = max(worst, abs(curve.evaluate(point.co[0]) - expected["weights"][f][column]))
    ok = names_ok and frames == len(expected["weights"]) and worst <= 1e-4
    failed = failed or not ok
    print(json.dumps({"check": "import", "rig": name, "ok": ok, "shape_keys": len(blocks),
                      "frames": frames, "worst_weight_difference": worst}), flush=True)

    reset()
    bpy.ops.import_scene.gltf(filepath=f"{folder}/{name}.glb")
    bpy.ops.export_scene.gltf(filepath=f"{folder}/{name}-blender.glb", export_format="GLB",
                              export_animations=False, export_morph=True)
    print(json.dumps({"check": "export", "rig": name, "file": f"{folder}/{name}-blender.glb"}), flush=True)

sys.exit(1 if failed else 0)
