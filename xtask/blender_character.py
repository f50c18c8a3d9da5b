# Run by `cargo xtask blender` as `blender --background --factory-startup --python THIS -- MODE DIR`.
# MODE `build`: makes a character as rigged avatars are made — DIR/ben.glb's head and a teeth
# mesh with its own `jawOpen` and `mouthSmile` shape keys, both skinned (armature modifier,
# parented) under an armature that is scaled non-uniformly and moved — writes every mesh's
# world-space vertices as Blender evaluates them (DIR/avatar-blender.json, glTF's Y-up axes)
# and exports DIR/avatar.glb. MODE `read` [FILE]: imports DIR/FILE (default avatar-take.glb, the
# character with a take we added) and prints each mesh's shape-key animation as JSON.
import json
import sys

import bpy
import numpy

# Debian 12 pairs Blender 3.4 with NumPy 1.24, which dropped the `np.bool` alias its glTF add-on
# still uses.
if not hasattr(numpy, "bool"):
    numpy.bool = bool

args = sys.argv[sys.argv.index("--") + 1:]
mode, folder = args[:2]
bpy.ops.wm.read_factory_settings(use_empty=True)

if mode == "build":
    bpy.ops.import_scene.gltf(filepath=f"{folder}/ben.glb")
    head = [o for o in bpy.context.scene.objects if o.type == "MESH"][0]
    head.name = head.data.name = "Head"
    # Teeth behind the lips (Blender is Z-up: down is -Z), opening with the jaw.
    bpy.ops.mesh.primitive_cube_add(size=0.02, location=(0.0, 0.0, -0.04))
    teeth = bpy.context.active_object
    teeth.name = teeth.data.name = "Teeth"
    teeth.shape_key_add(name="Basis")
    for name, move in (("jawOpen", (0.0, 0.0, -0.012)), ("mouthSmile", (0.0, 0.004, 0.002))):
        key = teeth.shape_key_add(name=name)
        for point in key.data:
            point.co.x += move[0]
            point.co.y += move[1]
            point.co.z += move[2]
    bpy.ops.object.armature_add(location=(0.0, 0.0, 0.0))
    armature = bpy.context.active_object
    armature.name = "Armature"
    bpy.ops.object.mode_set(mode="EDIT")
    bones = armature.data.edit_bones
    bones[0].name = "root"
    jaw = bones.new("jaw")
    jaw.head, jaw.tail, jaw.parent = (0.0, 0.0, -0.02), (0.0, 0.05, -0.04), bones[0]
    bpy.ops.object.mode_set(mode="OBJECT")
    for mesh, bone in ((head, "root"), (teeth, "jaw")):
        mesh.parent = armature
        modifier = mesh.modifiers.new("Armature", "ARMATURE")
        modifier.object = armature
        group = mesh.vertex_groups.new(name=bone)
        group.add(range(len(mesh.data.vertices)), 1.0, "REPLACE")
    armature.scale = (2.0, 1.5, 0.8)
    armature.location = (0.1, 0.2, 0.3)
    bpy.context.view_layer.update()
    graph = bpy.context.evaluated_depsgraph_get()
    world = {}
    for mesh in (head, teeth):
        evaluated = mesh.evaluated_get(graph)
        data = evaluated.to_mesh()
        points = [evaluated.matrix_world @ v.co for v in data.vertices]
        world[mesh.name] = [[p.x, p.z, -p.y] for p in points]  # glTF axes
        evaluated.to_mesh_clear()
    json.dump(world, open(f"{folder}/avatar-blender.json", "w"))
    bpy.ops.export_scene.gltf(filepath=f"{folder}/avatar.glb", export_format="GLB", export_skins=True,
                              export_morph=True, export_animations=False)
    print(json.dumps({"check": "avatar", "file": f"{folder}/avatar.glb",
                      "meshes": {k: len(v) for k, v in world.items()}}), flush=True)
elif mode == "read":
    bpy.ops.import_scene.gltf(filepath=f"{folder}/{args[2] if len(args) > 2 else 'avatar-take.glb'}")
    animated = {}
    for mesh in [o for o in bpy.context.scene.objects if o.type == "MESH"]:
        keys = mesh.data.shape_keys
        action = keys.animation_data.action if keys and keys.animation_data else None
        if action is None:
            continue
        curves = {}
        for curve in action.fcurves:
            shape = curve.data_path.split('"')[1]
            curves[shape] = [point.co[1] for point in curve.keyframe_points]
        # The importer may suffix an object's name (`Head.001`) where a node shares it.
        animated[mesh.name.split(".")[0]] = curves
    print(json.dumps({"check": "avatar-take", "animated": animated}), flush=True)
