"""A procedural character as people import them (issue: Real characters): one skin over an arm
plus a second skinned mesh (a torso), loose joint balls and finger segments (separate pieces,
each weighted to its bone), eyes parented to the head bone, a prop parented to a hand bone, and
a vertex group that exists but is empty. Animated over 20 frames. Used by the tests and by
`bench --blender`; needs the bpy module."""

import bmesh
import bpy
import numpy as np
from mathutils import Euler, Vector

# name, head, tail, parent (armature space; the arm along +X, the torso along +Z)
BONES = [
    ("hips", (0, 0, 0.0), (0, 0, 0.8), None),
    ("chest", (0, 0, 0.8), (0, 0, 1.6), "hips"),
    ("head", (0, 0, 1.6), (0, 0, 2.1), "chest"),
    ("upper_arm", (0.25, 0, 1.4), (1.05, 0, 1.4), "chest"),
    ("forearm", (1.05, 0, 1.4), (1.8, 0, 1.4), "upper_arm"),
    ("hand", (1.8, 0, 1.4), (2.05, 0, 1.4), "forearm"),
]
FINGERS = 3
SEGMENTS = 3


def _finger_bones():
    out = []
    for f in range(FINGERS):
        y = (f - (FINGERS - 1) / 2) * 0.07
        parent = "hand"
        for k in range(SEGMENTS):
            x0 = 2.05 + 0.08 * k
            name = f"finger{f}_{k}"
            out.append((name, (x0, y, 1.4), (x0 + 0.08, y, 1.4), parent))
            parent = name
    return out


def _armature():
    data = bpy.data.armatures.new("CharRig")
    arm = bpy.data.objects.new("CharRig", data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for name, head, tail, parent in BONES + _finger_bones():
        b = data.edit_bones.new(name)
        b.head, b.tail = head, tail
        if parent:
            b.parent = data.edit_bones[parent]
            b.use_connect = (Vector(head) - data.edit_bones[parent].tail).length < 1e-6
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def mesh_object(name, bm):
    """A new mesh object `name` in the scene holding bmesh `bm` (freed)."""
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _skin(obj, arm, weights):
    """Vertex groups from weights {bone: (n,) array} and an Armature modifier."""
    for bone, w in weights.items():
        group = obj.vertex_groups.new(name=bone)
        for i in np.nonzero(w > 0)[0]:
            group.add([int(i)], float(w[i]), "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    obj.parent = arm


def _tube(axis_from, axis_to, radius, rings, sides=16):
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, segments=sides, radius1=radius, radius2=radius,
                          depth=1.0)
    for z in np.linspace(-0.5, 0.5, rings)[1:-1]:
        geom = bm.verts[:] + bm.edges[:] + bm.faces[:]
        bmesh.ops.bisect_plane(bm, geom=geom, plane_co=(0, 0, z), plane_no=(0, 0, 1))
    a, b = Vector(axis_from), Vector(axis_to)
    rot = Vector((0, 0, 1)).rotation_difference(b - a).to_matrix().to_4x4()
    scale = (b - a).length
    for v in bm.verts:
        v.co = (rot @ Vector((v.co.x, v.co.y, v.co.z * scale))) + (a + b) / 2
    return bm


def _smooth_weights(points, chain, falloff):
    """LBS-like weights along a chain of bones joined end to end (blend near each joint)."""
    heads = np.array([h for _, h, _, _ in chain], float)
    tails = np.array([t for _, _, t, _ in chain], float)
    out = {}
    dist = []
    for h, t in zip(heads, tails, strict=True):
        axis = t - h
        s = np.clip((points - h) @ axis / (axis @ axis), 0, 1)
        dist.append(np.linalg.norm(points - (h + s[:, None] * axis), axis=1))
    dist = np.stack(dist, axis=1)
    w = np.exp(-(dist - dist.min(axis=1, keepdims=True)) / falloff)
    w /= w.sum(axis=1, keepdims=True)
    for k, (name, *_rest) in enumerate(chain):
        out[name] = w[:, k]
    return out


def _positions(obj):
    co = np.empty(3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def build():
    """The character; returns a dict of its parts (objects) by role."""
    arm = _armature()
    bones = {name: (head, tail, parent) for name, head, tail, parent in BONES + _finger_bones()}
    # The arm's skin, one connected piece over upper arm and forearm, plus loose pieces in the
    # same mesh: a ball at the elbow (forearm only) and three segments per finger.
    bm = _tube((0.25, 0, 1.4), (1.8, 0, 1.4), 0.12, rings=24)
    ball = bmesh.new()
    bmesh.ops.create_icosphere(ball, subdivisions=2, radius=0.06)
    bmesh.ops.translate(ball, vec=(1.05, 0.0, 1.56), verts=ball.verts)
    pieces = [("forearm", ball)]
    for f in range(FINGERS):
        for k in range(SEGMENTS):
            name = f"finger{f}_{k}"
            head, tail, _ = bones[name]
            seg = bmesh.new()
            bmesh.ops.create_cube(seg, size=1.0)
            bmesh.ops.scale(seg, vec=(0.07, 0.05, 0.05), verts=seg.verts)
            centre = (np.array(head) + np.array(tail)) / 2
            bmesh.ops.translate(seg, vec=centre.tolist(), verts=seg.verts)
            pieces.append((name, seg))
    skin_vertices = len(bm.verts)
    piece_ranges = []
    for bone, piece in pieces:
        start = len(bm.verts)
        mesh = bpy.data.meshes.new("tmp")
        piece.to_mesh(mesh)
        piece.free()
        bm.from_mesh(mesh)
        bpy.data.meshes.remove(mesh)
        piece_ranges.append((bone, start, len(bm.verts)))
    arm_skin = mesh_object("ArmSkin", bm)
    p = _positions(arm_skin)
    chain = [b for b in BONES if b[0] in ("upper_arm", "forearm")]
    weights = {name: np.zeros(len(p)) for name in ("upper_arm", "forearm")}
    smooth = _smooth_weights(p[:skin_vertices], chain, 0.05)
    for name in weights:
        weights[name][:skin_vertices] = smooth[name]
    for bone, start, end in piece_ranges:
        weights.setdefault(bone, np.zeros(len(p)))[start:end] = 1.0
    _skin(arm_skin, arm, weights)
    arm_skin.vertex_groups.new(name="head")  # exists, holds no weight
    # A second skinned mesh on the same armature: the torso over hips and chest.
    torso = mesh_object("Torso", _tube((0, 0, -0.05), (0, 0, 1.6), 0.3, rings=20))
    tp = _positions(torso)
    _skin(torso, arm, _smooth_weights(tp, [b for b in BONES if b[0] in ("hips", "chest")],
                                      0.08))
    # Rigid parts parented to bones: two eyes on the head, a prop in the hand.
    rigid = []
    for side in (-1, 1):
        eye = bmesh.new()
        bmesh.ops.create_uvsphere(eye, u_segments=8, v_segments=6, radius=0.05)
        rigid.append(mesh_object(f"Eye{'LR'[side > 0]}", eye))
        rigid[-1].location = (0.08 * side, -0.2, 1.85)
    prop = bmesh.new()
    bmesh.ops.create_cube(prop, size=0.1)
    rigid.append(mesh_object("Prop", prop))
    rigid[-1].location = (1.95, -0.15, 1.4)
    for obj, bone in zip(rigid, ("head", "head", "hand"), strict=True):
        world = obj.matrix_world.copy()
        obj.parent = arm
        obj.parent_type = "BONE"
        obj.parent_bone = bone
        bpy.context.view_layer.update()
        obj.matrix_world = world
    _animate(arm)
    bpy.context.view_layer.update()
    return {"armature": arm, "skinned": [arm_skin, torso], "bone_parented": rigid,
            "pieces": piece_ranges, "skin_vertices": skin_vertices}


POSES = {  # frame: {bone: euler degrees}
    1: {},
    7: {"forearm": (0, 0, 70), "upper_arm": (0, 0, 30), "hand": (40, 0, 0),
        "finger0_1": (0, 0, 60), "chest": (0, 25, 0), "head": (0, 0, 35)},
    14: {"forearm": (80, 0, 40), "upper_arm": (0, -40, 20), "finger1_0": (0, 0, 50),
         "finger2_2": (0, 0, 80), "hips": (0, 0, 20), "chest": (-20, 0, 0)},
    20: {"forearm": (0, 0, 100), "hand": (0, 0, -50), "hips": (15, 0, 0)},
}


def _animate(arm):
    arm.animation_data_create()
    for frame, pose in POSES.items():
        for pb in arm.pose.bones:
            pb.rotation_mode = "XYZ"
            pb.rotation_euler = Euler(np.radians(pose.get(pb.name, (0, 0, 0))))
            pb.keyframe_insert("rotation_euler", frame=frame)
        arm.pose.bones["hips"].location = (0.0, 0.1 * frame / 20, 0.0)  # root motion
        arm.pose.bones["hips"].keyframe_insert("location", frame=frame)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 20


def build_parts_robot(parts=59, bones=18):
    """An articulated robot of `parts` separate meshes, each skinned (Armature modifier) with all
    its weight on one of `bones` bones of a branching rig, animated over 20 frames: the
    many-mesh file where per-mesh overhead is what costs. Returns the armature."""
    data = bpy.data.armatures.new("PartsRig")
    arm = bpy.data.objects.new("PartsRig", data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    rng = np.random.default_rng(3)
    names = []
    for b in range(bones):
        bone = data.edit_bones.new(f"b{b}")
        parent = data.edit_bones[names[(b - 1) // 2]] if b else None
        head = Vector(parent.tail) if parent else Vector((0, 0, 0))
        bone.head, bone.tail = head, head + Vector(rng.normal(size=3) * 0.2 + (0, 0, 0.4))
        if parent:
            bone.parent, bone.use_connect = parent, True
        names.append(bone.name)
    bpy.ops.object.mode_set(mode="OBJECT")
    for p in range(parts):
        name = names[p % bones]
        bone = arm.data.bones[name]
        bm = bmesh.new()
        bmesh.ops.create_cube(bm, size=0.12)
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=2, use_grid_fill=True)
        centre = bone.head_local + (bone.tail_local - bone.head_local) * ((p // bones + 1) / 4)
        bmesh.ops.translate(bm, vec=centre, verts=bm.verts)
        obj = mesh_object(f"part{p:02d}", bm)
        group = obj.vertex_groups.new(name=name)
        group.add(list(range(len(obj.data.vertices))), 1.0, "REPLACE")
        obj.modifiers.new("Armature", "ARMATURE").object = arm
        obj.parent = arm
    arm.animation_data_create()
    for frame in (1, 10, 20):
        for pb in arm.pose.bones:
            pb.rotation_mode = "XYZ"
            pb.rotation_euler = Euler(rng.normal(size=3) * 0.4 * (frame > 1))
            pb.keyframe_insert("rotation_euler", frame=frame)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 20
    return arm
