"""The non-destructive output (DESIGN.md §2): a Geometry Nodes modifier that sets positions from
a float32 point attribute written each frame. The rest positions are never touched.

The modifier's "Solved Frame" input carries the frame the positions were solved for, and the
modifier sets them only on that frame (Scene Time); on any other frame it passes its input
through. Where the extension is not running (fallback.py keeps the rig's Armature modifier on
before this one in saved files) a file then plays Blender's own result instead of one frozen
pose. (Version 2 kept that frame in a second point attribute: one float per vertex, written and
compared every frame; measured, the input saves 0.26 ms of a 37k-vertex frame, 0.38 ms at 150k.)
"""

import bpy
import numpy as np

from . import mesh_io

POSITIONS = "simplex_deformed"  # POINT FLOAT_VECTOR attribute holding the solved positions
MODIFIER = "Simplex Deform"
FRAME_INPUT = "Solved Frame"  # the modifier input: the frame the positions belong to
NOT_SOLVED = -1.0e9  # its value before any solve: equal to no frame
FRAME_EPSILON = 1e-3  # frames (with subframes) this close are the same frame
LEGACY_FRAME = "simplex_deformed_frame"  # version 2's per-vertex frame attribute
NODE_GROUP = "Simplex Deform Output"
GROUP_VERSION = 3  # 1: set positions on every frame; 2: only on the frame they were solved for
# (a point attribute); 3: that frame as a modifier input
_VERSION_KEY = "simplex_deform_version"


def node_group():
    """The shared node group: Set Position from the attribute where it exists and was written
    for the frame being evaluated. A group from an older version is rebuilt in place."""
    group = bpy.data.node_groups.get(NODE_GROUP)
    if group is not None and group.bl_idname == "GeometryNodeTree":
        if group.get(_VERSION_KEY) != GROUP_VERSION:
            _build(group)
        return group
    group = bpy.data.node_groups.new(NODE_GROUP, "GeometryNodeTree")
    group.is_modifier = True
    _build(group)
    return group


def _build(group):
    """(Re)build the group's interface and nodes: Geometry and Solved Frame in, Geometry out."""
    group.interface.clear()
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    frame = group.interface.new_socket(FRAME_INPUT, in_out="INPUT", socket_type="NodeSocketFloat")
    frame.default_value = NOT_SOLVED
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    nodes.clear()
    source = nodes.new("NodeGroupInput")
    sink = nodes.new("NodeGroupOutput")
    attribute = nodes.new("GeometryNodeInputNamedAttribute")
    attribute.data_type = "FLOAT_VECTOR"
    attribute.inputs["Name"].default_value = POSITIONS
    time = nodes.new("GeometryNodeInputSceneTime")
    same = nodes.new("FunctionNodeCompare")
    same.data_type, same.operation = "FLOAT", "EQUAL"
    same.inputs["Epsilon"].default_value = FRAME_EPSILON  # both float32 of the same frame
    both = nodes.new("FunctionNodeBooleanMath")
    both.operation = "AND"
    set_position = nodes.new("GeometryNodeSetPosition")
    source.location, attribute.location = (-600, 0), (-600, -150)
    time.location = (-800, -500)
    same.location, both.location = (-600, -400), (-400, -250)
    set_position.location, sink.location = (-150, 0), (100, 0)
    links.new(source.outputs[0], set_position.inputs["Geometry"])
    links.new(attribute.outputs["Attribute"], set_position.inputs["Position"])
    links.new(source.outputs[FRAME_INPUT], same.inputs[0])  # A (float)
    links.new(time.outputs["Frame"], same.inputs[1])  # B (float)
    links.new(attribute.outputs["Exists"], both.inputs[0])
    links.new(same.outputs["Result"], both.inputs[1])
    links.new(both.outputs["Boolean"], set_position.inputs["Selection"])
    links.new(set_position.outputs["Geometry"], sink.inputs[0])
    group[_VERSION_KEY] = GROUP_VERSION


def find_modifier(obj):
    for mod in obj.modifiers:
        if mod.type == "NODES" and mod.node_group is not None and \
                mod.node_group.name == NODE_GROUP:
            return mod
    return None


def add_modifier(obj):
    """Add (or find) the output modifier, first in the stack so later modifiers act on it."""
    mod = find_modifier(obj)
    if mod is None:
        mod = obj.modifiers.new(MODIFIER, "NODES")
        mod.node_group = node_group()
        mod.show_in_editmode = False
    mod.show_viewport = mod.show_render = True
    index = list(obj.modifiers).index(mod)
    if index != 0:
        obj.modifiers.move(index, 0)
    return mod


def remove_output(obj):
    """Remove the modifier and the positions attribute; drop the node group when unused."""
    mod = find_modifier(obj)
    if mod is not None:
        obj.modifiers.remove(mod)
    clear_positions(obj.data)
    group = bpy.data.node_groups.get(NODE_GROUP)
    if group is not None and group.users == 0:
        bpy.data.node_groups.remove(group)


def scene_frame(depsgraph=None):
    """The frame (with its subframe) that `depsgraph`, else the context's scene, evaluates."""
    scene = depsgraph.scene if depsgraph is not None else bpy.context.scene
    return scene.frame_current + scene.frame_subframe


def write_positions(obj, positions, frame=None):
    """Write (n, 3) positions into the mesh's attribute, as float32 (DESIGN.md §2), for `frame`
    (the scene frame they were solved for; None: the context scene's current frame)."""
    mesh = obj.data
    attr = mesh_io.ensure_attribute(mesh, POSITIONS, "FLOAT_VECTOR", "POINT")
    attr.data.foreach_set("vector", np.ascontiguousarray(positions, dtype=np.float32).ravel())
    set_frame(obj, frame)
    legacy = mesh.attributes.get(LEGACY_FRAME)  # a mesh bound by version 2
    if legacy is not None:
        mesh.attributes.remove(legacy)
    mesh.update_tag()  # Blender 4.2's foreach_set does not tag the mesh for re-evaluation


def _frame_input(obj):
    """(modifier, the identifier of its Solved Frame input), or (None, None)."""
    mod = find_modifier(obj)
    if mod is None:
        return None, None
    socket = mod.node_group.interface.items_tree.get(FRAME_INPUT)
    return (mod, socket.identifier) if socket is not None else (None, None)


def _input(mod, key):
    """The modifier's input `key` as Blender 5.1+ holds it, a typed property (its `value`);
    None in earlier versions, which hold it as an ID property of the modifier (mod[key])."""
    typed = getattr(mod, "properties", None)
    if typed is not None:
        return getattr(typed.inputs, key)
    return None


def set_frame(obj, frame=None):
    """Mark the stored positions as belonging to `frame` (None: the current frame)."""
    mod, key = _frame_input(obj)
    if mod is None:
        return
    value = float(scene_frame() if frame is None else frame)
    typed = _input(mod, key)
    if typed is not None:
        typed.value = value
    else:
        mod[key] = value
    obj.data.update_tag()


def stored_frame(obj):
    """The frame the stored positions belong to, or None."""
    mod, key = _frame_input(obj)
    if mod is None:
        return None
    typed = _input(mod, key)
    if typed is not None:
        value = typed.value
    elif key in mod.keys():
        value = mod[key]
    else:
        return None
    return None if value == NOT_SOLVED else value


def has_positions(obj, frame=None):
    """Positions are stored for every vertex (and, given `frame`, belong to that frame)."""
    attr = obj.data.attributes.get(POSITIONS)
    if attr is None or len(attr.data) != len(obj.data.vertices):
        return False
    if frame is None:
        return True
    stored = stored_frame(obj)
    return stored is not None and abs(stored - frame) < FRAME_EPSILON


def clear_positions(mesh):
    """Show the rest mesh: remove the attribute (the node group then changes nothing)."""
    for name in (POSITIONS, LEGACY_FRAME):
        attr = mesh.attributes.get(name)
        if attr is not None:
            mesh.attributes.remove(attr)
