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


def visible_meshes(scene, view_layer=None):
    """The mesh objects a render of `scene` shows (bound or not): not hidden from renders
    themselves, and in a collection that renders (not excluded from the view layer, no
    collection on its way from the scene's hidden from renders; the glTF importer's bone
    display shapes sit in such a hidden collection)."""
    layer = view_layer or bpy.context.view_layer
    renders = {scene.collection.name_full}
    todo = [(child, True) for child in layer.layer_collection.children]
    while todo:
        lc, parent = todo.pop()
        on = parent and not lc.exclude and not lc.collection.hide_render
        if on:
            renders.add(lc.collection.name_full)
        todo += [(child, on) for child in lc.children]
    return [o for o in scene.objects if o.type == "MESH" and not o.hide_render
            and any(c.name_full in renders for c in o.users_collection)]


def _half_tangents(scene, camera_data):
    """tan of the half field of view, horizontally and vertically, for the render's aspect
    (sensor fit AUTO: the sensor width spans the longer side)."""
    r = scene.render
    width = r.resolution_x * r.pixel_aspect_x
    height = r.resolution_y * r.pixel_aspect_y
    wide = camera_data.sensor_width / (2.0 * camera_data.lens)
    if camera_data.sensor_fit == "VERTICAL":
        return wide * width / height, camera_data.sensor_height / (2.0 * camera_data.lens)
    if camera_data.sensor_fit == "HORIZONTAL" or width >= height:
        return wide, wide * height / width
    return wide * width / height, wide


def frame_shot(scene, objects, frames, direction=(0.0, -1.0, 0.15), margin=1.05, lens=50.0,
               samples=16):
    """A camera (created once per scene) along `direction` that keeps every corner of the
    objects' evaluated bounds inside the picture on every frame of `frames` (up to `samples`
    of them, evenly spread, first and last included), with `margin` to spare."""
    frames = list(frames)
    if len(frames) > samples:
        frames = [frames[int(round(i))] for i in np.linspace(0, len(frames) - 1, samples)]
    current = scene.frame_current
    corners = []
    for frame in frames:
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for obj in objects:
            ev = obj.evaluated_get(depsgraph)
            world = np.array(ev.matrix_world, dtype=np.float64)
            box = np.array([tuple(c) for c in ev.bound_box], dtype=np.float64)
            corners.append(box @ world[:3, :3].T + world[:3, 3])
    scene.frame_set(current)
    cam = scene.objects.get("Simplex Camera")
    if cam is None:
        cam = bpy.data.objects.new("Simplex Camera", bpy.data.cameras.new("Simplex Camera"))
        scene.collection.objects.link(cam)
    cam.data.lens = lens
    points = np.concatenate(corners) if corners else np.zeros((1, 3))
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    d = Vector(direction).normalized()
    rotation = (-d).to_track_quat("Z", "Y")
    basis = np.array(rotation.to_matrix(), dtype=np.float64)  # camera axes as columns
    local = (points - centre) @ basis  # x right, y up, z towards the camera
    tan_x, tan_y = (t / margin for t in _half_tangents(scene, cam.data))
    distance = float(max(np.max(np.abs(local[:, 0]) / tan_x + local[:, 2]),
                         np.max(np.abs(local[:, 1]) / tan_y + local[:, 2]), 1e-3))
    cam.location = Vector(centre) - d * distance
    cam.rotation_euler = rotation.to_euler()
    reach = float(np.max(distance - local[:, 2]))
    cam.data.clip_start = min(0.1, 0.01 * distance)
    cam.data.clip_end = max(100.0, 2.0 * reach)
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
