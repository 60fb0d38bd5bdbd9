"""The command line, one implementation behind `python -m simplex_deform` and the extension
command `blender -c simplex_deform` (bpy.utils.register_cli_command). Every failure is one line
on stderr and a non-zero exit code."""

import argparse
import math
import os
import sys

from .core.deformer import FOLLOW_MAX, JOINT_FOLLOW_MAX
from .core.errors import CommandError, SimplexDeformError
from .core.joint_follow import DEFAULT_JOINT_FOLLOW
from .core.proxy import DEFAULT_SOLVE_VERTICES
from .core.targets import DEFAULT_BEND_STRETCH, DEFAULT_BEND_VOLUME, DEFAULT_JOINT_BLEND

DEFAULT_DATA = "tests/data"  # the rigs, relative to the working directory (a checkout)


# Allowed ranges of the numeric settings, as the properties define them (properties.py; a test
# checks they agree): the command line refuses a value outside instead of clamping it. An
# IntProperty holds 32 bits (2**31 overflowed it with a traceback: the new-user check).
RANGES = {"beta": (0.0, None), "bone_follow": (0.0, FOLLOW_MAX), "joint_blend": (0.0, 0.5),
          "limb_blend": (0.0, 4.0),
          "bend_stretch": (0.0, 1.0), "bend_volume": (0.0, 1.0),
          "joint_follow": (0.0, JOINT_FOLLOW_MAX),
          "solve_vertices": (0, 2**31 - 1)}


def in_range(name, integer=False):
    """An argparse type: a finite float (or a whole number) within RANGES[name], else a usage
    error naming it."""
    low, high = RANGES[name]
    show = str if integer else "{:g}".format
    allowed = f"{show(low)} to {show(high)}" if high is not None else f"{show(low)} or more"

    def parse(text):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            kind = "a whole number" if integer else "a number"
            raise argparse.ArgumentTypeError(f"'{text}' is not {kind}") from None
        if not math.isfinite(value):  # a new user's check: "inf is outside ..." read oddly
            raise argparse.ArgumentTypeError(f"{text} is not a finite number ({allowed})")
        if not (value >= low and (high is None or value <= high)):
            raise argparse.ArgumentTypeError(f"{text} is outside the allowed range, {allowed}")
        return value

    return parse


class Parser(argparse.ArgumentParser):
    """Usage errors are one line on stderr too (and exit code 2, argparse's)."""

    def error(self, message):
        self.exit(2, f"simplex_deform: error: {message} (see {self.prog} --help)\n")


def parser():
    p = Parser(prog="python -m simplex_deform", description="Simplex Deform, headless.")
    commands = p.add_subparsers(dest="command", required=True)
    chatty = argparse.ArgumentParser(add_help=False)
    chatty.add_argument("--verbose", action="store_true",
                        help="also show Blender's own messages (importer, file, render, GPU)")

    demo = commands.add_parser("demo", parents=[chatty],
                                  help="build, bind and render the demo creature")
    demo.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")

    bind = commands.add_parser("bind", parents=[chatty],
                                  help="import or open a file, bind, save a .blend")
    bind.add_argument("input", help=".blend, .glb, .gltf or .fbx")
    bind.add_argument("--mesh", action="append", default=None,
                      help="a mesh to bind; repeat it or give a comma-separated list (default: "
                           "every mesh the armature deforms through an Armature modifier)")
    bind.add_argument("--armature", help="the armature (default: the only one)")
    bind.add_argument("--energy", choices=["anchor", "beta"], help="energy (default: anchor)")
    bind.add_argument("--beta", type=in_range("beta"),
                      help="β for the beta energy, 0 or more (default 1)")
    bind.add_argument("--bone-follow", type=in_range("bone_follow"),
                      help=f"pull the skin away from the joints onto its bones, 0 to "
                           f"{FOLLOW_MAX:g} (default 0 = off; 10-30 keep limb ends nearer their "
                           "bones)")
    bind.add_argument("--pins", help="vertex group of pinned vertices")
    bind.add_argument("--pin-target", choices=["bone", "rest", "object"])
    bind.add_argument("--pin-object", help="object the pins follow (--pin-target object)")
    bind.add_argument("--bone-mode", choices=["matrix", "segment"])
    bind.add_argument("--ownership", choices=["auto", "weights", "geometry"],
                      help="where each face's bone comes from (default auto: the rig's weights, "
                           "geometry where a face has none)")
    bind.add_argument("--twist", action=argparse.BooleanOptionalAction, default=None,
                      help="twist spreading (default on)")
    bind.add_argument("--joint-blend", type=in_range("joint_blend"),
                      help="--band bone: the fraction of the bone, 0 to 0.5 "
                           "(default 0.5; 0 = the paper's hard boundaries)")
    bind.add_argument("--band", choices=["limb", "bone"],
                      help="joint bands by limb radius (default) or by bone length")
    bind.add_argument("--limb-blend", type=in_range("limb_blend"),
                      help="--band limb: the band's half-width in limb radii, 0 to 4 "
                           f"(default {DEFAULT_JOINT_BLEND:g}; 0 = the paper's hard boundaries)")
    bind.add_argument("--bend-stretch", type=in_range("bend_stretch"),
                      help="--band limb: the share of a bent limb's stretch the band takes, "
                           f"0 to 1 (default {DEFAULT_BEND_STRETCH:g}; more lands limb ends "
                           "nearer their bones)")
    bind.add_argument("--bend-volume", type=in_range("bend_volume"),
                      help="--band limb: the share of the volume the bend stretch takes that "
                           "the band gives back by widening the limb, 0 to 1 "
                           f"(default {DEFAULT_BEND_VOLUME:g}; 1 keeps it all)")
    bind.add_argument("--joint-follow", type=in_range("joint_follow"),
                      help="--band limb: pull each joint's cross-section toward where the rig's "
                           f"bent limb passes, 0 to {JOINT_FOLLOW_MAX:g} "
                           f"(default {DEFAULT_JOINT_FOLLOW:g}; 0 = off)")
    bind.add_argument("--solve-vertices", type=in_range("solve_vertices", integer=True),
                      help="solve a mesh with at least three times this many vertices on a copy "
                           "decimated to about this many, 0 or more (default "
                           f"{DEFAULT_SOLVE_VERTICES}; 0 = every vertex)")
    bind.add_argument("--out", required=True, help="the .blend to write")

    bake = commands.add_parser("bake", parents=[chatty],
                                  help="bake the bound meshes of a .blend to PC2 caches")
    bake.add_argument("input", help="a .blend with bound meshes")
    bake.add_argument("--frames", help="A:B (default: the range of the armatures' actions, "
                                       "else the scene's range)")
    bake.add_argument("--pc2", help="the cache file (default: next to the .blend)")

    render = commands.add_parser("render", parents=[chatty],
                                  help="render frames of a .blend to PNGs")
    render.add_argument("input", help="a .blend")
    render.add_argument("--frames", help="A:B (default: the range of the armatures' actions, "
                                         "else the scene's range)")
    render.add_argument("--out", required=True, help="folder for frame_####.png")
    render.add_argument("--engine", choices=["workbench", "file"], default="workbench",
                        help="Workbench (default), or the engine saved in the file")

    bench = commands.add_parser("bench", parents=[chatty],
                                help="benchmarks (speed, memory, quality)")
    what = bench.add_mutually_exclusive_group(required=True)
    what.add_argument("--core", action="store_true",
                      help="the solver alone on procedural tubes and grids (no bpy)")
    what.add_argument("--segmentation", action="store_true",
                      help="ownership against the rigs' skin weights, with pictures")
    what.add_argument("--quality", action="store_true",
                      help="deformation quality against the Armature modifier, with pictures")
    what.add_argument("--blender", action="store_true",
                      help="frame time against Blender's Armature modifier, and bind time")
    what.add_argument("--least-distortion", action="store_true",
                      help="the bench tube's bends: the least distortion with the rig's rigid "
                           "vertices on their bones (nonlinear, slow)")
    what.add_argument("--core-case", default=None, help=argparse.SUPPRESS)
    bench.add_argument("--sizes", default=None,
                       help="comma-separated vertex counts (default 1k,10k,50k,100k,200k)")
    bench.add_argument("--data", default=None,
                       help=f"folder of the glTF rigs (default: {DEFAULT_DATA})")
    bench.add_argument("--out", default="out", help="folder for pictures (default: out)")
    bench.add_argument("--json", default=None,
                       help="also write the rows to this JSON file")

    package = commands.add_parser("package", help="build one extension zip per platform")
    package.add_argument("--out", required=True, help="folder for the zips")
    package.add_argument("--platform", action="append", default=None,
                         help="only this platform (repeatable; default: all four)")
    return p


def ensure_registered():
    """Register the extension's Blender classes when running from plain Python (bpy module)."""
    import bpy

    from . import register

    if not hasattr(bpy.types.Object, "simplex_deform"):
        register()


def _bind_settings(args):
    def upper(value):
        return value.upper() if value else None

    return {"energy": upper(args.energy), "beta": args.beta, "bone_follow": args.bone_follow,
            "pin_group": args.pins,
            "pin_target": upper(args.pin_target), "bone_mode": upper(args.bone_mode),
            "twist": args.twist, "joint_blend": args.joint_blend,
            "band": upper(args.band), "limb_blend": args.limb_blend,
            "bend_stretch": args.bend_stretch, "bend_volume": args.bend_volume,
            "joint_follow": args.joint_follow, "solve_vertices": args.solve_vertices,
            "ownership": upper(args.ownership)}


def run(args, say=None):
    if args.command == "bench":
        return run_bench(args)
    if args.command == "package":
        from . import packaging

        packaging.build(args.out, platforms=tuple(args.platform or packaging.PLATFORMS))
        return 0
    if args.command == "bind":  # before any work: where the result goes
        if os.path.splitext(args.out)[1].lower() != ".blend":
            raise CommandError(f"--out must be a .blend file, got {args.out}")
        folder = os.path.dirname(os.path.abspath(args.out))
        if not os.path.isdir(folder):
            raise CommandError(f"the folder {folder} does not exist (for --out {args.out})")
    from .console import quiet

    with quiet(enabled=not args.verbose and say is None) as (real_say, warn):
        return _run_blender(args, say or real_say, warn)


def _run_blender(args, say, warn):
    ensure_registered()
    from .blender import commands

    if args.command == "demo":
        from .blender import demo

        demo.run(args.out, say)
    elif args.command == "bind":
        commands.load(args.input)
        names = [n.strip() for item in args.mesh or () for n in item.split(",") if n.strip()]
        armature = commands.find_armature(args.armature, names)
        meshes, left_out = commands.find_meshes(armature, names)
        settings = _bind_settings(args)
        if args.pin_object:
            import bpy

            target = bpy.data.objects.get(args.pin_object)
            if target is None:
                raise CommandError(f"no object named '{args.pin_object}'")
            settings["pin_object"] = target
        commands.bind_meshes(meshes, armature, settings, say, left_out)
        say(f"saved {commands.save(args.out)}")
    elif args.command == "bake":
        if not args.input.lower().endswith(".blend"):
            raise CommandError(f"bake needs a .blend file, got {args.input}")
        commands.load(args.input)
        commands.bake_file(args.frames, args.pc2, say)
        say(f"saved {commands.save(args.input)}")
    elif args.command == "render":
        if not args.input.lower().endswith(".blend"):
            raise CommandError(f"render needs a .blend file, got {args.input}")
        commands.load(args.input)
        engine = "WORKBENCH" if args.engine == "workbench" else "FILE"
        paths = commands.render_file(args.frames, args.out, engine, say, warn)
        count = "1 frame" if len(paths) == 1 else f"{len(paths)} frames"
        say(f"wrote {count} to {os.path.abspath(args.out)}")
    return 0


def run_bench(args):
    if args.core_case:
        from .bench import core_bench

        core_bench.case_main(args.core_case)
    elif args.core:
        from .bench import core_bench

        sizes = (tuple(int(float(s)) for s in args.sizes.split(","))
                 if args.sizes else core_bench.SIZES)
        core_bench.main(sizes=sizes, json_path=args.json)
    else:
        data = args.data or DEFAULT_DATA
        if not os.path.isdir(data):
            raise CommandError(f"no rig folder at {data}")
        rig = os.path.join(data, "CesiumMan.glb")
        if args.blender and not os.path.exists(rig):
            raise CommandError(f"no CesiumMan.glb in {data}")
        from .console import quiet

        with quiet(enabled=not args.verbose) as (say, _):
            ensure_registered()  # Blender 5.2 logs its colour management as the module loads
            if args.segmentation:
                from .bench import segmentation_bench

                rows = segmentation_bench.main(data, out_dir=args.out, say=say)
                if args.json:
                    _write_rows(args.json, rows)
            elif args.quality:
                from .bench import quality_bench

                quality_bench.main(data, out_dir=args.out, json_path=args.json, say=say)
            elif args.least_distortion:
                from .bench import least_distortion

                rows = least_distortion.main(out_dir=args.out, say=say)
                if args.json:
                    _write_rows(args.json, rows)
            elif args.blender:
                from .bench import blender_bench

                rows = blender_bench.main(rig, say=say)
                rows += blender_bench.main_characters(data, say=say)
                if args.json:
                    _write_rows(args.json, rows)
    return 0


def _write_rows(path, rows):
    """The bench's rows as JSON: their numbers and names (arrays and objects left out)."""
    import json

    import numpy as np

    def plain(value):
        return value.item() if isinstance(value, np.generic) else value

    kept = [{k: plain(v) for k, v in row.items()
             if isinstance(plain(v), (int, float, str, bool, type(None)))} for row in rows]
    with open(path, "w") as f:
        json.dump(kept, f, indent=1)


def main(argv=None, prog=None):
    p = parser()
    if prog:
        p.prog = prog
    args = p.parse_args(argv)
    try:
        return run(args)
    except (SimplexDeformError, OSError) as error:
        print(f"simplex_deform: error: {error}", file=sys.stderr)
        return 1


def blender_command(argv):
    """`blender -c simplex_deform ...` (registered with bpy.utils.register_cli_command)."""
    try:
        return main(list(argv), prog="blender -c simplex_deform")
    except SystemExit as done:  # argparse --help or a usage error
        return int(done.code or 0)
