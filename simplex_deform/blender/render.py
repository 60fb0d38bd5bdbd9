"""Headless pictures: a camera framing some objects, Workbench renders, side-by-side strips."""

import bpy
import numpy as np
from mathutils import Vector


def world_bounds(objects, depsgraph=None):
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    points = []
    for obj in objects:
        ev = obj.evaluated_get(depsgraph)
        points += [ev.matrix_world @ Vector(c) for c in ev.bound_box]
    a = np.array(points)
    return a.min(axis=0), a.max(axis=0)


def frame_camera(scene, objects, direction=(0.0, -1.0, 0.15), margin=1.15, lens=50.0):
    """A camera (created once per scene) looking at the objects' bounds along `direction`."""
    cam = scene.objects.get("Simplex Camera")
    if cam is None:
        cam = bpy.data.objects.new("Simplex Camera", bpy.data.cameras.new("Simplex Camera"))
        scene.collection.objects.link(cam)
    cam.data.lens = lens
    lo, hi = world_bounds(objects)
    centre = Vector((lo + hi) / 2)
    radius = float(np.linalg.norm(hi - lo)) / 2
    d = Vector(direction).normalized()
    distance = margin * radius / np.tan(cam.data.angle / 2)
    cam.location = centre - d * distance
    cam.rotation_euler = (-d).to_track_quat("Z", "Y").to_euler()
    scene.camera = cam
    return cam


def workbench(scene, resolution=(480, 480), colour="MATERIAL"):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = colour
    scene.render.image_settings.file_format = "PNG"


def render_still(scene, path):
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return str(path)


def side_by_side(paths, out_path):
    """Join PNGs of equal height left to right into one PNG."""
    images = [bpy.data.images.load(str(p), check_existing=False) for p in paths]
    try:
        height = images[0].size[1]
        strips = []
        for img in images:
            w, h = img.size
            px = np.empty(w * h * 4, dtype=np.float32)
            img.pixels.foreach_get(px)
            strips.append(px.reshape(h, w, 4)[:height])
        joined = np.concatenate(strips, axis=1)
        out = bpy.data.images.new("simplex_strip", joined.shape[1], joined.shape[0], alpha=True)
        out.pixels.foreach_set(joined.ravel())
        out.filepath_raw = str(out_path)
        out.file_format = "PNG"
        out.save()
        bpy.data.images.remove(out)
    finally:
        for img in images:
            bpy.data.images.remove(img)
    return str(out_path)
