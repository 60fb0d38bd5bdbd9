"""A decimated copy of a mesh for the solve (core.proxy): Blender's Decimate modifier on
throw-away objects (one per part, evaluated together: in parallel) in a throw-away scene,
keeping the vertices asked for where they are and each face's label. No linear algebra.

The scene is its own: evaluating the object in the user's scene ran the depsgraph handlers,
which bound the mesh again from inside its own bind (a file opened and played, rendered or
baked never returned), and a render must not see objects come and go in its scene."""

import bmesh
import bpy
import numpy as np

from ..core.mesh import sliver_edges

KEEP_GROUP = "simplex_keep"
LABEL = "simplex_label"  # FACE INT: carried through the collapse


def decimate(parts, ratio, tidy=True):
    """[(vertices, triangles, label)]: each part (vertices, triangles, keep, label) decimated
    by edge collapse (the modifier's Collapse) to about `ratio` of its triangles, its `keep`
    vertices not collapsed (a vertex group with weight 0 there, inverted, full factor), each
    triangle's label (an int per triangle) carried from the faces it was made from (a face
    attribute: a face the collapse keeps keeps its data); with tidy (the copy's last pass) its
    edges rotated toward better triangles inside each label (_beautified). One object per
    part in one scene, evaluated once: Blender runs the parts' modifiers in parallel."""
    scene = bpy.data.scenes.new("simplex_decimate")
    objects = []
    try:
        for vertices, triangles, keep, label in parts:
            objects.append(_part_object(scene, vertices, triangles, keep, label, ratio))
        with bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0]):
            depsgraph = bpy.context.evaluated_depsgraph_get()
            return [_read(obj.evaluated_get(depsgraph), tidy) for obj in objects]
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


def _beautified(mesh):
    """A new mesh: `mesh` with its slivers' edges (core.mesh.sliver_edges) rotated toward
    better shaped triangles (bmesh's beautify fill, by area), the vertices where they are. The
    collapse leaves slivers between the vertices it keeps: on the procedural hand smoothed to
    182k vertices, 7.6% of its 20k copy's area lay in triangles with an angle over 150°, and
    the copy was 4.3% of the size off solving every vertex; rotated, 4.5% and 3.1% (README,
    Solve Vertices)."""
    edges = np.zeros((0, 2), np.int64)
    if len(mesh.loops) == 3 * len(mesh.polygons):  # the collapse's output: triangles
        edges = sliver_edges(*_arrays(mesh))
    bm = bmesh.new()
    try:
        bm.from_mesh(mesh)
        verts = bm.verts
        verts.ensure_lookup_table()
        rotatable = [bm.edges.get((verts[i], verts[j])) for i, j in edges.tolist()]
        bmesh.ops.beautify_fill(bm, faces=bm.faces[:], edges=rotatable, method="AREA")
        out = bpy.data.meshes.new("simplex_decimate")
        bm.to_mesh(out)
    finally:
        bm.free()
    return out


def _read(evaluated, tidy):
    """(vertices, triangles, label per triangle) of an evaluated object's mesh, with tidy its
    triangles beautified first (_beautified)."""
    decimated = evaluated.to_mesh()
    try:
        if not tidy:
            return _arrays(decimated)
        tidied = _beautified(decimated)
    finally:
        evaluated.to_mesh_clear()
    try:
        return _arrays(tidied)
    finally:
        bpy.data.meshes.remove(tidied)


def _arrays(mesh):
    """(vertices, triangles, label per triangle) of a mesh, by its loop triangles."""
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    mesh.calc_loop_triangles()
    tris = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    polygon = np.empty(len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("polygon_index", polygon)
    label = np.empty(len(mesh.polygons), np.int32)
    mesh.attributes[LABEL].data.foreach_get("value", label)
    return (co.astype(np.float64).reshape(-1, 3), tris.astype(np.int64).reshape(-1, 3),
            label[polygon].astype(np.int64))
