"""`bench --core`: bind stages, per-frame time per path, peak memory and fill on procedural
tube and grid meshes (DESIGN.md §1.3). Each case runs in its own process so that its peak
resident memory is its own."""

import json
import resource
import subprocess
import sys
import time

import numpy as np

from ..core import shapes
from ..core.deformer import bind
from ..core.factor import SparseFactor
from ..core.skeleton import Skeleton

SIZES = (1_000, 10_000, 50_000, 100_000, 200_000)
MESHES = ("tube", "grid")
SETTINGS = {"plain": {}, "twist+blend": {"twist": True, "joint_blend": 0.3}}
BONES = 4
FRAMES = 15
PHI_BENCH_BYTES = 768 * 2**20  # build Φ for the table even where auto did not, up to this


def _case_mesh(kind, count):
    if kind == "tube":
        v, t = shapes.tube_for_vertices(count)
        sk = shapes.chain_skeleton(BONES)
    else:
        v, t = shapes.grid_for_vertices(count)
        joints = np.linspace(0.0, 2.0, BONES + 1)[:, None] * [1.0, 0.0, 0.0]
        sk = Skeleton(joints[:-1], joints[1:], np.arange(BONES) - 1)
    return v, t, sk, shapes.nearest_bone_owner(v, t, sk)


def _poses(skeleton, rng, count, planar):
    poses = np.tile(np.eye(3, 4), (count, skeleton.count, 1, 1))
    for p in poses:
        for b in range(skeleton.count):
            axis = np.array([0, 0, 1.0]) if planar else rng.normal(size=3)
            angle = rng.uniform(-0.6, 0.6)
            k = axis / np.linalg.norm(axis)
            kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            p[b, :, :3] = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
            p[b, :, 3] = skeleton.heads[b] - p[b, :, :3] @ skeleton.heads[b]
    return poses


def _median_frame_ms(deformer, poses, path):
    times = []
    for pose in poses:
        t0 = time.perf_counter()
        deformer.deform(pose, path=path)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def run_case(kind, count, setting):
    """Measure one case in this process; returns a dict."""
    baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    v, t, sk, owner = _case_mesh(kind, count)
    d = bind(v, t, owner, sk, path="auto", **SETTINGS[setting])
    r = d.report
    poses = _poses(sk, np.random.default_rng(1), FRAMES, planar=kind == "grid")
    frame = {"solve": _median_frame_ms(d, poses, "solve")}
    if d.phi is None and d.phi_bytes() <= PHI_BENCH_BYTES:
        t0 = time.perf_counter()
        d.build_phi()
        r.timings.phi = time.perf_counter() - t0
    if d.phi is not None:
        frame["phi"] = _median_frame_ms(d, poses, "phi")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "mesh": kind, "setting": setting, "vertices": len(v), "faces": len(t),
        "bones": sk.count, "drivers": r.drivers, "assembly": r.timings.assembly,
        "elimination": r.timings.elimination, "factorisation": r.timings.factorisation,
        "phi": r.timings.phi, "bind": r.timings.total, "frame_solve_ms": frame["solve"],
        "frame_phi_ms": frame.get("phi"), "auto_path": r.path, "backend": r.backend,
        "fill": _superlu_fill(d) if r.fill is None else r.fill,
        "peak_mb": peak_mb,
        "baseline_mb": baseline,
    }


def _superlu_fill(deformer):
    """Fill of SuperLU's factor (cholespy does not report its own)."""
    return SparseFactor(deformer.free_matrix, "superlu").factor_nnz / deformer.report.system_nnz


def _in_child(kind, count, setting):
    out = subprocess.run(
        [sys.executable, "-m", "simplex_deform", "bench", "--core-case",
         f"{kind}:{count}:{setting}"],
        capture_output=True, text=True, check=False,
    )
    if out.returncode != 0:
        raise RuntimeError(f"benchmark case {kind}:{count}:{setting} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _fmt(x, digits=3):
    return "—" if x is None else f"{x:.{digits}f}"


def main(sizes=SIZES, settings=tuple(SETTINGS), json_path=None, say=print):
    rows = []
    say("| mesh | setting | vertices | drivers | assembly s | elimination s | factor s | Φ s "
        "| bind s | frame solve ms | frame Φ ms | auto | backend | peak MB | fill (SuperLU) |")
    say("|" + "---|" * 15)
    for kind in MESHES:
        for setting in settings:
            for count in sizes:
                row = _in_child(kind, count, setting)
                rows.append(row)
                say(f"| {kind} | {setting} | {row['vertices']} | {row['drivers']} "
                    f"| {_fmt(row['assembly'])} | {_fmt(row['elimination'])} "
                    f"| {_fmt(row['factorisation'])} | {_fmt(row['phi'])} | {_fmt(row['bind'])} "
                    f"| {_fmt(row['frame_solve_ms'], 2)} | {_fmt(row['frame_phi_ms'], 2)} "
                    f"| {row['auto_path']} | {row['backend']} | {row['peak_mb']:.0f} "
                    f"| {row['fill']:.2f} |")
    if json_path:
        with open(json_path, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


def case_main(spec):
    kind, count, setting = spec.split(":")
    print(json.dumps(run_case(kind, int(count), setting)))
