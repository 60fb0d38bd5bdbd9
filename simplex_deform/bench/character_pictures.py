"""Pictures of a whole character mid-animation, Blender's Armature modifier | Simplex Deform:
RobotExpressive dancing (its hands bound, its rigid parts left alone), whole and the right hand
close up. Needs the bpy module."""

import os

FRAME = 40  # mid-dance


def robot_dance(data_dir, out_dir, say=print):
    import bpy

    from ..blender import actions, render

    os.makedirs(out_dir, exist_ok=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=os.path.join(data_dir, "RobotExpressive.glb"))
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    arm.animation_data.action = bpy.data.actions["Dance"]
    scene = bpy.context.scene
    meshes, _ = actions.rig_meshes(arm, scene)
    everything = [o for o in scene.objects if o.type == "MESH" and o.name != "Icosphere"]
    bpy.data.objects["Icosphere"].hide_render = True
    render.workbench(scene, resolution=(420, 480))
    scene.display.shading.color_type = "OBJECT"
    paths = {}
    for method in ("blender", "simplex"):
        if method == "simplex":
            actions.bind_meshes(meshes, arm, {}, say=lambda line: None)
        scene.frame_set(FRAME)
        for view, objects, margin in (("whole", everything, 1.05),
                                      ("hand", [bpy.data.objects["Hand.R"]], 1.2)):
            render.frame_camera(scene, objects, direction=(0.0, 1.0, -0.1), margin=margin)
            paths[method, view] = render.render_still(
                scene, os.path.join(out_dir, f"robot_{view}_{method}.png"))
    out = []
    for view in ("whole", "hand"):
        out.append(render.side_by_side([paths["blender", view], paths["simplex", view]],
                                       os.path.join(out_dir, f"robot_dance_{view}.png")))
        say(f"picture: {out[-1]} (Blender's Armature modifier | Simplex Deform)")
    return out
