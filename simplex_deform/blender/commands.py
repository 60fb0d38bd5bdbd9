"""Headless commands behind the command line (cli.py): open or import a file, bind, bake,
render. Errors are SimplexDeformError with one clear line."""

import os

import bpy

from ..core.errors import CommandError
from . import actions, bake, render

IMPORTERS = {".glb": "gltf", ".gltf": "gltf", ".fbx": "fbx"}


def load(path):
    """Open a .blend, or import a .glb / .gltf / .fbx into an empty scene."""
    if not os.path.isfile(path):
        raise CommandError(f"no such file: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".blend":
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
        return
    if ext not in IMPORTERS:
        raise CommandError(f"unsupported format '{ext}': use .blend, .glb, .gltf or .fbx")
    bpy.ops.wm.read_homefile(use_empty=True)
    if IMPORTERS[ext] == "fbx":
        import addon_utils

        addon_utils.enable("io_scene_fbx", default_set=False)
        bpy.ops.import_scene.fbx(filepath=os.path.abspath(path))
    else:
        bpy.ops.import_scene.gltf(filepath=os.path.abspath(path))


def import_skinned(path, mesh_name=None):
    """Load a rig and keep only one mesh: `mesh_name`, else its skinned mesh (the one with the
    most vertex groups; glTF imports add small bone-shape meshes). Returns (mesh object,
    armature object)."""
    load(path)
    armature = find_armature()
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    if not meshes:
        raise CommandError(f"{path} has no mesh")
    if mesh_name is not None and mesh_name not in bpy.data.objects:
        raise CommandError(f"no mesh named '{mesh_name}' in {path}")
    obj = bpy.data.objects[mesh_name] if mesh_name is not None else \
        max(meshes, key=lambda o: len(o.vertex_groups))
    for other in meshes:
        if other is not obj:
            bpy.data.objects.remove(other)
    return obj, armature


def find_armature(name=None, mesh_names=()):
    """The armature named, else the only one, else the one that deforms the meshes named (or
    any mesh) through an Armature modifier."""
    armatures = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    if name:
        match = [o for o in armatures if o.name == name]
        if not match:
            raise CommandError(f"no armature named '{name}' (found: "
                               f"{', '.join(o.name for o in armatures) or 'none'})")
        return match[0]
    if not armatures:
        raise CommandError("the file has no armature: give --armature or add one")
    if len(armatures) > 1:
        # The one that deforms the named meshes, or any mesh (a Rigify file also holds the
        # metarig, which deforms none).
        meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
        named = [o for o in meshes if o.name in (mesh_names or ())]
        deforming = [a for a in armatures if any(actions.deformed_by(o, a)
                                                 for o in (named or meshes))]
        if len(deforming) == 1:
            return deforming[0]
        if named and len(deforming) > 1:
            by = "; ".join(
                f"'{o.name}': " + (", ".join(a.name for a in armatures
                                             if actions.deformed_by(o, a)) or "none")
                for o in named)
            raise CommandError(f"the meshes named are deformed by different armatures ({by}): "
                               "bind each armature's meshes in their own run, with --armature")
        raise CommandError(f"several armatures ({', '.join(o.name for o in armatures)}): "
                           "choose one with --armature")
    return armatures[0]


def find_meshes(armature, names=None):
    """The meshes to bind: the named ones, or those the armature deforms through an Armature
    modifier. Returns (meshes, [(mesh, why it is left out)])."""
    bound, left = actions.rig_meshes(armature, bpy.context.scene)
    if not names:
        if not bound:
            raise CommandError(f"no mesh is deformed by '{armature.name}' through an Armature "
                               "modifier: give --mesh")
        return bound, left
    meshes = {o.name: o for o in bpy.context.scene.objects if o.type == "MESH"}
    missing = [n for n in names if n not in meshes]
    if missing:
        shapes = actions.custom_shapes(armature)  # a Rigify rig has 80: not worth naming
        found = sorted(n for n in meshes if meshes[n].name_full not in shapes)
        raise CommandError(f"no mesh named '{missing[0]}' (found: {', '.join(found) or 'none'}"
                           + (f"; and {len(meshes) - len(found)} bone display shapes)"
                              if len(found) < len(meshes) else ")"))
    return [meshes[n] for n in names], []  # named: the others were not asked for


def bind_meshes(meshes, armature, settings, say=print, left_out=()):
    """Bind each mesh (settings: names of Object.simplex_deform properties); say one line per
    mesh bound and per mesh left out."""
    summaries = actions.bind_meshes(meshes, armature, settings, say)
    for line in actions.left_out_lines(left_out):
        say(line)
    note = actions.rigid_parts_line(meshes, left_out, "--joint-follow")
    if note:
        say(note)
    return summaries


def animation_range(armature, scene):
    """(first, last) frame of the armature's action, else the scene's range."""
    action = armature.animation_data.action if armature.animation_data else None
    start, end = action.frame_range if action is not None else (scene.frame_start, scene.frame_end)
    return int(start), int(end)


def parse_frames(text, scene):
    if not text:
        return scene.frame_start, scene.frame_end
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise CommandError(f"frames must look like A:B, got '{text}'") from None
    if b < a:
        raise CommandError(f"frames {text}: the end comes before the start")
    return a, b


def shot_range(meshes, scene):
    """The frames the bound meshes' armatures are animated over (the union of their actions'
    ranges), else the scene's range: the default of render and bake."""
    ranges = [animation_range(o.simplex_deform.armature, scene) for o in meshes
              if o.simplex_deform.armature is not None]
    if not ranges:
        return scene.frame_start, scene.frame_end
    return min(a for a, _ in ranges), max(b for _, b in ranges)


def warn_to_stderr(text):
    import sys

    print(f"simplex_deform: warning: {text}", file=sys.stderr, flush=True)


def bound_meshes():
    meshes = [o for o in bpy.context.scene.objects
              if o.type == "MESH" and o.simplex_deform.is_bound]
    if not meshes:
        raise CommandError("no mesh in this file is bound: run bind first")
    return meshes


def bake_file(frames=None, pc2=None, say=print):
    scene = bpy.context.scene
    meshes = bound_meshes()
    scene.frame_start, scene.frame_end = (parse_frames(frames, scene) if frames
                                          else shot_range(meshes, scene))
    exact = [o for o in meshes if o.simplex_deform.rig_exact]
    meshes = [o for o in meshes if not o.simplex_deform.rig_exact]
    for obj in exact:
        say(f"'{obj.name}' moves with Blender's own Armature modifier: nothing to bake")
    if pc2 and len(meshes) > 1:
        raise CommandError("--pc2 names one file, but several meshes are bound")
    for obj in meshes:
        path, count = bake.bake_object(scene, obj, pc2, _every_tenth(obj.name, say))
        say(f"baked '{obj.name}': {count} frames to {path}")


def _every_tenth(name, say):
    """A progress callback that says a line about every tenth of the work (as render does)."""
    said = [-1]

    def progress(fraction, text):
        tenth = int(10 * fraction + 1e-9)
        if tenth > said[0]:
            said[0] = tenth
            say(f"bake {name}: {int(100 * fraction)}% {text}")
    return progress


def render_file(frames, out_dir, engine="WORKBENCH", say=print, warn=warn_to_stderr):
    scene = bpy.context.scene
    bound = bound_meshes()
    start, end = parse_frames(frames, scene) if frames else shot_range(bound, scene)
    for obj in bound:
        baked = bake.baked_range(obj) if obj.simplex_deform.baked else None
        if baked is not None and (start < baked[0] or end > baked[1]):
            warn(f"'{obj.name}' is baked for frames {baked[0]}..{baked[1]} only: frames "
                 f"outside show its first or last baked pose (bake again with --frames "
                 f"{min(start, baked[0])}:{max(end, baked[1])})")
    os.makedirs(out_dir, exist_ok=True)
    if engine == "WORKBENCH":
        render.workbench(scene, resolution=(640, 480))
    elif scene.render.engine != "BLENDER_WORKBENCH" and scene.world is None and not any(
            o.type == "LIGHT" for o in scene.objects):
        warn(f"the scene has no light and no world, so {scene.render.engine} renders it black "
             "(an imported FBX or glTF brings none): add a light, or leave out --engine "
             "(Workbench lights the meshes itself)")
    if scene.camera is None:
        render.frame_shot(scene, render.visible_meshes(scene), range(start, end + 1),
                          direction=(0.6, 1.0, -0.35))
    scene.frame_start, scene.frame_end, scene.frame_step = start, end, 1
    scene.render.filepath = os.path.join(os.path.abspath(out_dir), "frame_")
    scene.render.image_settings.file_format = "PNG"
    r = scene.render
    say(f"rendering frames {start}..{end} with {r.engine} at "
        f"{r.resolution_x * r.resolution_percentage // 100}×"
        f"{r.resolution_y * r.resolution_percentage // 100}")
    total = end - start + 1

    def rendered(scene_, *_args):  # the first frame (its time), then about every tenth
        done = scene_.frame_current - start + 1
        if done in (1, total) or done % max(1, total // 10) == 0:
            say(f"rendered frame {scene_.frame_current} ({done}/{total})")

    bpy.app.handlers.render_post.append(rendered)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.render_post.remove(rendered)
    paths = [scene.render.frame_path(frame=f) for f in range(start, end + 1)]
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        raise CommandError(f"the render did not write {missing[0]}")
    for obj in bound:
        if obj.simplex_deform.last_error:
            raise CommandError(f"'{obj.name}': {obj.simplex_deform.last_error}")
    return paths


def save(path):
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise CommandError(f"the folder {folder} does not exist")
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(path))
    return os.path.abspath(path)

