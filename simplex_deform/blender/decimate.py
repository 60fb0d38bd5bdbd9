"""A decimated copy of a mesh for the solve (core.proxy): Blender's Decimate modifier on
throw-away objects (one per part, evaluated together: in parallel) in a throw-away scene,
keeping the vertices asked for where they are and each face's label. No linear algebra.

The scene is its own: evaluating the object in the user's scene ran the depsgraph handlers,
which bound the mesh again from inside its own bind (a file opened and played, rendered or
baked never returned), and a render must not see objects come and go in its scene."""

import bpy
import numpy as np

KEEP_GROUP = "simplex_keep"
LABEL = "simplex_label"  # FACE INT: carried through the collapse


def decimate(parts, ratio):
    """[(vertices, triangles, label)]: each part (vertices, triangles, keep, label) decimated
    by edge collapse (the modifier's Collapse) to about `ratio` of its triangles, its `keep`
    vertices not collapsed (a vertex group with weight 0 there, inverted, full factor), each
    triangle's label (an int per triangle) carried from the faces it was made from (a face
    attribute: a face the collapse keeps keeps its data). One object per part in one scene,
    evaluated once: Blender runs the parts' modifiers in parallel."""
    scene = bpy.data.scenes.new("simplex_decimate")
    objects = []
    try:
        for vertices, triangles, keep, label in parts:
            objects.append(_part_object(scene, vertices, triangles, keep, label, ratio))
        with bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0]):
            depsgraph = bpy.context.evaluated_depsgraph_get()
            return [_read(obj.evaluated_get(depsgraph)) for obj in objects]
    finally:
        for obj in objects:
            mesh = obj.data
            bpy.data.objects.remove(obj)
            bpy.data.meshes.remove(mesh)
        bpy.data.scenes.remove(scene)


def _part_object(scene, vertices, triangles, keep, label, ratio):
    mesh = bpy.data.meshes.new("simplex_decimate")
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.asarray(vertices, np.float32).ravel())
    mesh.loops.add(triangles.size)
    mesh.loops.foreach_set("vertex_index", np.asarray(triangles, np.int32).ravel())
    mesh.polygons.add(len(triangles))
    mesh.polygons.foreach_set("loop_start", np.arange(0, triangles.size, 3, dtype=np.int32))
    mesh.update()
    attribute = mesh.attributes.new(LABEL, "INT", "FACE")
    attribute.data.foreach_set("value", np.asarray(label, np.int32))
    obj = bpy.data.objects.new("simplex_decimate", mesh)
    scene.collection.objects.link(obj)
    group = obj.vertex_groups.new(name=KEEP_GROUP)
    group.add(np.nonzero(keep)[0].tolist(), 1.0, "REPLACE")
    modifier = obj.modifiers.new("decimate", "DECIMATE")
    modifier.decimate_type = "COLLAPSE"
    modifier.ratio = ratio
    modifier.use_collapse_triangulate = True
    modifier.vertex_group = KEEP_GROUP
    modifier.invert_vertex_group = True  # weight 1 (kept) reads as 0: not collapsed
    modifier.vertex_group_factor = 10.0  # the most the modifier takes
    return obj


def _read(evaluated):
    """(vertices, triangles, label per triangle) of an evaluated object's mesh."""
    result = evaluated.to_mesh()
    try:
        co = np.empty(3 * len(result.vertices), np.float32)
        result.vertices.foreach_get("co", co)
        result.calc_loop_triangles()
        tris = np.empty(3 * len(result.loop_triangles), np.int32)
        result.loop_triangles.foreach_get("vertices", tris)
        polygon = np.empty(len(result.loop_triangles), np.int32)
        result.loop_triangles.foreach_get("polygon_index", polygon)
        label = np.empty(len(result.polygons), np.int32)
        result.attributes[LABEL].data.foreach_get("value", label)
    finally:
        evaluated.to_mesh_clear()
    return (co.astype(np.float64).reshape(-1, 3), tris.astype(np.int64).reshape(-1, 3),
            label[polygon].astype(np.int64))
