"""Characters built in Blender the way a user might, from the Rigify metarigs Blender ships
(`bench --quality` rows; README, Quality, "Built from Blender's metarigs"). Needs the bpy module.

Each is one skin: a Skin modifier over a graph of the metarig's deform bones (radii per bone,
below), Subdivision Surface level 2, applied; then Blender's automatic weights (bone heat). The
defaults were not chosen on them (the rows in the README are Blender 5.0.1's; under 5.2 the Skin
modifier leaves the wolf in 4 pieces and the bird in 2). Poses bend several joints at once,
20-120°. GENERATED: the basic human's skin on the rig Rigify generates from its metarig (ORG,
MCH and DEF bones, the DEF bones hanging from ORG bones), posed by its FK controls.
"""

import contextlib
import importlib
import io
import math

import numpy as np

FACE_BONES = ("face", "nose", "lip", "jaw", "chin", "ear", "brow", "lid", "forehead",
              "temple", "cheek", "eye", "teeth", "tongue")
FINGERS = ("f_index", "f_middle", "f_ring", "f_pinky")
FWD, BACK, UP, DOWN, OUT = (0, -1, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1), (1, 0, 0)
PALM_IN = (-0.85, 0.0, -0.5)  # the left hand's palm side in the human metarig's A-pose


def _prefixed(table, name, length):
    """The skin radius of bone `name` from (prefix, radius) pairs: an exact name's radius is
    absolute, a prefix's is times the bone's length (the first matching prefix wins)."""
    for key, value in table:
        if name == key or (key.endswith("*") and name.startswith(key[:-1])):
            return value * length if key.endswith("*") else value
    raise KeyError(name)


# Each spec: the metarig module, which bones stay (every one kept deforms), the skin radius per
# bone, bones that deform but get no skin of their own (covered by the body: a connector from
# the nearest ancestor replaces them), bones whose skin starts at another bone's, bones whose
# skin starts at the nearest node of an ancestor (snap), and which bones are one segment
# (others are split every `step`).
SPECS = {
    "human": dict(
        module="rigify.metarigs.human",
        keep=lambda n: n.split(".")[0] not in FACE_BONES
        and not n.startswith(("breast", "pelvis", "heel")),
        radius=lambda n, length: _prefixed((
            ("spine", 0.10), ("spine.001", 0.115), ("spine.002", 0.13), ("spine.003", 0.13),
            ("spine.004", 0.055), ("spine.005", 0.055), ("spine.006", 0.10),
            ("thigh*", 0.16), ("shin*", 0.19), ("foot*", 0.30), ("toe*", 0.35),
            ("shoulder*", 0.28), ("upper_arm*", 0.27), ("forearm*", 0.22), ("hand*", 0.35),
            ("palm*", 0.125), ("thumb*", 0.30), ("f_*", 0.24)), n, length),
        skip={"hand.L", "hand.R"}, attach={"thumb.01.L": "hand.L", "thumb.01.R": "hand.R"},
        snap={"shoulder.L", "shoulder.R"}, one_segment=lambda n: n.startswith("spine"),
        step=0.09),
    "wolf": dict(
        module="rigify.metarigs.Animals.wolf",
        keep=lambda n: n.split(".")[0] not in FACE_BONES
        and not n.startswith(("breast", "pelvis", "f_", "r_")),
        radius=lambda n, length: _prefixed((
            ("spine.004", 0.11), ("spine.005", 0.13), ("spine.006", 0.15), ("spine.007", 0.16),
            ("spine.008", 0.15), ("spine.009", 0.075), ("spine.010", 0.075),
            ("spine.011", 0.085), ("spine.003", 0.085), ("spine.002", 0.05),
            ("spine.001", 0.2 * length), ("spine", 0.2 * length), ("shoulder*", 0.3),
            ("front_thigh*", 0.27), ("thigh*", 0.27), ("front_shin*", 0.18), ("shin*", 0.18),
            ("front_foot*", 0.28), ("foot*", 0.2), ("front_toe*", 0.35), ("toe*", 0.35)),
            n, length),
        skip={"shoulder.L", "shoulder.R"},
        attach={"thigh.L": "spine.004", "thigh.R": "spine.004",
                "front_thigh.L": "spine.008", "front_thigh.R": "spine.008"},
        snap=set(), one_segment=lambda n: n.startswith("spine") and n != "spine.008",
        step=0.07),
    "bird": dict(
        module="rigify.metarigs.Animals.bird",
        keep=lambda n: n.split(".")[0] in ("spine", "shoulder", "Wing", "neck", "head",
                                            "thigh", "shin", "foot", "toe"),
        radius=lambda n, length: _prefixed((
            ("spine.003", 0.032), ("spine.004", 0.034), ("spine.005", 0.03),
            ("spine.006", 0.02), ("neck.001", 0.014), ("neck.002", 0.014), ("head", 0.018),
            ("spine.002", 0.022), ("spine.001", 0.014), ("spine", 0.009),
            ("shoulder*", 0.25), ("Wing.002*", 0.1), ("Wing*", 0.28), ("thigh*", 0.3),
            ("shin*", 0.18), ("foot*", 0.9), ("toe*", 0.12)), n, length),
        skip={"shoulder.L", "shoulder.R", "thigh.L", "thigh.R"},
        attach={"Wing.L": "spine.004", "Wing.R": "spine.004", "shin.L": "spine.004",
                "shin.R": "spine.004"},
        snap=set(), one_segment=lambda n: n.startswith(("spine", "neck", "head")), step=0.02),
}
SPECS["basic human"] = dict(
    SPECS["human"], module="rigify.metarigs.Basic.basic_human",
    keep=lambda n: not n.startswith(("breast", "pelvis", "heel")), skip=set(), attach={})
GENERATED = "human, generated rig"  # the basic human's skin on the rig Rigify generates
PICTURES = {"wolf": ("crouch: hips 50°, knees 110°, hocks 90°, tail 60°", (-1.0, -0.25, -0.1))}


def _sides(name, axis, degrees, toward_left):
    """The .L and .R copies of one rotation, the right side's direction mirrored in x."""
    mirrored = (-toward_left[0], toward_left[1], toward_left[2]) if toward_left else None
    return [(name + ".L", axis, degrees, toward_left), (name + ".R", axis, degrees, mirrored)]


def _twists(name, degrees):
    return [(name + ".L", "Y", degrees, None), (name + ".R", "Y", -degrees, None)]


def _fist():
    spec = []
    for finger in FINGERS:
        for j in ("01", "02", "03"):
            spec += _sides(f"{finger}.{j}", "X", 90, PALM_IN)
    for j in ("02", "03"):
        spec += _sides(f"thumb.{j}", "X", 90, BACK)  # across the palm
    return spec


def poses(name):
    """{label: [(bone, axis, degrees, direction)]}: each rotation about the bone's own X, Y or
    Z axis, its sign chosen so the bone's tail moves toward `direction` (armature space; None:
    as given, a twist)."""
    if name == "human":
        return {
            "arms: shoulders 60°, elbows 110°, spine 30°":
                _sides("upper_arm", "X", 60, FWD) + _sides("forearm", "X", 110, FWD)
                + [("spine.002", "X", 15, FWD), ("spine.003", "X", 15, FWD)],
            "legs: hips 80°/30°, knees 110°/60°, neck 60°":
                [("thigh.L", "X", 80, FWD), ("shin.L", "X", 110, BACK), ("foot.L", "X", 30, UP),
                 ("thigh.R", "X", 30, BACK), ("shin.R", "X", 60, BACK)]
                + [(f"spine.00{k}", "X", 20, FWD) for k in (4, 5, 6)],
            "fists 90° ×3, wrists 30°": _fist() + _sides("hand", "X", 30, PALM_IN),
            "forearm twists 90°, wrists 40°, chest twist 30°":
                _twists("forearm", 90) + _sides("hand", "X", 40, PALM_IN)
                + [("spine.003", "Y", 30, None)],
            "elbows 90°, fists, knees 90°, spine 40° + side 30°":
                _sides("upper_arm", "X", 45, FWD) + _sides("forearm", "X", 90, FWD) + _fist()
                + _sides("thigh", "X", 60, FWD) + _sides("shin", "X", 90, BACK)
                + [("spine.002", "X", 20, FWD), ("spine.003", "X", 20, FWD),
                   ("spine.005", "Z", 30, OUT)]}
    if name == "wolf":
        return {
            "stride: shoulder 40°, elbow 60°, carpus 90°, hip 30°, knee 60°, hock 90°":
                [("front_thigh.L", "X", 40, FWD), ("front_shin.L", "X", 60, FWD),
                 ("front_foot.L", "X", 90, BACK), ("thigh.R", "X", 30, BACK),
                 ("shin.R", "X", 60, (0, 1, 1)), ("foot.R", "X", 90, FWD)],
            "crouch: hips 50°, knees 110°, hocks 90°, tail 60°":
                _sides("thigh", "X", 50, FWD) + _sides("shin", "X", 110, (0, 1, 1))
                + _sides("foot", "X", 90, FWD)
                + [("spine.003", "X", 30, UP), ("spine.002", "X", 30, UP)],
            "neck 70°, head 30°, spine side 40°, tail side 80°":
                [("spine.009", "X", 35, DOWN), ("spine.010", "X", 35, DOWN),
                 ("spine.011", "X", 30, DOWN), ("spine.006", "Z", 20, OUT),
                 ("spine.007", "Z", 20, OUT), ("spine.002", "Z", 40, OUT),
                 ("spine.001", "Z", 40, OUT)],
            "lying: elbows 100°, carpi 90°, knees 110°, hocks 100°":
                _sides("front_shin", "X", 100, FWD) + _sides("front_foot", "X", 90, BACK)
                + _sides("shin", "X", 110, (0, 1, 1)) + _sides("foot", "X", 100, FWD)
                + _sides("front_thigh", "X", 30, BACK) + _sides("thigh", "X", 40, FWD)
                + [("spine.009", "X", 30, UP), ("spine.010", "X", 30, UP)]}
    if name == "bird":
        return {
            "wing fold: wings 30°, elbows 110°, wrists 120°":
                _sides("Wing.001", "Z", 110, BACK) + _sides("Wing.002", "Z", 120, FWD)
                + _sides("Wing", "Z", 30, BACK),
            "wing flap: shoulders 20°, wings 60°, elbows 30°, tail 60°":
                _sides("Wing", "X", 60, UP) + _sides("Wing.001", "X", 30, UP)
                + _sides("shoulder", "X", 20, UP)
                + [("spine.002", "X", 30, UP), ("spine.001", "X", 30, UP)],
            "crouch: hips 60°, knees 100°, toes 60°, chest 20°":
                _sides("thigh", "X", 60, FWD) + _sides("shin", "X", 100, BACK)
                + _sides("toe", "X", 60, DOWN) + [("spine.004", "X", 20, DOWN)],
            "neck S-bend 110°, head 40°, chest side 30°, elbows 80°":
                [("spine.006", "X", 40, BACK), ("neck.001", "X", 40, BACK),
                 ("neck.002", "X", 30, BACK), ("head", "X", 40, DOWN),
                 ("spine.005", "Z", 30, OUT)] + _sides("Wing.001", "Z", 80, BACK)}
    if name == GENERATED:  # the generated rig's FK controls
        return {
            "arms: shoulders 60°, elbows 90°":
                _sides("upper_arm_fk", "X", 60, FWD) + _sides("forearm_fk", "X", 90, FWD),
            "legs: hips 70°/30°, knees 100°/60°":
                [("thigh_fk.L", "X", 70, FWD), ("shin_fk.L", "X", 100, BACK),
                 ("thigh_fk.R", "X", 30, BACK), ("shin_fk.R", "X", 60, BACK)],
            "arms raised 60°, forearm twists 90°, spine 40°":
                _sides("upper_arm_fk", "Z", 60, UP) + _twists("forearm_fk", 90)
                + [("spine_fk.002", "X", 20, FWD), ("spine_fk.003", "X", 20, FWD)]}
    raise KeyError(name)


def set_pose(arm, spec):
    """Pose the armature by `spec` (poses), from its rest pose."""
    import bpy

    for pb in arm.pose.bones:
        pb.rotation_mode = "XYZ"
        pb.rotation_euler = (0.0, 0.0, 0.0)
        pb.location = (0.0, 0.0, 0.0)
        pb.scale = (1.0, 1.0, 1.0)
    for bone, axis, degrees, toward in spec:
        pb = arm.pose.bones[bone]
        frame = np.array(pb.bone.matrix_local.to_3x3())
        sign = 1.0
        if toward is not None:  # +angle about X moves the tail along the bone's z, about Z -x
            moves = frame[:, 2] if axis == "X" else -frame[:, 0]
            sign = 1.0 if np.dot(moves, toward) >= 0 else -1.0
        euler = [0.0, 0.0, 0.0]
        euler["XYZ".index(axis)] = sign * math.radians(degrees)
        pb.rotation_euler = euler
    bpy.context.view_layer.update()


def build(name):
    """(mesh object, armature) of character `name` in a new empty scene: the skin skinned by
    an Armature modifier with Blender's automatic weights."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    with _rigify():
        if name == GENERATED:
            spec = SPECS["basic human"]
            rig = _generated(_metarig(spec["module"]))
            bones = _metarig(spec["module"], spec["keep"])
            obj = _skin(bones, spec)
            bpy.data.objects.remove(bones)
            for limb in ("upper_arm_parent", "thigh_parent"):
                for side in (".L", ".R"):
                    rig.pose.bones[limb + side]["IK_FK"] = 1.0  # posed by its FK controls
        else:
            spec = SPECS[name]
            rig = _metarig(spec["module"], spec["keep"])
            obj = _skin(rig, spec)
    select(obj, rig)
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    return obj, rig


def select(*objects):
    """Only `objects` selected, the last one active (what an operator on them reads)."""
    import bpy

    for o in bpy.context.scene.objects:
        o.select_set(False)
    for o in objects:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objects[-1]


@contextlib.contextmanager
def _rigify():
    """Rigify enabled (in the preferences too: its register() reads them) for the block, and
    as it was after."""
    import addon_utils
    import bpy

    was_enabled = addon_utils.check("rigify")[1]
    handlers = list(bpy.app.handlers.load_post)
    with contextlib.redirect_stdout(io.StringIO()):
        addon_utils.enable("rigify", default_set=True)
    try:
        yield
    finally:
        if not was_enabled:
            addon_utils.disable("rigify", default_set=True)
            # Rigify 5.0's unregister leaves its load_post handler, which then fails on
            # every file opened (its properties are gone).
            for handler in list(bpy.app.handlers.load_post):
                if handler not in handlers:
                    bpy.app.handlers.load_post.remove(handler)


def _metarig(module, keep=None):
    """A metarig of the Rigify module; with `keep`, only the bones it keeps, all deforming."""
    import bpy

    data = bpy.data.armatures.new("Rig")
    arm = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    importlib.import_module(module).create(arm)
    if keep is not None:
        bpy.ops.object.mode_set(mode="EDIT")
        for bone in list(data.edit_bones):
            if not keep(bone.name):
                data.edit_bones.remove(bone)
        bpy.ops.object.mode_set(mode="OBJECT")
        for bone in data.bones:
            bone.use_deform = True
    return arm


def _generated(metarig):
    """The rig Rigify generates from `metarig` (which is removed)."""
    import bpy

    select(metarig)
    with contextlib.redirect_stdout(io.StringIO()):
        bpy.ops.pose.rigify_generate()
    rig = metarig.data.rigify_target_rig
    bpy.data.objects.remove(metarig)
    return rig


def _skeleton_graph(arm, spec):
    """(nodes (k, 3), edges, radii (k,)): the bones' heads and tails (coincident ones merged),
    long bones split every `step`, and connectors where a bone's head is on no ancestor."""
    bones = sorted(arm.data.bones, key=lambda b: len(b.parent_recursive))
    ends = np.array([b.head_local for b in bones] + [b.tail_local for b in bones])
    tol = 1e-4 * float(np.linalg.norm(np.ptp(ends, axis=0)))
    nodes, radii, edges, bone_nodes = [], [], [], {}

    def node(p, r):
        p = np.asarray(p, float)
        for i, q in enumerate(nodes):
            if np.linalg.norm(q - p) < tol:
                radii[i].append(r)
                return i
        nodes.append(p)
        radii.append([r])
        return len(nodes) - 1

    for b in bones:  # bench setup: a few dozen bones
        r = spec["radius"](b.name, b.length)
        if b.name in spec["skip"]:
            bone_nodes[b.name] = []
            continue
        head = node(b.head_local, r)
        up = [b.parent, *b.parent_recursive] if b.parent else []
        if b.name in spec["attach"]:
            base = arm.data.bones[spec["attach"][b.name]]
            up = [base, *base.parent_recursive]
        if up and not any(head in bone_nodes.get(a.name, ()) for a in up):
            for a in up:
                if bone_nodes.get(a.name):
                    near = min(bone_nodes[a.name], key=lambda k: np.linalg.norm(nodes[k] -
                                                                                nodes[head]))
                    if b.name in spec["snap"]:  # its skin starts at that node
                        if head == len(nodes) - 1 and len(radii[head]) == 1:
                            nodes.pop()
                            radii.pop()
                        head = near
                        radii[head].append(r)
                    elif near != head:
                        edges.append((near, head))
                    break
        steps = 1 if spec["one_segment"](b.name) else \
            int(min(6, max(1, math.ceil(b.length / spec["step"]))))
        chain = [head] + [node(np.array(b.head_local) + (np.array(b.tail_local) -
                                                         np.array(b.head_local)) * k / steps, r)
                          for k in range(1, steps + 1)]
        edges += list(zip(chain[:-1], chain[1:], strict=True))
        bone_nodes[b.name] = chain
    return np.array(nodes), edges, np.array([np.mean(r) for r in radii])


def _skin(arm, spec):
    """The skin mesh object: Skin and Subdivision Surface (level 2) applied, loose parts the
    Skin modifier leaves removed and small holes at its branch hulls filled."""
    import bmesh
    import bpy

    nodes, edges, radii = _skeleton_graph(arm, spec)
    graph = bpy.data.meshes.new("Skeleton graph")
    graph.from_pydata(nodes.tolist(), edges, [])
    graph.update()
    source = bpy.data.objects.new("Skeleton graph", graph)
    bpy.context.scene.collection.objects.link(source)
    source.modifiers.new("Skin", "SKIN").branch_smoothing = 0.0
    for i, r in enumerate(radii):
        graph.skin_vertices[0].data[i].radius = (float(r), float(r))
        graph.skin_vertices[0].data[i].use_root = i == 0
    subdivision = source.modifiers.new("Subdivision", "SUBSURF")
    subdivision.levels = subdivision.render_levels = 2
    mesh = bpy.data.meshes.new_from_object(
        source.evaluated_get(bpy.context.evaluated_depsgraph_get()))
    bpy.data.objects.remove(source)
    bm = bmesh.new()
    bm.from_mesh(mesh)
    bmesh.ops.delete(bm, geom=[e for e in bm.edges if not e.link_faces], context="EDGES")
    bmesh.ops.delete(bm, geom=[v for v in bm.verts if not v.link_faces], context="VERTS")
    boundary = [e for e in bm.edges if e.is_boundary]
    if boundary:
        filled = bmesh.ops.holes_fill(bm, edges=boundary, sides=0)["faces"]
        bmesh.ops.triangulate(bm, faces=filled)
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
    bm.to_mesh(mesh)
    bm.free()
    mesh.shade_smooth()
    obj = bpy.data.objects.new("Body", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj
