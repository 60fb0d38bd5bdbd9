"""The command line, one implementation behind `python -m simplex_deform` and the extension
command `blender -c simplex_deform` (bpy.utils.register_cli_command). Every failure is one line
on stderr and a non-zero exit code."""

import argparse
import os
import pathlib
import sys

from .core.errors import SimplexDeformError

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parent.parent


class CommandError(SimplexDeformError):
    """A bad command-line input (missing file, unknown object, unsupported format)."""


def default_data_dir():
    for candidate in (PACKAGE_ROOT / "tests" / "data", PACKAGE_ROOT.parent / "shared" / "data"):
        if (candidate / "CesiumMan.glb").exists():
            return str(candidate)
    return str(PACKAGE_ROOT / "tests" / "data")


def parser():
    p = argparse.ArgumentParser(prog="python -m simplex_deform",
                                description="Simplex Deform, headless.")
    commands = p.add_subparsers(dest="command", required=True)
    bench = commands.add_parser("bench", help="benchmarks (speed, memory, quality)")
    what = bench.add_mutually_exclusive_group(required=True)
    what.add_argument("--core", action="store_true",
                      help="the solver alone on procedural tubes and grids (no bpy)")
    what.add_argument("--segmentation", action="store_true",
                      help="ownership against the rigs' skin weights, with pictures")
    what.add_argument("--blender", action="store_true",
                      help="frame time against Blender's Armature modifier, and bind time")
    what.add_argument("--quality", action="store_true",
                      help="deformation quality against the Armature modifier, with pictures")
    what.add_argument("--core-case", default=None, help=argparse.SUPPRESS)
    bench.add_argument("--sizes", default=None,
                       help="comma-separated vertex counts (default 1k,10k,50k,100k,200k)")
    bench.add_argument("--data", default=None, help="folder of the glTF rigs")
    bench.add_argument("--out", default="out", help="folder for pictures (default: out)")
    bench.add_argument("--json", default=None, help="also write the rows to this JSON file")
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


def run(args):
    if args.command == "bench":
        if args.core_case:
            from .bench import core_bench

            core_bench.case_main(args.core_case)
        elif args.core:
            from .bench import core_bench

            sizes = (tuple(int(float(s)) for s in args.sizes.split(","))
                     if args.sizes else core_bench.SIZES)
            core_bench.main(sizes=sizes, json_path=args.json)
        elif args.segmentation:
            ensure_registered()
            from .bench import segmentation_bench

            data = args.data or default_data_dir()
            if not os.path.isdir(data):
                raise CommandError(f"no rig folder at {data}")
            segmentation_bench.main(data, out_dir=args.out)
        elif args.quality:
            ensure_registered()
            from .bench import quality_bench

            quality_bench.main(args.data or default_data_dir(), out_dir=args.out,
                               json_path=args.json)
        elif args.blender:
            ensure_registered()
            from .bench import blender_bench

            rig = os.path.join(args.data or default_data_dir(), "CesiumMan.glb")
            if not os.path.exists(rig):
                raise CommandError(f"no CesiumMan.glb at {rig}")
            blender_bench.main(rig)
    elif args.command == "package":
        from . import packaging

        packaging.build(args.out, platforms=tuple(args.platform or packaging.PLATFORMS))
    return 0


def main(argv=None):
    args = parser().parse_args(argv)
    try:
        return run(args)
    except (SimplexDeformError, OSError) as error:
        print(f"simplex_deform: error: {error}", file=sys.stderr)
        return 1
