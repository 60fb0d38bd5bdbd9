"""Reading mesh data into arrays and writing arrays back (DESIGN.md §2): no linear algebra."""

import bmesh
import numpy as np

# Blender 4.2's bmesh cannot reach BOOLEAN layers: there the face flags are INT attributes.
FLAG_TYPE = "BOOLEAN" if hasattr(bmesh.types.BMLayerAccessFace, "bool") else "INT"
# foreach_get is a plain copy only into the property's own type (float32, int32); into float64
# or int64 it converts item by item. Measured on a 150k-vertex mesh: positions 20 ms -> 0.6 ms
# (the POINT attribute "position"), corner vertices 62 ms -> 1.3 ms (".corner_vert").


def _read(collection_or_attr, prop, count, dtype):
    out = np.empty(count, dtype=dtype)
    collection_or_attr.foreach_get(prop, out)
    return out


def _attribute(mesh, name, domain, data_type):
    attr = mesh.attributes.get(name)
    if attr is None or attr.domain != domain or attr.data_type != data_type:
        return None
    return attr


def vertex_positions(mesh):
    """(n, 3) float64 vertex positions of a bpy Mesh in its local space (for an original mesh,
    the rest shape)."""
    n = 3 * len(mesh.vertices)
    attr = _attribute(mesh, "position", "POINT", "FLOAT_VECTOR")
    co = (_read(attr.data, "vector", n, np.float32) if attr is not None
          else _read(mesh.vertices, "co", n, np.float32))
    return co.astype(np.float64).reshape(-1, 3)


def block_positions(block, n):
    """(n, 3) positions of a shape key block."""
    return _read(block.data, "co", 3 * n, np.float32).astype(np.float64).reshape(n, 3)


def polygons(mesh):
    """(corner_vertices, loop_starts, loop_totals) int64 arrays, as Blender stores faces."""
    n_loops, n_faces = len(mesh.loops), len(mesh.polygons)
    attr = _attribute(mesh, ".corner_vert", "CORNER", "INT")
    corners = (_read(attr.data, "value", n_loops, np.int32) if attr is not None
               else _read(mesh.loops, "vertex_index", n_loops, np.int32))
    starts = _read(mesh.polygons, "loop_start", n_faces, np.int32).astype(np.int64)
    # Faces are stored as offsets into the corners (Blender 3.6+): each runs to the next start.
    totals = np.diff(starts, append=n_loops)
    if n_faces and (starts[0] != 0 or (totals <= 0).any()):
        totals = _read(mesh.polygons, "loop_total", n_faces, np.int32).astype(np.int64)
    return corners.astype(np.int64), starts, totals


# From this many vertices on, vertex-group weights are read through Geometry Nodes (below):
# measured on CesiumMan subdivided to 150k vertices, 19 groups: 0.07-0.14 s against 0.5-0.6 s
# for the Python loop over `vertices[i].groups` (bmesh's deform layer: 0.9 s).
BULK_WEIGHTS_MIN_VERTICES = 10_000
_WEIGHT_PREFIX = ".simplex_weight_"


def vertex_group_weights(obj, names, bulk=True):
    """(n, len(names)) float32 weights of the object's vertex groups named `names` (0 where the
    group or the vertex's membership is missing). Bind-time and benchmarks, not per frame.
    `bulk`: on a large mesh, read them through a temporary Geometry Nodes evaluation in a scene
    of its own (the same numbers, several times faster); off for reads from within handlers
    that run on every depsgraph update."""
    column = {g.index: names.index(g.name) for g in obj.vertex_groups if g.name in names}
    weights = np.zeros((len(obj.data.vertices), len(names)), dtype=np.float32)
    if not column:
        return weights
    if bulk and len(weights) >= BULK_WEIGHTS_MIN_VERTICES and _bulk_allowed(obj):
        try:
            return _weights_by_nodes(obj, names, sorted(column.values()), weights)
        except (RuntimeError, KeyError, TypeError, AttributeError):
            weights[:] = 0.0  # an unexpected API change: the loop below is always right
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


def _bulk_allowed(obj):
    import bpy

    return not obj.data.is_editmode and not bpy.app.is_job_running("RENDER")


def _weights_by_nodes(obj, names, columns, out):
    """Vertex groups as FLOAT point attributes of an evaluated copy: a node group storing each
    group under a private name, on a temporary object sharing the mesh, in a temporary scene
    (so the file's own depsgraph and its handlers are not involved); everything is removed."""
    import bpy

    group = bpy.data.node_groups.new(_WEIGHT_PREFIX + "nodes", "GeometryNodeTree")
    scene = holder = None
    try:
        group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
        geometry = group.nodes.new("NodeGroupInput").outputs[0]
        for k in columns:
            read = group.nodes.new("GeometryNodeInputNamedAttribute")
            read.data_type = "FLOAT"
            read.inputs["Name"].default_value = names[k]
            store = group.nodes.new("GeometryNodeStoreNamedAttribute")
            store.data_type = "FLOAT"
            store.domain = "POINT"
            store.inputs["Name"].default_value = f"{_WEIGHT_PREFIX}{k}"
            group.links.new(geometry, store.inputs["Geometry"])
            group.links.new(read.outputs["Attribute"], store.inputs["Value"])
            geometry = store.outputs["Geometry"]
        group.links.new(geometry, group.nodes.new("NodeGroupOutput").inputs[0])
        scene = bpy.data.scenes.new(_WEIGHT_PREFIX + "scene")
        holder = bpy.data.objects.new(_WEIGHT_PREFIX + "object", obj.data)
        scene.collection.objects.link(holder)
        holder.modifiers.new("weights", "NODES").node_group = group
        with bpy.context.temp_override(scene=scene, view_layer=scene.view_layers[0]):
            depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = holder.evaluated_get(depsgraph).data
        if len(evaluated.vertices) != len(out):
            raise RuntimeError("the evaluated copy has another vertex count")
        column = np.empty(len(out), dtype=np.float32)
        for k in columns:
            evaluated.attributes[f"{_WEIGHT_PREFIX}{k}"].data.foreach_get("value", column)
            out[:, k] = column
        return out
    finally:
        if holder is not None:
            bpy.data.objects.remove(holder)
        if scene is not None:
            bpy.data.scenes.remove(scene)
        bpy.data.node_groups.remove(group)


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
    return np.nonzero(vertex_group_weights(obj, [name], bulk=False)[:, 0] > 0)[0]
