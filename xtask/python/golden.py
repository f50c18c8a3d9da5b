"""Mitsuba 3 golden images for raster's physically based diffuse mode.

Each argument is a scene JSON written by `cargo xtask golden`. Every pixel is rendered at its
exact centre with one ray (sensor.sample_ray at ((i+0.5)/W, (j+0.5)/H), then the `direct`
integrator's sample): noise-free and filter-free, unlike a film render. Variant `scalar_rgb`.
Writes `<name>.exr` (RGBA float32, linear; alpha = the ray hit something) beside the JSON.
"""
import json
import os
import sys

import mitsuba as mi
import numpy as np

mi.set_variant("scalar_rgb")


def scene_dict(spec, folder):
    mesh = spec["mesh"]
    ply = os.path.join(folder, mesh["ply"]) if "ply" in mesh else mesh["work_ply"]
    if spec["texture"]:
        reflectance = {
            "type": "bitmap",
            "filename": os.path.join(folder, spec["texture"]),
            "raw": True,
            "filter_type": "bilinear",
            "wrap_mode": "repeat",
        }
    else:
        reflectance = {"type": "rgb", "value": spec["reflectance"]}
    return {
        "type": "scene",
        "integrator": {"type": spec["integrator"]},
        "sensor": {
            "type": "perspective",
            "fov": spec["fov_deg"],
            "fov_axis": spec["fov_axis"],
            "near_clip": 1e-3,
            "to_world": mi.ScalarTransform4f().look_at(origin=spec["origin"], target=spec["target"], up=spec["up"]),
            "film": {
                "type": "hdrfilm",
                "width": spec["width"],
                "height": spec["height"],
                "rfilter": {"type": "box"},
                "pixel_format": "rgba",
                "component_format": "float32",
            },
            "sampler": {"type": "independent"},
        },
        "light": {"type": "point", "position": spec["light_position"], "intensity": {"type": "rgb", "value": spec["light_intensity"]}},
        "mesh": {"type": "ply", "filename": ply, "face_normals": False, "bsdf": {"type": "diffuse", "reflectance": reflectance}},
    }


def render(path):
    spec = json.load(open(path))
    folder = os.path.dirname(path)
    scene = mi.load_dict(scene_dict(spec, folder))
    sensor = scene.sensors()[0]
    integrator = scene.integrator()
    sampler = sensor.sampler().clone()
    sampler.seed(0)
    w, h = spec["width"], spec["height"]
    out = np.zeros((h, w, 4), dtype=np.float32)
    for j in range(h):
        for i in range(w):
            ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f((i + 0.5) / w, (j + 0.5) / h), mi.Point2f(0.5, 0.5))
            spectrum, valid, _ = integrator.sample(scene, sampler, ray, None, True)
            out[j, i, :3] = [spectrum[0], spectrum[1], spectrum[2]]
            out[j, i, 3] = 1.0 if valid else 0.0
    exr = os.path.join(folder, spec["name"] + ".exr")
    mi.Bitmap(out, mi.Bitmap.PixelFormat.RGBA).write(exr)
    print(f"wrote {exr} ({w}x{h}, {int(out[..., 3].sum())} covered pixels)")


if __name__ == "__main__":
    for path in sys.argv[1:]:
        render(path)
