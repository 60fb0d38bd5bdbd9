"""Run in a fresh process with BLENDER_USER_RESOURCES set to an empty folder: install an
extension zip the way Blender does, enable it and bind a real rig. scipy and cholespy are hidden
from this Python's own site-packages, so the bundled wheels must provide them. Prints JSON."""

import importlib
import importlib.machinery
import json
import os
import site
import sys

HIDDEN = ("scipy", "cholespy")
DEV_SITES = {os.path.realpath(p) for p in site.getsitepackages()}


class HideDevelopmentCopies:
    """Find scipy / cholespy anywhere on sys.path except this environment's site-packages."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in HIDDEN:
            return None
        search = [p for p in sys.path if os.path.realpath(p) not in DEV_SITES]
        spec = importlib.machinery.PathFinder.find_spec(fullname, search)
        if spec is None:
            raise ModuleNotFoundError(f"{fullname} is not bundled", name=fullname)
        return spec


sys.meta_path.insert(0, HideDevelopmentCopies())
zip_path, rig_path = sys.argv[1], sys.argv[2]

import bpy  # noqa: E402
import numpy as np  # noqa: E402

addon_utils = importlib.import_module("addon_utils")  # on the path once bpy is imported

result = {"user": os.environ.get("BLENDER_USER_RESOURCES")}
bpy.ops.wm.read_homefile(use_empty=True)
result["install"] = sorted(bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True))
result["enabled"] = "bl_ext.user_default.simplex_deform" in {
    m.__name__ for m in addon_utils.modules() if addon_utils.check(m.__name__)[1]}
import scipy  # noqa: E402

result["scipy"] = scipy.__file__
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.import_scene.gltf(filepath=rig_path)
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
obj = max((o for o in bpy.data.objects if o.type == "MESH"), key=lambda o: len(o.vertex_groups))
obj.simplex_deform.armature = arm
bpy.context.view_layer.objects.active = obj
result["bind"] = sorted(bpy.ops.simplex_deform.bind())
bpy.context.scene.frame_set(12)
ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
moved = np.array([v.co for v in ev.vertices]) - np.array([v.co for v in obj.data.vertices])
result["moved"] = float(np.abs(moved).max())
result["backend"] = __import__(
    "bl_ext.user_default.simplex_deform.simplex_deform.blender.registry",
    fromlist=["registry"]).get(obj).deformer.report.backend
result["cholespy"] = sys.modules["cholespy"].__file__ if "cholespy" in sys.modules else None
print("RESULT " + json.dumps(result), flush=True)
if bpy.app.version < (4, 5, 0):  # bpy 4.2 crashes at interpreter exit (simplex_deform.__main__)
    os._exit(0)
