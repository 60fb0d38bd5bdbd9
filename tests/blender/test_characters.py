"""Real characters (DESIGN.md §1.5): many meshes on one armature, loose pieces, rigid parts
parented to bones. Compared on every frame with Blender's own Armature modifier (a copy of each
skinned mesh made before binding), through the operators and through the command line."""

import importlib

import bpy
import numpy as np
import pytest

from simplex_deform.bench import characters

from blender_helpers import DATA, activate, evaluated_positions, rest_positions


def _references(meshes, arm):
    """Copies that keep Blender's Armature modifier, driven by a copy of the armature (same
    action, same rest): Blender's own result, every frame, and not bound with the rig."""
    twin = arm.copy()
    twin.name = arm.name + ".blender"
    bpy.context.scene.collection.objects.link(twin)
    refs = {}
    for obj in meshes:
        ref = obj.copy()
        ref.data = obj.data.copy()
        ref.name = obj.name + ".blender"
        ref.parent = twin
        for mod in ref.modifiers:
            if mod.type == "ARMATURE":
                mod.object = twin
        bpy.context.scene.collection.objects.link(ref)
        refs[obj.name] = ref
    return refs


def _all_owned(obj):
    mesh = obj.data
    owner = np.empty(len(mesh.polygons), dtype=np.int32)
    mesh.attributes["simplex_bone"].data.foreach_get("value", owner)
    owned = np.zeros(len(mesh.polygons), dtype=bool)
    mesh.attributes["simplex_owned"].data.foreach_get("value", owned)
    return owned.all() and (owner >= 0).all() and (owner < len(obj.simplex_deform.bones)).all()


def _triangles(obj):
    """The mesh's faces fan-triangulated, as bind does."""
    from simplex_deform.blender import mesh_io
    from simplex_deform.core.mesh import triangulate_polygons

    return triangulate_polygons(*mesh_io.polygons(obj.data))[0]


def _pieces(obj):
    """Connected pieces of the mesh after welding: (n,) label per original vertex."""
    from simplex_deform.core import mesh as meshlib

    rest = rest_positions(obj)
    size = np.linalg.norm(np.ptp(rest, axis=0))
    _, index = meshlib.weld(rest, 1e-6 * size)
    _, labels = meshlib.connected_components(int(index.max()) + 1, index[_triangles(obj)])
    return labels[index]


def _check_frames(scene, arm, meshes, refs, frames, rigid_vertices, parented=()):
    """On every frame: every face owned; rigid pieces equal Blender to 1e-6 of the size; every
    other piece follows Blender's result (its median vertex within 2% of the size: the piece
    neither drifts nor stays behind; at joints and along twisting bones it differs on purpose).
    Returns the worst deviations (rigid, other pieces' median)."""
    worst = [0.0, 0.0]
    parented_rest = {o.name: o.matrix_parent_inverse.copy() for o in parented}
    pieces = {o.name: _pieces(o) for o in meshes}
    for frame in frames:
        scene.frame_set(int(frame))
        for obj in meshes:
            assert obj.simplex_deform.last_error == ""
            assert _all_owned(obj)
            ours, blender = evaluated_positions(obj), evaluated_positions(refs[obj.name])
            rest = rest_positions(obj)
            size = np.linalg.norm(np.ptp(rest, axis=0))
            deviation = np.linalg.norm(ours - blender, axis=1) / size
            rigid = rigid_vertices.get(obj.name, np.zeros(0, int))
            if len(rigid):
                worst[0] = max(worst[0], deviation[rigid].max())
            other = np.ones(len(rest), bool)
            other[rigid] = False
            for p in np.unique(pieces[obj.name][other]):
                worst[1] = max(worst[1], np.median(deviation[pieces[obj.name] == p]))
        for obj in parented:  # left alone: no modifier of ours, not bound, same parenting
            assert not obj.simplex_deform.is_bound and not any(
                m.type == "NODES" for m in obj.modifiers)
            assert obj.matrix_parent_inverse == parented_rest[obj.name]
    assert worst[0] < 1e-6, f"a rigid piece is off Blender's result by {worst[0]:.2e}"
    assert worst[1] < 0.02, f"a piece is off Blender's result by {worst[1]:.4f} of the size"
    return worst


def _registry(extension):
    return importlib.import_module(extension.__name__ + ".simplex_deform.blender.registry")


def test_procedural_character_through_the_operators(empty_scene, extension):
    parts = characters.build()
    arm = parts["armature"]
    refs = _references(parts["skinned"], arm)
    activate(arm)
    assert bpy.ops.simplex_deform.bind_rig() == {"FINISHED"}
    skin, torso = parts["skinned"]
    assert skin.simplex_deform.is_bound and torso.simplex_deform.is_bound
    assert not any(o.simplex_deform.is_bound for o in parts["bone_parented"])
    assert not any(r.simplex_deform.is_bound for r in refs.values())
    report = _registry(extension).get(skin).deformer.report
    # The skin, the elbow ball and nine finger segments; all but the skin are rigid.
    assert report.pieces == 1 + len(parts["pieces"])
    assert report.rigid_pieces == len(parts["pieces"])
    rigid = np.concatenate([np.arange(a, b) for _, a, b in parts["pieces"]])
    worst = _check_frames(bpy.context.scene, arm, parts["skinned"], refs, range(1, 21),
                          {skin.name: rigid}, parented=parts["bone_parented"])
    print(f"procedural character: rigid {worst[0]:.1e}, pieces' median {worst[1]:.4f}")


def test_procedural_character_with_the_bone_band_follows_blender(empty_scene, extension):
    """Joint Band: Bone Length (the earlier default) on the same character: every piece
    follows Blender's result within 2% too."""
    parts = characters.build()
    arm = parts["armature"]
    refs = _references(parts["skinned"], arm)
    for obj in parts["skinned"]:
        obj.simplex_deform.band = "BONE"
    activate(arm)
    assert bpy.ops.simplex_deform.bind_rig() == {"FINISHED"}
    skin = parts["skinned"][0]
    assert _registry(extension).get(skin).deformer.settings.band == "bone"
    rigid = np.concatenate([np.arange(a, b) for _, a, b in parts["pieces"]])
    worst = _check_frames(bpy.context.scene, arm, parts["skinned"], refs, range(1, 21),
                          {skin.name: rigid}, parented=parts["bone_parented"])
    print(f"procedural character, bone band: pieces' median {worst[1]:.4f}")


def test_procedural_character_through_the_command_line(empty_scene, extension, tmp_path, capsys):
    parts = characters.build()
    _references(parts["skinned"], parts["armature"])
    source = str(tmp_path / "character.blend")
    bpy.ops.wm.save_as_mainfile(filepath=source)
    cli = importlib.import_module(extension.__name__ + ".simplex_deform.cli")
    out = str(tmp_path / "bound.blend")
    assert cli.main(["bind", source, "--armature", "CharRig", "--out", out]) == 0
    printed = capsys.readouterr().out
    assert "bound 'ArmSkin'" in printed and "bound 'Torso'" in printed
    for name in ("EyeL", "EyeR", "Prop"):
        assert f"left '{name}' alone: parented to bone" in printed
    bpy.ops.wm.open_mainfile(filepath=out)
    arm = bpy.data.objects["CharRig"]
    meshes = [bpy.data.objects["ArmSkin"], bpy.data.objects["Torso"]]
    refs = {o.name: bpy.data.objects[o.name + ".blender"] for o in meshes}
    rigid = np.concatenate([np.arange(a, b) for _, a, b in parts["pieces"]])
    _check_frames(bpy.context.scene, arm, meshes, refs, range(1, 21, 3),
                  {"ArmSkin": rigid},
                  parented=[bpy.data.objects[n] for n in ("EyeL", "EyeR", "Prop")])


def _robot(path=DATA / "RobotExpressive.glb"):
    bpy.ops.import_scene.gltf(filepath=str(path))
    return next(o for o in bpy.data.objects if o.type == "ARMATURE")


@pytest.mark.parametrize("action", ["Dance", "Walking", "Wave"])
def test_robot_expressive_binds_its_hands_and_leaves_its_rigid_parts(empty_scene, extension,
                                                                    action):
    arm = _robot()
    actions = importlib.import_module(extension.__name__ + ".simplex_deform.blender.actions")
    meshes, left = actions.rig_meshes(arm, bpy.context.scene)
    assert sorted(o.name for o in meshes) == ["Hand.L", "Hand.R"]
    reasons = dict((o.name, why) for o, why in left)
    assert len([w for w in reasons.values() if w.startswith("parented to bone")]) == 12
    assert reasons["Icosphere"] == "a bone display shape"
    refs = _references(meshes, arm)
    activate(meshes[0])
    assert bpy.ops.simplex_deform.bind_rig() == {"FINISHED"}
    # Blender 4.2's glTF importer names the action per object ("Dance_RobotArmature").
    clip = bpy.data.actions.get(action) or bpy.data.actions[f"{action}_{arm.name}"]
    for rig in (arm, bpy.data.objects[arm.name + ".blender"]):
        rig.animation_data.action = clip
    start, end = clip.frame_range
    parented = [o for o in bpy.data.objects if o.name in reasons and o.parent_type == "BONE"]
    worst = _check_frames(bpy.context.scene, arm, meshes, refs,
                          np.linspace(start, end, 8).astype(int), {}, parented=parented)
    print(f"RobotExpressive {action}: pieces' median {worst[1]:.4f}")


def test_a_mesh_of_rigid_parts_keeps_blenders_own_modifier(empty_scene, extension, tmp_path):
    from simplex_deform.bench import characters as procedural

    arm = procedural.build_parts_robot(parts=6, bones=4)
    parts = [o for o in bpy.data.objects if o.type == "MESH"]
    refs = _references(parts, arm)
    activate(arm)
    assert bpy.ops.simplex_deform.bind_rig() == {"FINISHED"}
    for obj in parts:
        s = obj.simplex_deform
        assert s.is_bound and s.rig_exact
        assert all(m.show_viewport for m in obj.modifiers if m.type == "ARMATURE")
        assert not any(m.type == "NODES" for m in obj.modifiers)
    bpy.context.scene.frame_set(10)
    for obj in parts:
        assert np.array_equal(evaluated_positions(obj), evaluated_positions(refs[obj.name]))
    # A weight on a second bone: the rig's blend is not one bone's map, so we solve instead.
    first = parts[0]
    other = next(b.name for b in arm.data.bones if b.name not in first.vertex_groups)
    first.vertex_groups.new(name=other).add([0], 0.5, "REPLACE")
    activate(first)
    assert bpy.ops.simplex_deform.bind() == {"FINISHED"}
    assert not first.simplex_deform.rig_exact
    assert any(m.type == "NODES" for m in first.modifiers)
    cli = importlib.import_module(extension.__name__ + ".simplex_deform.cli")
    path = str(tmp_path / "parts.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    assert cli.main(["bake", path, "--frames", "1:3"]) == 0


def test_a_bone_parented_mesh_is_refused_not_moved_twice(empty_scene, extension, tmp_path):
    cli = importlib.import_module(extension.__name__ + ".simplex_deform.cli")
    out = str(tmp_path / "x.blend")
    code = cli.main(["bind", str(DATA / "RobotExpressive.glb"), "--mesh", "Head", "--out", out])
    assert code == 1
    head = bpy.data.objects["Head"]
    assert not head.simplex_deform.is_bound and not any(m.type == "NODES" for m in head.modifiers)
    activate(head)
    for armature in (None, bpy.data.objects["RobotArmature"]):  # before one is chosen, too
        head.simplex_deform.armature = armature
        with pytest.raises(RuntimeError, match="parented to bone 'Head'"):
            bpy.ops.simplex_deform.bind()
        assert not head.simplex_deform.is_bound


def test_an_unweighted_loose_piece_is_owned_whole_by_its_nearest_bone(empty_scene, extension):
    """Ownership from weights only: a piece none of whose vertices carries weight (a button
    skinned to nothing) still gets an owner, as a whole, the bone nearest it."""
    import bmesh

    parts = characters.build()
    skin = parts["skinned"][0]
    bm = bmesh.new()
    bm.from_mesh(skin.data)
    before = len(bm.faces)
    button = bmesh.ops.create_cube(bm, size=0.05)
    bmesh.ops.translate(bm, vec=(1.5, 0.0, 1.6), verts=button["verts"])  # above the forearm
    bm.to_mesh(skin.data)
    bm.free()
    skin.simplex_deform.ownership = "WEIGHTS"
    skin.simplex_deform.armature = parts["armature"]
    activate(skin)
    assert bpy.ops.simplex_deform.bind() == {"FINISHED"}
    assert _all_owned(skin)
    owner = np.empty(len(skin.data.polygons), dtype=np.int32)
    skin.data.attributes["simplex_bone"].data.foreach_get("value", owner)
    table = [b.name for b in skin.simplex_deform.bones]
    assert {table[o] for o in owner[before:]} == {"forearm"}


def test_weights_only_on_a_mesh_without_weights_says_how_to_segment(empty_scene, extension):
    """Ownership: Weights on a mesh with no vertex groups binds each piece rigidly to its
    nearest bone (what a rigid part needs) and the report says so and names the way out."""
    from simplex_deform.blender import ownership

    parts = characters.build()
    skin, arm = parts["skinned"][0], parts["armature"]
    skin.vertex_groups.clear()
    faces = len(skin.data.polygons)
    report = ownership.assign(skin, arm, "WEIGHTS")
    assert report.by_weights == 0 and report.by_whole_piece == faces
    assert "no vertex is weighted to a deform bone" in report.summary()
    report = ownership.assign(skin, arm, "AUTO")
    assert report.by_geometry == faces and "no vertex is weighted" not in report.summary()
    owner = np.empty(faces, dtype=np.int32)
    skin.data.attributes["simplex_bone"].data.foreach_get("value", owner)
    assert len(np.unique(owner)) > 3  # segmented, not one rigid piece


def test_bone_display_shapes_are_left_alone_in_one_line(empty_scene, extension):
    """A rig with many bone display shapes (a Rigify rig has 80 widget meshes) says so once,
    naming a few; every other mesh left alone keeps its own line."""
    actions = importlib.import_module(extension.__name__ + ".simplex_deform.blender.actions")
    data = bpy.data.armatures.new("Rig")
    arm = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(arm)
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    for k in range(5):
        bone = data.edit_bones.new(f"b{k}")
        bone.head, bone.tail = (k, 0, 0), (k, 0, 1)
    bpy.ops.object.mode_set(mode="OBJECT")
    for k, pose_bone in enumerate(arm.pose.bones):
        shape = bpy.data.objects.new(f"WGT-b{k}", bpy.data.meshes.new(f"WGT-b{k}"))
        bpy.context.scene.collection.objects.link(shape)
        pose_bone.custom_shape = shape
    eye = bpy.data.objects.new("Eye", bpy.data.meshes.new("Eye"))
    bpy.context.scene.collection.objects.link(eye)
    eye.parent, eye.parent_type, eye.parent_bone = arm, "BONE", "b0"
    _, left = actions.rig_meshes(arm, bpy.context.scene)
    assert len(left) == 6
    assert actions.left_out_lines(left) == [
        "left 'Eye' alone: parented to bone 'b0': it already moves rigidly with it",
        "left 5 bone display shapes alone ('WGT-b0', 'WGT-b1', 'WGT-b2' and 2 more)"]


def test_bones_owning_no_face_are_named_only_where_the_mesh_is_weighted_to_them(empty_scene,
                                                                               extension):
    """A part weighted to one bone (an eye, a hair card) owns no face of the other bones and
    says nothing of them; a bone weighted on a mesh whose faces all go to another is named
    (its weights have no effect)."""
    from blender_helpers import cylinder_rig

    actions = importlib.import_module(extension.__name__ + ".simplex_deform.blender.actions")
    cyl, arm = cylinder_rig()
    cyl.modifiers.new("Armature", "ARMATURE").object = arm
    lower = cyl.vertex_groups.new(name="lower")
    lower.add(list(range(len(cyl.data.vertices))), 1.0, "REPLACE")
    cyl.simplex_deform.armature = arm
    summary = actions.bind(cyl)
    assert summary.rig_exact and "no face" not in summary.line()
    actions.unbind(cyl)
    upper = cyl.vertex_groups.new(name="upper")  # weighted, but outweighed everywhere
    upper.add([v.index for v in cyl.data.vertices if v.co.z > 1.5], 0.3, "REPLACE")
    summary = actions.bind(cyl)
    assert "owning no face (their weights have no effect): upper" in summary.line()


def _weighted_wholly(obj, bone):
    """Vertices whose weight on `bone` is above 0.99."""
    group = obj.vertex_groups[bone].index
    return np.array([v.index for v in obj.data.vertices
                     if any(g.group == group and g.weight > 0.99 for g in v.groups)])


def _gaps(garment, body):
    """Signed distance of each garment vertex from the body's surface (negative: inside)."""
    from mathutils.bvhtree import BVHTree

    tree = BVHTree.FromPolygons(evaluated_positions(body).tolist(),
                                [list(p.vertices) for p in body.data.polygons])
    out = []
    for p in evaluated_positions(garment):
        near, normal, _, _ = tree.find_nearest(p)
        out.append(np.dot(p - np.array(near), np.array(normal)))
    return np.array(out)


def test_a_layered_character_binds_its_body_and_its_shirt_follows_on_surface_deform(
        empty_scene, extension):
    """A new user's character (bench/layered_character.py): a body with automatic weights, an
    open shirt over it, hair cards and eyes weighted to the head, a sword parented to a hand.
    The shirt is put on Blender's Surface Deform bound to the body (README, Real characters).
    Bind All binds the body, keeps Blender's own modifier on the hair and the eyes (exactly the
    rig) and leaves the sword and the shirt alone; every frame the body follows Blender's
    result and the shirt keeps its gap over the body (no vertex inside it: bound with the
    rig's weights like the body, 9 are at frame 20, with Blender's Armature modifier 22); a
    bone renamed mid-shot changes nothing."""
    from simplex_deform.bench import layered_character

    parts = layered_character.build()
    arm = parts["armature"]
    body, shirt = parts["skinned"]
    refs = _references([body] + parts["rigid"], arm)
    shirt.modifiers.remove(shirt.modifiers["Armature"])
    follow = shirt.modifiers.new("SurfaceDeform", "SURFACE_DEFORM")
    follow.target = body
    with bpy.context.temp_override(object=shirt, active_object=shirt):
        assert bpy.ops.object.surfacedeform_bind(modifier=follow.name) == {"FINISHED"}
    rest_gap = np.median(_gaps(shirt, body))
    activate(arm)
    assert bpy.ops.simplex_deform.bind_rig() == {"FINISHED"}
    assert body.simplex_deform.is_bound and not body.simplex_deform.rig_exact
    assert all(o.simplex_deform.rig_exact for o in parts["rigid"])
    assert not parts["bone_parented"].simplex_deform.is_bound
    assert not shirt.simplex_deform.is_bound
    actions = importlib.import_module(extension.__name__ + ".simplex_deform.blender.actions")
    left = dict((o.name, why) for o, why in actions.rig_meshes(arm, bpy.context.scene)[1])
    assert left["Shirt"] == "it follows 'Body' through its Surface Deform modifier " \
                            "'SurfaceDeform'"
    bound = [body] + parts["rigid"]
    note = actions.rigid_parts_line(bound, actions.rig_meshes(arm, bpy.context.scene)[1])
    assert note.startswith("'Hair', 'Eyes', 'Sword' move exactly with their bones, while the "
                           "skin of 'Body' can lie") and "raise Joint Follow (3–10)" in note
    body.simplex_deform.joint_follow = 3.0
    assert actions.rigid_parts_line(bound, []) is None
    body.simplex_deform.joint_follow = 0.3
    rigid = {o.name: np.arange(len(o.data.vertices)) for o in parts["rigid"]}
    frames = (1, 10, 20, 30, 40)
    _check_frames(bpy.context.scene, arm, [body] + parts["rigid"], refs, frames, rigid,
                  [parts["bone_parented"]])
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        gaps = _gaps(shirt, body)
        assert (gaps > 0).all() and abs(np.median(gaps) - rest_gap) < 0.05 * rest_gap
    bpy.context.scene.frame_set(20)
    before = evaluated_positions(body)
    arm.data.bones["forearm.L"].name = "lower_arm.L"
    bpy.context.scene.frame_set(21)
    bpy.context.scene.frame_set(20)
    assert body.simplex_deform.last_error == ""
    assert np.abs(evaluated_positions(body) - before).max() < 1e-6


def test_joint_follow_holds_a_head_that_raised_arms_pull_off(empty_scene, extension):
    """Raising both arms 70° (elbows 90°) of the layered character moves its body's head with
    the defaults, while hair and eyes on Blender's modifier stay exactly on the head bone
    (README, Real characters); Joint Follow 10 holds the head within 0.5% of the height, a
    fifth of the defaults' distance or less, with no fold-over."""
    from simplex_deform.bench import layered_character
    from simplex_deform.core import metrics

    parts = layered_character.build()
    arm = parts["armature"]
    body = parts["skinned"][0]
    refs = _references([body], arm)
    head = _weighted_wholly(body, "head")
    assert len(head) > 20
    arm.animation_data.action = None
    refs[body.name].parent.animation_data.action = None
    off = {}
    for follow in (0.3, 10.0):
        body.simplex_deform.joint_follow = follow
        activate(body)
        body.simplex_deform.armature = arm
        assert bpy.ops.simplex_deform.bind() == {"FINISHED"}
        for rig in (arm, refs[body.name].parent):
            layered_character.set_pose(rig, layered_character.ARMS)
        ours, blender = evaluated_positions(body), evaluated_positions(refs[body.name])
        off[follow] = np.linalg.norm(ours[head] - blender[head], axis=1).mean() / \
            layered_character.HEIGHT
        rest = rest_positions(body)
        assert metrics.fold_overs(rest, ours, _triangles(body)) == 0
        assert bpy.ops.simplex_deform.unbind() == {"FINISHED"}
        for rig in (arm, refs[body.name].parent):
            layered_character.set_pose(rig, {})
    assert off[10.0] < 0.005 and off[10.0] < 0.2 * off[0.3], off
