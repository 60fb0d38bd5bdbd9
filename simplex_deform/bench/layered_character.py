"""A character the way a hobbyist builds one in Blender (a new user's, README, Real characters):
a Skin-modifier body (applied, subdivided) and an open shirt over its torso, both with Blender's
automatic weights; hair cards (loose quads) and two eyes in meshes weighted wholly to the head;
a sword parented to the right hand bone. One armature: three spine bones, neck, head, arms and
legs. Its action raises both arms 70° and bends the elbows and knees 90°, bows the spine 30° and
turns the head 45° (frame 20), then eases back (frame 40). Needs the bpy module."""

import math

import bmesh
import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..core.mesh import connected_components
from .characters import mesh_object
from .rigify_characters import select

HEIGHT = 1.8
# name, head, tail, parent (Z up, the character faces -Y)
BONES = [
    ("spine", (0, 0, 0.95), (0, 0, 1.12), None),
    ("spine.001", (0, 0, 1.12), (0, 0, 1.28), "spine"),
    ("spine.002", (0, 0, 1.28), (0, 0, 1.45), "spine.001"),
    ("neck", (0, 0, 1.45), (0, 0, 1.56), "spine.002"),
    ("head", (0, 0, 1.56), (0, 0, 1.80), "neck"),
]
for _side, _x in (("L", 1), ("R", -1)):
    BONES += [
        (f"upper_arm.{_side}", (0.18 * _x, 0, 1.40), (0.45 * _x, 0, 1.40), "spine.002"),
        (f"forearm.{_side}", (0.45 * _x, 0, 1.40), (0.70 * _x, 0, 1.40), f"upper_arm.{_side}"),
        (f"hand.{_side}", (0.70 * _x, 0, 1.40), (0.80 * _x, 0, 1.40), f"forearm.{_side}"),
        (f"thigh.{_side}", (0.10 * _x, 0, 0.92), (0.10 * _x, 0, 0.50), "spine"),
        (f"shin.{_side}", (0.10 * _x, 0, 0.50), (0.10 * _x, 0, 0.10), f"thigh.{_side}"),
        (f"foot.{_side}", (0.10 * _x, 0, 0.10), (0.10 * _x, -0.15, 0.02), f"shin.{_side}"),
    ]
# The skin's graph: (point, position, radius) and its edges.
SKIN = [("pelvis", (0, 0, 0.95), 0.14), ("belly", (0, 0, 1.12), 0.13),
        ("chest", (0, 0, 1.30), 0.15), ("neck_base", (0, 0, 1.45), 0.06),
        ("neck_top", (0, 0, 1.56), 0.055), ("head", (0, 0, 1.67), 0.11),
        ("crown", (0, 0, 1.80), 0.05)]
SKIN_EDGES = [("pelvis", "belly"), ("belly", "chest"), ("chest", "neck_base"),
              ("neck_base", "neck_top"), ("neck_top", "head"), ("head", "crown")]
for _side, _x in (("L", 1), ("R", -1)):
    SKIN += [(f"shoulder.{_side}", (0.18 * _x, 0, 1.40), 0.06),
             (f"elbow.{_side}", (0.45 * _x, 0, 1.40), 0.045),
             (f"wrist.{_side}", (0.70 * _x, 0, 1.40), 0.035),
             (f"fingers.{_side}", (0.80 * _x, 0, 1.40), 0.03),
             (f"hip.{_side}", (0.10 * _x, 0, 0.90), 0.08),
             (f"knee.{_side}", (0.10 * _x, 0, 0.50), 0.06),
             (f"ankle.{_side}", (0.10 * _x, 0, 0.10), 0.045),
             (f"toe.{_side}", (0.10 * _x, -0.15, 0.03), 0.035)]
    SKIN_EDGES += [("chest", f"shoulder.{_side}"), (f"shoulder.{_side}", f"elbow.{_side}"),
                   (f"elbow.{_side}", f"wrist.{_side}"), (f"wrist.{_side}", f"fingers.{_side}"),
                   ("pelvis", f"hip.{_side}"), (f"hip.{_side}", f"knee.{_side}"),
                   (f"knee.{_side}", f"ankle.{_side}"), (f"ankle.{_side}", f"toe.{_side}")]
# frame: {bone: XYZ euler degrees}
ARMS = {"upper_arm.L": (70, 0, 0), "upper_arm.R": (70, 0, 0), "forearm.L": (0, 0, -90),
        "forearm.R": (0, 0, 90)}
POSES = {1: {}, 20: {**ARMS, "shin.L": (90, 0, 0), "shin.R": (90, 0, 0), "head": (0, 45, 0),
                     "spine": (10, 0, 0), "spine.001": (10, 0, 0), "spine.002": (10, 0, 0)}}
POSES[40] = {bone: tuple(0.3 * a for a in euler) for bone, euler in POSES[20].items()}


def _armature():
    data = bpy.data.armatures.new("Rig")
    arm = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(arm)
    select(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    for name, head, tail, parent in BONES:
        b = data.edit_bones.new(name)
        b.head, b.tail, b.roll = head, tail, 0.0
        if parent:
            b.parent = data.edit_bones[parent]
            b.use_connect = (Vector(head) - data.edit_bones[parent].tail).length < 1e-6
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def _body():
    """One closed skin: a Skin modifier over SKIN's graph, then Subdivision Surface level 2,
    both applied."""
    index = {name: k for k, (name, _, _) in enumerate(SKIN)}
    mesh = bpy.data.meshes.new("Body")
    mesh.from_pydata([p for _, p, _ in SKIN], [(index[a], index[b]) for a, b in SKIN_EDGES], [])
    body = bpy.data.objects.new("Body", mesh)
    bpy.context.scene.collection.objects.link(body)
    body.modifiers.new("Skin", "SKIN")
    for k, (_, _, r) in enumerate(SKIN):
        mesh.skin_vertices[0].data[k].radius = (r, r)
    mesh.skin_vertices[0].data[index["pelvis"]].use_root = True
    body.modifiers.new("Subdivision", "SUBSURF").levels = 2
    select(body)
    bpy.ops.object.modifier_apply(modifier="Skin")
    bpy.ops.object.modifier_apply(modifier="Subdivision")
    return body


def _shirt(body):
    """The body's torso, pushed 1.5 cm out along its normals, its neck, sleeves and hem open."""
    bm = bmesh.new()
    bm.from_mesh(body.data)
    bm.normal_update()
    for v in bm.verts:
        v.co += v.normal * 0.015
    cut = [v for v in bm.verts if v.co.z > 1.47 or v.co.z < 0.88 or abs(v.co.x) > 0.36]
    bmesh.ops.delete(bm, geom=cut, context="VERTS")
    # Keep the largest connected piece (the legs' stubs below the hem go).
    bm.verts.index_update()
    edges = np.array([[e.verts[0].index, e.verts[1].index, e.verts[1].index] for e in bm.edges])
    _, piece = connected_components(len(bm.verts), edges)
    largest = np.argmax(np.bincount(piece))
    bmesh.ops.delete(bm, geom=[v for v in bm.verts if piece[v.index] != largest],
                     context="VERTS")
    return mesh_object("Shirt", bm)


def _hair():
    """30 loose quads hanging from the head, each its own piece."""
    bm = bmesh.new()
    centre = Vector((0, 0, 1.67))
    for i in range(30):
        around, down = 2 * math.pi * i / 30, 0.2 + 0.9 * ((i * 7) % 30) / 30
        c = centre + 0.115 * Vector((math.sin(down) * math.cos(around),
                                     math.sin(down) * math.sin(around) + 0.09,
                                     math.cos(down)))
        normal = (c - centre).normalized()
        side = normal.cross(Vector((0, 0, 1))).normalized()
        a, b = c - 0.015 * side, c + 0.015 * side
        hang = Vector((0, 0, -0.12)) + 0.02 * normal
        bm.faces.new([bm.verts.new(a), bm.verts.new(b), bm.verts.new(b + hang),
                      bm.verts.new(a + hang)])
    return mesh_object("Hair", bm)


def _eyes():
    bm = bmesh.new()
    for x in (0.04, -0.04):
        bmesh.ops.create_uvsphere(bm, u_segments=16, v_segments=8, radius=0.022,
                                  matrix=Matrix.Translation((x, -0.095, 1.69)))
    return mesh_object("Eyes", bm)


def _sword(arm):
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0, matrix=Matrix.Translation((0, 0, 0.35)) @
                          Matrix.Diagonal((0.02, 0.005, 0.7, 1)))
    bmesh.ops.create_cube(bm, size=1.0, matrix=Matrix.Diagonal((0.15, 0.03, 0.03, 1)))
    sword = mesh_object("Sword", bm)
    sword.location = (-0.76, 0, 1.40)
    bpy.context.view_layer.update()
    world = sword.matrix_world.copy()
    sword.parent, sword.parent_type, sword.parent_bone = arm, "BONE", "hand.R"
    bpy.context.view_layer.update()
    sword.matrix_world = world
    return sword


def set_pose(arm, pose):
    """Pose the armature by {bone: XYZ euler degrees} from its rest pose."""
    for pb in arm.pose.bones:
        pb.rotation_mode = "XYZ"
        pb.rotation_euler = [math.radians(a) for a in pose.get(pb.name, (0, 0, 0))]
    bpy.context.view_layer.update()


def build():
    """The character in the current scene; returns {role: object}."""
    arm = _armature()
    body = _body()
    shirt = _shirt(body)
    bpy.ops.object.shade_smooth()
    for obj in (body, shirt):
        select(obj, arm)
        bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    rigid = [_hair(), _eyes()]
    for obj in rigid:
        group = obj.vertex_groups.new(name="head")
        group.add(list(range(len(obj.data.vertices))), 1.0, "REPLACE")
        obj.modifiers.new("Armature", "ARMATURE").object = arm
        obj.parent = arm
    sword = _sword(arm)
    arm.animation_data_create()
    for frame, pose in POSES.items():
        set_pose(arm, pose)
        for pb in arm.pose.bones:
            pb.keyframe_insert("rotation_euler", frame=frame)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 40
    bpy.context.scene.frame_set(1)
    return {"armature": arm, "skinned": [body, shirt], "rigid": rigid, "bone_parented": sword}
