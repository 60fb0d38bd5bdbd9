"""The demo scene: a procedural creature (body, four legs, neck and head, a tail) grown from a
joint graph with Blender's Skin modifier, an armature on the same graph, and a short animation
that bends and twists its joints."""

import bpy
import numpy as np

# Joint graph: name -> (position, parent joint, skin radius). Bones run parent -> child.
JOINTS = {
    "hips": ((0.0, 0.6, 1.0), None, 0.32),
    "chest": ((0.0, -0.7, 1.05), "hips", 0.36),
    "neck": ((0.0, -1.25, 1.55), "chest", 0.18),
    "head": ((0.0, -1.75, 1.75), "neck", 0.26),
    "snout": ((0.0, -2.2, 1.65), "head", 0.14),
    "tail1": ((0.0, 1.25, 1.15), "hips", 0.16),
    "tail2": ((0.0, 1.9, 1.45), "tail1", 0.11),
    "tail3": ((0.0, 2.5, 1.9), "tail2", 0.06),
}
for side, x in (("L", 0.3), ("R", -0.3)):
    for end, y, base in (("front", -0.7, "chest"), ("back", 0.6, "hips")):
        JOINTS[f"{end}_hip_{side}"] = ((x, y, 0.95), base, 0.2)
        JOINTS[f"{end}_knee_{side}"] = ((x, y - 0.05, 0.5), f"{end}_hip_{side}", 0.13)
        JOINTS[f"{end}_foot_{side}"] = ((x, y - 0.15, 0.08), f"{end}_knee_{side}", 0.1)
FRAMES = 48


def build_creature():
    """(mesh object, armature object) in the current scene."""
    names = list(JOINTS)
    index = {n: i for i, n in enumerate(names)}
    verts = [JOINTS[n][0] for n in names]
    edges = [(index[JOINTS[n][1]], index[n]) for n in names if JOINTS[n][1]]
    mesh = bpy.data.meshes.new("Creature")
    mesh.from_pydata(verts, edges, [])
    obj = bpy.data.objects.new("Creature", mesh)
    bpy.context.scene.collection.objects.link(obj)
    skin = obj.modifiers.new("Skin", "SKIN")
    skin.use_smooth_shade = True
    for n, sv in zip(names, mesh.skin_vertices[0].data, strict=True):
        r = JOINTS[n][2]
        sv.radius = (r, r)
    mesh.skin_vertices[0].data[index["hips"]].use_root = True
    subdivision = obj.modifiers.new("Subdivision", "SUBSURF")
    subdivision.levels = 2
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.modifier_apply(modifier=skin.name)
    bpy.ops.object.modifier_apply(modifier=subdivision.name)
    arm = bpy.data.objects.new("CreatureRig", bpy.data.armatures.new("CreatureRig"))
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    bones = {}
    for n in names:
        parent = JOINTS[n][1]
        if parent is None:
            continue
        bone = arm.data.edit_bones.new(n)
        bone.head, bone.tail = JOINTS[parent][0], JOINTS[n][0]
        grand = JOINTS[parent][1]
        if grand is not None and parent in bones:
            bone.parent = bones[parent]
            bone.use_connect = True
        elif grand is not None:
            bone.parent = bones.get(parent)
        bones[n] = bone
    # The spine bone "chest" (hips -> chest) is the root; the rest hang from it.
    for n, bone in bones.items():
        if bone.parent is None and n != "chest":
            bone.parent = bones["chest"]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj, arm


def animate(arm):
    """Legs swing, knees bend, the tail twists and curls, the neck nods."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    for pb in arm.pose.bones:
        pb.rotation_mode = "XYZ"
    for frame in range(1, FRAMES + 1, 4):
        phase = 2 * np.pi * (frame - 1) / FRAMES
        for name, amount, offset in (("front_knee_L", 0.6, 0.0), ("front_knee_R", 0.6, np.pi),
                                     ("back_knee_L", 0.6, np.pi), ("back_knee_R", 0.6, 0.0)):
            hip = arm.pose.bones[name]
            hip.rotation_euler = (amount * np.sin(phase + offset), 0.0, 0.0)
            hip.keyframe_insert("rotation_euler", frame=frame)
        for name, offset in (("front_foot_L", 0.0), ("front_foot_R", np.pi),
                             ("back_foot_L", np.pi), ("back_foot_R", 0.0)):
            knee = arm.pose.bones[name]
            knee.rotation_euler = (-0.9 * max(0.0, np.sin(phase + offset)), 0.0, 0.0)
            knee.keyframe_insert("rotation_euler", frame=frame)
        for name, curl in (("tail2", 0.5), ("tail3", 0.7)):
            tail = arm.pose.bones[name]
            tail.rotation_euler = (curl * np.sin(phase), 1.2 * np.sin(phase), 0.4 * np.cos(phase))
            tail.keyframe_insert("rotation_euler", frame=frame)
        neck = arm.pose.bones["head"]
        neck.rotation_euler = (0.35 * np.sin(2 * phase), 0.0, 0.5 * np.sin(phase))
        neck.keyframe_insert("rotation_euler", frame=frame)


def build_scene():
    """A fresh scene with the animated creature, not yet bound. Returns (mesh, armature)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    obj, arm = build_creature()
    animate(arm)
    return obj, arm


def run(out_dir, say=print):
    """Build, bind, render a strip of frames with Workbench and save the .blend."""
    import os

    from . import commands, render

    os.makedirs(out_dir, exist_ok=True)
    obj, arm = build_scene()
    commands.bind_meshes([obj], arm, {}, say)
    scene = bpy.context.scene
    render.workbench(scene, resolution=(480, 360))
    scene.display.shading.color_type = "SINGLE"
    scene.display.shading.single_color = (0.8, 0.45, 0.25)
    render.frame_camera(scene, [obj], direction=(1.0, 0.3, -0.3), margin=1.2)
    frames = []
    for frame in (1, 9, 17, 25, 33, 41):
        scene.frame_set(frame)
        frames.append(render.render_still(scene, os.path.join(out_dir, f"frame_{frame:04d}.png")))
    strip = render.side_by_side(frames, os.path.join(out_dir, "demo_strip.png"))
    blend = commands.save(os.path.join(out_dir, "demo.blend"))
    say(f"frames: {', '.join(frames)}")
    say(f"strip: {strip}")
    say(f"scene: {blend}")
    return frames, strip, blend
