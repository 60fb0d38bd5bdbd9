"""Command line: `python -m simplex_deform COMMAND ...` (see README.md)."""

import argparse
import sys


def _parser():
    parser = argparse.ArgumentParser(prog="python -m simplex_deform",
                                     description="Simplex Deform, headless.")
    commands = parser.add_subparsers(dest="command", required=True)
    bench = commands.add_parser("bench", help="benchmarks (speed, memory, quality)")
    bench.add_argument("--core", action="store_true",
                       help="the solver alone on procedural tubes and grids (no bpy)")
    bench.add_argument("--sizes", default=None,
                       help="comma-separated vertex counts (default 1k,10k,50k,100k,200k)")
    bench.add_argument("--json", default=None, help="also write the rows to this JSON file")
    bench.add_argument("--core-case", default=None, help=argparse.SUPPRESS)
    return parser


def main(argv=None):
    args = _parser().parse_args(argv)
    if args.command == "bench":
        from .bench import core_bench

        if args.core_case:
            core_bench.case_main(args.core_case)
            return 0
        if args.core:
            sizes = (tuple(int(float(s)) for s in args.sizes.split(","))
                     if args.sizes else core_bench.SIZES)
            core_bench.main(sizes=sizes, json_path=args.json)
            return 0
        print("bench: choose what to measure, e.g. --core", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
