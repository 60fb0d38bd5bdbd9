"""The non-destructive output (DESIGN.md §2): a Geometry Nodes modifier that sets positions from
a float32 point attribute written each frame. The rest positions are never touched."""

import bpy
import numpy as np

from . import mesh_io

POSITIONS = "simplex_deformed"  # POINT FLOAT_VECTOR attribute holding the solved positions
MODIFIER = "Simplex Deform"
NODE_GROUP = "Simplex Deform Output"


def node_group():
    """The shared node group: Set Position from the attribute where it exists."""
    group = bpy.data.node_groups.get(NODE_GROUP)
    if group is not None and group.bl_idname == "GeometryNodeTree":
        return group
    group = bpy.data.node_groups.new(NODE_GROUP, "GeometryNodeTree")
    group.is_modifier = True
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    source = nodes.new("NodeGroupInput")
    sink = nodes.new("NodeGroupOutput")
    attribute = nodes.new("GeometryNodeInputNamedAttribute")
    attribute.data_type = "FLOAT_VECTOR"
    attribute.inputs["Name"].default_value = POSITIONS
    set_position = nodes.new("GeometryNodeSetPosition")
    source.location, attribute.location = (-400, 0), (-400, -150)
    set_position.location, sink.location = (-150, 0), (100, 0)
    links.new(source.outputs[0], set_position.inputs["Geometry"])
    links.new(attribute.outputs["Attribute"], set_position.inputs["Position"])
    links.new(attribute.outputs["Exists"], set_position.inputs["Selection"])
    links.new(set_position.outputs["Geometry"], sink.inputs[0])
    return group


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


def write_positions(mesh, positions):
    """Write (n, 3) positions into the attribute, as float32 (DESIGN.md §2)."""
    attr = mesh_io.ensure_attribute(mesh, POSITIONS, "FLOAT_VECTOR", "POINT")
    attr.data.foreach_set("vector", np.ascontiguousarray(positions, dtype=np.float32).ravel())


def has_positions(mesh):
    attr = mesh.attributes.get(POSITIONS)
    return attr is not None and len(attr.data) == len(mesh.vertices)


def clear_positions(mesh):
    """Show the rest mesh: remove the attribute (the node group then changes nothing)."""
    attr = mesh.attributes.get(POSITIONS)
    if attr is not None:
        mesh.attributes.remove(attr)
