"""Reading mesh data into arrays and writing arrays back (DESIGN.md §2): no linear algebra."""

import bmesh
import numpy as np

# Blender 4.2's bmesh cannot reach BOOLEAN layers: there the face flags are INT attributes.
FLAG_TYPE = "BOOLEAN" if hasattr(bmesh.types.BMLayerAccessFace, "bool") else "INT"


def vertex_positions(mesh):
    """(n, 3) float64 vertex positions of a bpy Mesh in its local space (for an original mesh,
    the rest shape)."""
    co = np.empty(3 * len(mesh.vertices), dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def block_positions(block, n):
    """(n, 3) positions of a shape key block."""
    co = np.empty(3 * n, dtype=np.float64)
    block.data.foreach_get("co", co)
    return co.reshape(n, 3)


def polygons(mesh):
    """(corner_vertices, loop_starts, loop_totals) int64 arrays, as Blender stores faces."""
    corners = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("vertex_index", corners)
    starts = np.empty(len(mesh.polygons), dtype=np.int64)
    totals = np.empty(len(mesh.polygons), dtype=np.int64)
    mesh.polygons.foreach_get("loop_start", starts)
    mesh.polygons.foreach_get("loop_total", totals)
    return corners, starts, totals


def vertex_group_weights(obj, names):
    """(n, len(names)) float32 weights of the object's vertex groups named `names` (0 where the
    group or the vertex's membership is missing). Bind-time and benchmarks, not per frame."""
    column = {g.index: names.index(g.name) for g in obj.vertex_groups if g.name in names}
    weights = np.zeros((len(obj.data.vertices), len(names)), dtype=np.float32)
    if not column:
        return weights
    rows, cols, vals = [], [], []
    for v in obj.data.vertices:
        for g in v.groups:
            k = column.get(g.group)
            if k is not None:
                rows.append(v.index)
                cols.append(k)
                vals.append(g.weight)
    weights[rows, cols] = vals
    return weights


def read_face_int(mesh, name):
    """A FACE-domain INT attribute as an int64 array, or None when it does not exist."""
    attr = mesh.attributes.get(name)
    if attr is None or attr.domain != "FACE" or attr.data_type != "INT":
        return None
    out = np.empty(len(mesh.polygons), dtype=np.int32)
    attr.data.foreach_get("value", out)
    return out.astype(np.int64)


def ensure_attribute(mesh, name, data_type, domain):
    """The attribute `name` of that type and domain, replacing one of another kind."""
    attr = mesh.attributes.get(name)
    if attr is not None and (attr.domain != domain or attr.data_type != data_type):
        mesh.attributes.remove(attr)
        attr = None
    return attr if attr is not None else mesh.attributes.new(name, data_type, domain)


def write_face_int(mesh, name, values):
    attr = ensure_attribute(mesh, name, "INT", "FACE")
    attr.data.foreach_set("value", np.asarray(values, dtype=np.int32))


def read_face_bool(mesh, name):
    """A FACE-domain BOOLEAN (or, from Blender 4.2, INT) attribute as a bool array, or None
    when it does not exist."""
    attr = mesh.attributes.get(name)
    if attr is None or attr.domain != "FACE" or attr.data_type not in ("BOOLEAN", "INT"):
        return None
    out = np.zeros(len(mesh.polygons), dtype=bool if attr.data_type == "BOOLEAN" else np.int32)
    attr.data.foreach_get("value", out)
    return out.astype(bool)


def write_face_bool(mesh, name, values):
    attr = ensure_attribute(mesh, name, FLAG_TYPE, "FACE")
    attr.data.foreach_set("value", np.asarray(values, dtype=bool if FLAG_TYPE == "BOOLEAN"
                                              else np.int32))


def remove_attribute(mesh, name):
    attr = mesh.attributes.get(name)
    if attr is not None:
        mesh.attributes.remove(attr)


def vertex_group_members(obj, name):
    """Indices of the vertices in vertex group `name` with a weight > 0 (empty when missing)."""
    return np.nonzero(vertex_group_weights(obj, [name])[:, 0] > 0)[0]
