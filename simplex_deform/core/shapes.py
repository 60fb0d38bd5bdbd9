"""Procedural meshes and skeletons for tests and benchmarks: a capped tube, a flat grid, and
rigged creatures of one closed skin with smooth weights (the quadruped, the finger and hand,
the held-out studies' creatures; README, Quality)."""

from dataclasses import dataclass

import numpy as np

from .skeleton import Skeleton, segment_distance


def tube(rings=20, sides=16, radius=0.25, length=2.0, caps=True):
    """A closed tube along +Z from z=0 to z=length. Returns (vertices, triangles)."""
    angle = 2 * np.pi * np.arange(sides) / sides
    z = np.linspace(0.0, length, rings)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(sides)], axis=1)
    vertices = (ring[None, :, :] + np.stack([0 * z, 0 * z, z], axis=1)[:, None, :]).reshape(-1, 3)
    r = np.arange(rings - 1)[:, None]
    s = np.arange(sides)[None, :]
    a = r * sides + s
    b = r * sides + (s + 1) % sides
    c = a + sides
    d = b + sides
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                           np.stack([a, d, c], -1).reshape(-1, 3)])
    if caps:
        n = len(vertices)
        vertices = np.concatenate([vertices, [[0.0, 0.0, 0.0], [0.0, 0.0, length]]])
        s = np.arange(sides)
        bottom = np.stack([np.full(sides, n), (s + 1) % sides, s], axis=1)
        top_ring = (rings - 1) * sides
        top = np.stack([np.full(sides, n + 1), top_ring + s, top_ring + (s + 1) % sides], axis=1)
        tris = np.concatenate([tris, bottom, top])
    return vertices, tris.astype(np.int64)


def tube_for_vertices(count, aspect=8.0, radius=0.25, length=2.0):
    """A capped tube with about `count` vertices and roughly square faces."""
    sides = max(8, int(round(np.sqrt(count * 2 * np.pi * radius / length))))
    rings = max(3, int(round(count / sides)))
    return tube(rings=rings, sides=sides, radius=radius, length=length)


def chain_skeleton(bones=2, length=2.0, axis=(0.0, 0.0, 1.0)):
    """`bones` connected bones of equal length along `axis` from the origin."""
    axis = np.asarray(axis, dtype=np.float64)
    joints = np.linspace(0.0, length, bones + 1)[:, None] * axis
    return Skeleton(joints[:-1], joints[1:], np.arange(bones) - 1)


def grid(nx=20, ny=10, width=2.0, height=1.0):
    """A flat grid in the XY plane (z = 0), x in [0, width]. Returns (vertices, triangles)."""
    x = np.linspace(0.0, width, nx)
    y = np.linspace(-height / 2, height / 2, ny)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    vertices = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    i = np.arange(nx - 1)[:, None]
    j = np.arange(ny - 1)[None, :]
    a = i * ny + j
    b = a + ny
    tris = np.concatenate([np.stack([a, b, b + 1], -1).reshape(-1, 3),
                           np.stack([a, b + 1, a + 1], -1).reshape(-1, 3)])
    return vertices, tris.astype(np.int64)


def grid_for_vertices(count, aspect=2.0):
    ny = max(2, int(round(np.sqrt(count / aspect))))
    nx = max(2, int(round(count / ny)))
    return grid(nx=nx, ny=ny, width=2.0, height=2.0 / aspect)


def nearest_bone_owner(vertices, triangles, skeleton):
    """Each triangle's owner: the bone whose segment is nearest its centroid (a simple baseline
    used by tests and benchmarks; the real segmentation is segmentation.py)."""
    c = vertices[triangles].mean(axis=1)
    dist = [segment_distance(c, h, t) for h, t in zip(skeleton.heads, skeleton.tails, strict=True)]
    return np.argmin(np.stack(dist, axis=1), axis=1)


def surface_nets(sdf, lo, hi, cell):
    """A closed triangle mesh of the zero level set of `sdf` (vectorised callable on (k, 3)
    points, negative inside) over the box [lo, hi] (naive surface nets: one vertex per cell the
    surface crosses, at the mean of its edge crossings; two triangles per crossed grid edge)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    shape = np.ceil((hi - lo) / cell).astype(int) + 1
    axes = [lo[k] + cell * np.arange(shape[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    f = sdf(grid.reshape(-1, 3)).reshape(shape)
    inside = f < 0
    cells = shape - 1
    corner_offsets = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if np.abs(corner_offsets[a] - corner_offsets[b]).sum() == 1]
    acc = np.zeros(tuple(cells) + (3,))
    cnt = np.zeros(tuple(cells))
    idx = np.indices(cells).reshape(3, -1).T
    for a, b in edges:
        ia, ib = idx + corner_offsets[a], idx + corner_offsets[b]
        fa, fb = f[tuple(ia.T)], f[tuple(ib.T)]
        cross = (fa < 0) != (fb < 0)
        s = fa[cross] / (fa[cross] - fb[cross])
        pa = lo + cell * ia[cross]
        pb = lo + cell * ib[cross]
        c = tuple(idx[cross].T)
        np.add.at(acc, c, pa + s[:, None] * (pb - pa))
        np.add.at(cnt, c, 1)
    active = cnt > 0
    vid = np.full(tuple(cells), -1, dtype=np.int64)
    vid[active] = np.arange(int(active.sum()))
    vertices = acc[active] / cnt[active][:, None]
    quads = []
    for axis in range(3):  # grid edges along `axis` whose ends differ in sign
        o1, o2 = [k for k in range(3) if k != axis]
        sl = [slice(0, shape[k]) for k in range(3)]
        sl[axis] = slice(0, shape[axis] - 1)
        a = inside[tuple(sl)]
        sl2 = list(sl)
        sl2[axis] = slice(1, shape[axis])
        b = inside[tuple(sl2)]
        e = np.argwhere(a != b)
        e = e[(e[:, o1] > 0) & (e[:, o2] > 0) & (e[:, o1] < cells[o1])
              & (e[:, o2] < cells[o2])]
        # (o1, o2, axis) is right-handed for x and z but not for y: y's ring turns the other way.
        flip = a[tuple(e.T)] != (axis == 1)
        ring = []
        for d1, d2 in ((-1, -1), (0, -1), (0, 0), (-1, 0)):
            c = e.copy()
            c[:, o1] += d1
            c[:, o2] += d2
            ring.append(vid[tuple(c.T)])
        q = np.stack(ring, axis=1)
        q[~flip] = q[~flip][:, ::-1]  # counter-clockwise seen from outside
        quads.append(q)
    q = np.concatenate(quads)
    tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return vertices, tris.astype(np.int64)


@dataclass
class Creature:
    """A procedural rigged mesh: rest mesh, skeleton, bone names, per-vertex skin weights
    (B columns, rows sum to 1) and named poses (bone -> (axis, degrees), local rotations about
    each bone's head composed down the chain)."""

    vertices: np.ndarray
    triangles: np.ndarray
    skeleton: Skeleton
    names: list
    weights: np.ndarray
    poses: dict


def _capsule_sdf(points, a, b, r):
    """Signed distance to a capsule from a to b, radius r, or (r_a, r_b) tapering along it."""
    if np.ndim(r) == 0:
        return segment_distance(points, a, b) - r
    axis = b - a
    s = np.clip((points - a) @ axis / (axis @ axis), 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * axis), axis=1) - (r[0] + s * (r[1] - r[0]))


def capsule_creature(bones, poses, cell, blend, pad):
    """A Creature of one closed skin: surface nets (`cell`) of a smooth union (`blend` radius)
    of capsules, bones [(name, parent name, head, tail, radius or (r_head, r_tail))], the box
    `pad` past the bones; weights by distance_weights."""
    names = [b[0] for b in bones]
    heads = np.array([b[2] for b in bones], dtype=float)
    tails = np.array([b[3] for b in bones], dtype=float)
    parents = np.array([names.index(b[1]) if b[1] else -1 for b in bones])
    radii = [b[4] for b in bones]

    def sdf(p):
        d = np.stack([_capsule_sdf(p, h, t, r) for h, t, r in zip(heads, tails, radii,
                                                                   strict=True)], axis=1)
        # Polynomial smooth minimum over all capsules (exponential form, stable).
        m = d.min(axis=1, keepdims=True)
        return (m[:, 0] - blend * np.log(np.exp(-(d - m) / blend).sum(axis=1)))

    lo = np.minimum(heads, tails).min(axis=0) - pad
    hi = np.maximum(heads, tails).max(axis=0) + pad
    vertices, triangles = surface_nets(sdf, lo, hi, cell)
    skeleton = Skeleton(heads, tails, parents)
    return Creature(vertices, triangles, skeleton, names, distance_weights(vertices, skeleton),
                    poses)


def distance_weights(vertices, skeleton):
    """Skin weights falling off with the distance to each bone (inverse sixth power, the four
    largest kept, rows summing to 1), as a skinning tool would give."""
    dist = np.stack([segment_distance(vertices, h, t) for h, t in zip(skeleton.heads,
                                                                      skeleton.tails,
                                                                      strict=True)], axis=1)
    w = np.maximum(dist, 1e-6) ** -6.0
    keep = np.argsort(-w, axis=1)[:, :4]
    mask = np.zeros_like(w, bool)
    np.put_along_axis(mask, keep, True, axis=1)
    w = np.where(mask, w, 0.0)
    return w / w.sum(axis=1, keepdims=True)


def quadruped(cell=0.05):
    """A thick-bodied quadruped (DESIGN.md §1.2's held-out case, rebuilt): long thigh and shin
    bones with a short ankle bone between the shin and a long foot; the chest joint has three
    children (neck and both front legs), the pelvis four (spine, hind legs, tail)
    (capsule_creature)."""
    bones = []  # (name, parent name, head, tail, radius)

    def add(name, parent, head, tail, radius):
        bones.append((name, parent, np.array(head, float), np.array(tail, float), radius))

    add("pelvis", None, (0.0, -0.5, 1.1), (0.0, -0.1, 1.12), 0.36)
    add("spine", "pelvis", (0.0, -0.1, 1.12), (0.0, 0.35, 1.15), 0.38)
    add("chest", "spine", (0.0, 0.35, 1.15), (0.0, 0.75, 1.2), 0.36)
    add("neck", "chest", (0.0, 0.75, 1.2), (0.0, 1.05, 1.6), 0.18)
    add("head", "neck", (0.0, 1.05, 1.6), (0.0, 1.5, 1.55), 0.2)
    add("tail", "pelvis", (0.0, -0.5, 1.1), (0.0, -1.1, 1.2), 0.08)
    for side, x in (("L", 0.22), ("R", -0.22)):
        for leg, y, parent in (("hind", -0.45, "pelvis"), ("fore", 0.7, "chest")):
            top = (x, y, 0.95)
            knee = (x, y + 0.05, 0.55)
            ankle = (x, y - 0.02, 0.2)
            heel = (x, y + 0.06, 0.1)
            toe = (x, y + 0.36, 0.06)
            add(f"{leg}_thigh.{side}", parent, top, knee, 0.13)
            add(f"{leg}_shin.{side}", f"{leg}_thigh.{side}", knee, ankle, 0.1)
            add(f"{leg}_ankle.{side}", f"{leg}_shin.{side}", ankle, heel, 0.09)
            add(f"{leg}_foot.{side}", f"{leg}_ankle.{side}", heel, toe, 0.07)
    x = (1.0, 0.0, 0.0)
    poses = {
        "ankles 90°": {f"{leg}_ankle.{s}": (x, 90.0) for leg in ("hind", "fore")
                        for s in "LR"},
        "knees 90°, ankles -90°": {**{f"{leg}_shin.{s}": (x, 90.0 if leg == "hind" else -90.0)
                                      for leg in ("hind", "fore") for s in "LR"},
                                   **{f"{leg}_ankle.{s}": (x, -90.0 if leg == "hind" else 90.0)
                                      for leg in ("hind", "fore") for s in "LR"}},
        "branches 60–120°": {"neck": (x, -60.0), "fore_thigh.L": (x, 120.0),
                             "fore_thigh.R": (x, -60.0), "hind_thigh.L": (x, -90.0),
                             "hind_thigh.R": (x, 60.0), "tail": (x, 90.0),
                             "spine": (x, 60.0)},
        "stride": {"fore_thigh.L": (x, 60.0), "fore_shin.L": (x, -90.0),
                   "fore_ankle.L": (x, 120.0), "hind_thigh.R": (x, -60.0),
                   "hind_shin.R": (x, 90.0), "hind_ankle.R": (x, -120.0),
                   "neck": (x, 45.0), "head": (x, -60.0), "chest": (x, -30.0)},
    }
    return capsule_creature(bones, poses, cell, blend=0.06, pad=0.5)


def finger(cell=0.02):
    """A finger on a palm stub: metacarpal 0.8 long, phalanges 0.55 / 0.32 / 0.25 (2 to 3.6
    of their radii, 0.15 tapering to 0.11): short bones whose two joints' bands overlap, curled
    90° at every joint into a fist (capsule_creature)."""
    bones = [("palm", None, (0, 0, 0), (0, 0.8, 0), (0.15, 0.15)),
             ("proximal", "palm", (0, 0.8, 0), (0, 1.35, 0), (0.15, 0.135)),
             ("middle", "proximal", (0, 1.35, 0), (0, 1.67, 0), (0.135, 0.125)),
             ("distal", "middle", (0, 1.67, 0), (0, 1.92, 0), (0.125, 0.11))]
    x, z = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    curl = ("proximal", "middle", "distal")
    poses = {
        "45° each": {b: (x, -45.0) for b in curl},
        "fist 90° each": {b: (x, -90.0) for b in curl},
        "hook 0/90/90": {"middle": (x, -90.0), "distal": (x, -90.0)},
        "90/60/30 + spread 20°": {"proximal": [(z, 20.0), (x, -90.0)], "middle": (x, -60.0),
                                  "distal": (x, -30.0)},
    }
    return capsule_creature(bones, poses, cell, blend=0.03, pad=0.15 + 4 * cell)


# Rigs of a held-out study (README, Quality: the defaults were not chosen on them), now bench
# rows: a snake of short bones, a limb thicker than its bones are long, an arm with a twisting
# forearm, a body with a 7-child joint, a tube bent at both ends of a short middle bone.
_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def snake(cell=0.009):
    """Ten bones 0.15 long, tapering radius 0.09 to 0.035, curled, S-curved and coiled."""
    n, length = 10, 0.15
    r = np.linspace(0.09, 0.035, n + 1)
    bones = [(f"s{i}", f"s{i - 1}" if i else None, (0, i * length, 0),
              (0, (i + 1) * length, 0), (float(r[i]), float(r[i + 1]))) for i in range(n)]
    poses = {
        "curl 25° ×9": {f"s{i}": (_X, 25.0) for i in range(1, n)},
        "tip curl 40° ×5": {f"s{i}": (_X, 40.0) for i in range(5, n)},
        "S-curve ±30° ×9": {f"s{i}": (_Z, 30.0 if i < 5 else -30.0) for i in range(1, n)},
        "coil 30° ×9 + twist 20°": {f"s{i}": [(_X, 30.0), (_Y, 20.0)] for i in range(1, n)},
    }
    return capsule_creature(bones, poses, cell, blend=0.02, pad=0.09 + 4 * cell)


def thick_limb(cell=0.025):
    """Three bones 0.3 long, radius 0.32: thicker than its bones are long."""
    length, radius = 0.3, 0.32
    bones = [("base", None, (0, 0, 0), (0, 0, length), radius),
             ("mid", "base", (0, 0, length), (0, 0, 2 * length), radius),
             ("tip", "mid", (0, 0, 2 * length), (0, 0, 3 * length), 0.92 * radius)]
    poses = {
        "mid 60°": {"mid": (_X, 60.0)},
        "mid 100°": {"mid": (_X, 100.0)},
        "mid 60° + tip 60°": {"mid": (_X, 60.0), "tip": (_X, 60.0)},
        "mid 100° + tip -60° (side)": {"mid": (_X, 100.0), "tip": (_Y, -60.0)},
    }
    return capsule_creature(bones, poses, cell, blend=0.04, pad=radius + 4 * cell)


def arm(cell=0.0085):
    """A torso stub, clavicle, upper arm, forearm and hand along +x; the forearm twists."""
    bones = [("chest", None, (0, 0, 1.15), (0, 0, 1.5), 0.15),
             ("clavicle", "chest", (0.03, 0, 1.42), (0.17, 0, 1.44), 0.06),
             ("upper_arm", "clavicle", (0.17, 0, 1.44), (0.45, 0, 1.44), (0.055, 0.045)),
             ("forearm", "upper_arm", (0.45, 0, 1.44), (0.71, 0, 1.44), (0.043, 0.032)),
             ("hand", "forearm", (0.71, 0, 1.44), (0.80, 0, 1.44), (0.032, 0.028))]
    poses = {
        "forearm twist 90°": {"forearm": (_X, 90.0)},
        "elbow 90° + twist 90°": {"forearm": [(_Z, 90.0), (_X, 90.0)]},
        "raise 60°, elbow 120°, wrist 45°": {"upper_arm": (_Y, -60.0),
                                             "forearm": (_Z, 120.0), "hand": (_Y, 45.0)},
        "down 60°, elbow 90° + twist -90°, wrist 60°": {
            "upper_arm": (_Y, 60.0), "forearm": [(_Z, 90.0), (_X, -90.0)],
            "hand": (_Z, 60.0)},
    }
    return capsule_creature(bones, poses, cell, blend=0.025, pad=0.15 + 4 * cell)


def hexapod(cell=0.011):
    """An abdomen and a thorax with 7 children: a head and six legs of coxa, femur, tibia."""
    bones = [("abdomen", None, (0, -0.6, 0.52), (0, -0.15, 0.5), (0.12, 0.16)),
             ("thorax", "abdomen", (0, -0.15, 0.5), (0, 0.15, 0.5), 0.13),
             ("head", "thorax", (0, 0.15, 0.5), (0, 0.32, 0.5), 0.09)]
    gait, crouch, curl, swing = {}, {}, {}, {}
    for side, sx in (("L", 1.0), ("R", -1.0)):
        for k, y in enumerate((0.12, 0.0, -0.12)):
            name = f"{side}{k + 1}"
            a, b = (sx * 0.08, y, 0.5), (sx * 0.24, y * 1.6, 0.52)
            knee, foot = (sx * 0.44, y * 2.6, 0.72), (sx * 0.64, y * 3.3, 0.14)
            bones += [(f"coxa.{name}", "thorax", a, b, 0.045),
                      (f"femur.{name}", f"coxa.{name}", b, knee, 0.038),
                      (f"tibia.{name}", f"femur.{name}", knee, foot, (0.034, 0.026))]
            out = np.array([b[0] - a[0], b[1] - a[1], 0.0])
            lift = tuple(np.cross(out / np.linalg.norm(out), _Z).tolist())  # raises the leg
            up = name in ("L1", "R2", "L3")
            gait[f"femur.{name}"] = (lift, -40.0 if up else 20.0)
            gait[f"tibia.{name}"] = (lift, 70.0 if up else -30.0)
            gait[f"coxa.{name}"] = (_Z, 12.0 * sx if up else -12.0 * sx)
            crouch[f"femur.{name}"] = (lift, 45.0)
            crouch[f"tibia.{name}"] = (lift, -60.0)
            curl[f"coxa.{name}"] = (lift, -30.0)
            curl[f"femur.{name}"] = (lift, -60.0)
            curl[f"tibia.{name}"] = (lift, 90.0)
            swing[f"coxa.{name}"] = (_Z, (45.0, 0.0, -20.0)[k] * sx)
            swing[f"femur.{name}"] = (lift, -50.0)
            swing[f"tibia.{name}"] = (lift, 60.0)
    poses = {"tripod gait": gait, "crouch 45°/-60°": crouch, "legs curled 30/60/90°": curl,
             "coxae swung 45/0/-20°, knees 60°": swing}
    return capsule_creature(bones, poses, cell, blend=0.025, pad=0.16 + 4 * cell)


def u_tube(rings=71, sides=32):
    """A tube of radius 0.18 over bones 0.8 / 0.5 / 0.8, bent at one joint, into a U at both
    ends of the short middle bone, and bent and twisted at both."""
    v, t = tube(rings=rings, sides=sides, radius=0.18, length=2.1)
    skeleton = Skeleton(np.array([[0, 0, 0.0], [0, 0, 0.8], [0, 0, 1.3]]),
                        np.array([[0, 0, 0.8], [0, 0, 1.3], [0, 0, 2.1]]), np.array([-1, 0, 1]))
    poses = {"bend 90° (joint 1)": {"mid": (_X, 90.0)},
             "bend 90° + 90° (U)": {"mid": (_X, 90.0), "top": (_X, 90.0)},
             "bend 60° + side 60° + twist 90°": {"mid": (_X, 60.0),
                                                 "top": [(_Y, 60.0), (_Z, 90.0)]}}
    return Creature(v, t, skeleton, ["low", "mid", "top"], distance_weights(v, skeleton), poses)


def octopus(cell=0.021):
    """A mantle with eight tentacles of four bones 0.3 long tapering from radius 0.09 by 0.8
    per bone, curled, waved and one coiled 60° at each joint (its tip passes under the mantle
    near the opposite tentacle's root: 1.2% of the size from it under LBS)."""
    bones = [("mantle", None, (0, 0, 0.9), (0, 0, 1.6), (0.32, 0.22))]
    curl, wave, coil = {}, {}, {}
    for k in range(8):
        out = np.array([np.cos(2 * np.pi * k / 8), np.sin(2 * np.pi * k / 8), 0.0])
        across = tuple(np.cross(_Z, out).tolist())
        head, radius, parent = np.array([0, 0, 0.9]) + 0.18 * out, 0.09, "mantle"
        for s in range(4):
            tail = head + 0.3 * out + np.array([0, 0, -0.12 if s == 0 else -0.02])
            name = f"t{k}.{s}"
            bones.append((name, parent, tuple(head), tuple(tail), (radius, 0.8 * radius)))
            curl[name] = (across, 30.0)
            wave[name] = (across, 40.0 if (k + s) % 2 else -30.0)
            if k == 0:
                coil[name] = (across, 60.0)
            parent, head, radius = name, tail, 0.8 * radius
    poses = {"curl 30° ×4": curl, "wave ±35°": wave, "one coiled 60° ×4": coil}
    return capsule_creature(bones, poses, cell, blend=0.05, pad=0.3)


def biped(cell=0.03):
    """A stocky biped: thighs 0.45 long (3 radii) of radius 0.15 at the hip tapering to 0.10, on
    a pelvis 0.15 long, shins, feet, a spine, chest, neck and head, and arms; sitting,
    kicking, arms raised and bent."""
    bones = [("pelvis", None, (0, 0, 1.0), (0, 0, 1.15), 0.2),
             ("spine", "pelvis", (0, 0, 1.15), (0, 0, 1.45), 0.18),
             ("chest", "spine", (0, 0, 1.45), (0, 0, 1.7), 0.2),
             ("neck", "chest", (0, 0, 1.7), (0, 0, 1.85), 0.07),
             ("head", "neck", (0, 0, 1.85), (0, 0, 2.1), 0.12)]
    for s, x in (("L", 1.0), ("R", -1.0)):
        bones += [(f"thigh.{s}", "pelvis", (0.12 * x, 0, 1.0), (0.14 * x, 0, 0.55), (0.15, 0.1)),
                  (f"shin.{s}", f"thigh.{s}", (0.14 * x, 0, 0.55), (0.15 * x, 0, 0.12),
                   (0.09, 0.06)),
                  (f"foot.{s}", f"shin.{s}", (0.15 * x, 0, 0.12), (0.15 * x, -0.2, 0.04), 0.05),
                  (f"upper_arm.{s}", "chest", (0.25 * x, 0, 1.65), (0.5 * x, 0, 1.45), 0.065),
                  (f"forearm.{s}", f"upper_arm.{s}", (0.5 * x, 0, 1.45), (0.72 * x, 0, 1.25),
                   0.05),
                  (f"hand.{s}", f"forearm.{s}", (0.72 * x, 0, 1.25), (0.8 * x, 0, 1.17), 0.04)]
    poses = {
        "sit: hips 90°, knees 90°": {"thigh.L": (_X, -90.0), "thigh.R": (_X, -90.0),
                                     "shin.L": (_X, 90.0), "shin.R": (_X, 90.0)},
        "kick: hip 100°, knee 120°, spine 20°": {"thigh.L": (_X, -100.0),
                                                 "shin.L": (_X, 120.0), "spine": (_X, 20.0)},
        "arms: shoulders 70°, elbows 130°": {"upper_arm.L": (_Y, 70.0),
                                             "upper_arm.R": (_Y, -70.0),
                                             "forearm.L": (_X, -130.0),
                                             "forearm.R": (_X, -130.0)},
    }
    return capsule_creature(bones, poses, cell, blend=0.04, pad=0.25)


def long_necked_bird(cell=0.017):
    """A body with a neck of six bones 0.15 long, a head, a tail of five bones and two legs of
    thigh, shank and foot; the neck in an S and curled with the tail, and a crouch."""
    bones = [("body", None, (0, -0.2, 1.0), (0, 0.25, 1.05), (0.2, 0.17))]
    s_curve, curl, crouch = {}, {}, {}
    parent, head = "body", np.array([0, 0.25, 1.05])
    for k in range(6):
        tail = head + np.array([0, 0.05, 0.14])
        bones.append((f"neck{k}", parent, tuple(head), tuple(tail), 0.075 - 0.004 * k))
        s_curve[f"neck{k}"] = (_X, 30.0 if k < 3 else -30.0)
        curl[f"neck{k}"] = (_X, 20.0)
        parent, head = f"neck{k}", tail
    bones.append(("head", parent, tuple(head), tuple(head + [0, 0.18, 0.02]), 0.07))
    parent, head = "body", np.array([0, -0.2, 1.0])
    for k in range(5):
        tail = head + np.array([0, -0.12, 0.03])
        bones.append((f"tail{k}", parent, tuple(head), tuple(tail), 0.07 - 0.01 * k))
        curl[f"tail{k}"] = (_X, 25.0)
        parent, head = f"tail{k}", tail
    for s, x in (("L", 1.0), ("R", -1.0)):
        bones += [(f"thigh.{s}", "body", (0.1 * x, 0.0, 0.95), (0.12 * x, 0.1, 0.65), 0.07),
                  (f"shank.{s}", f"thigh.{s}", (0.12 * x, 0.1, 0.65), (0.12 * x, -0.05, 0.25),
                   0.035),
                  (f"foot.{s}", f"shank.{s}", (0.12 * x, -0.05, 0.25), (0.12 * x, 0.1, 0.05),
                   0.025)]
        crouch.update({f"thigh.{s}": (_X, 50.0), f"shank.{s}": (_X, -90.0),
                       f"foot.{s}": (_X, 70.0)})
    poses = {"neck S ±30° ×6": s_curve, "neck and tail curled": curl,
             "crouch: 50/-90/70°": crouch}
    return capsule_creature(bones, poses, cell, blend=0.04, pad=0.25)


# A third held-out study (README, Quality), built after Joint Follow was chosen: structures the
# bench had not had.
def spider(cell=0.012):
    """A round body with eight legs of three bones from that one bone (a joint with eight
    children), thin legs kinked up at the knee; walking (neighbouring legs swung toward each
    other) and tucked in."""
    bones = [("body", None, (0, -0.15, 0.3), (0, 0.15, 0.3), 0.14)]
    walk, tuck = {}, {}
    for k in range(8):
        side = 1.0 if k < 4 else -1.0
        angle = np.radians((-60.0, -20.0, 20.0, 60.0)[k % 4])
        out = np.array([side * np.cos(angle), np.sin(angle), 0.0])
        head = np.array([0, 0, 0.3]) + 0.1 * out
        knee = head + 0.25 * out + np.array([0, 0, 0.12])
        ankle = knee + 0.3 * out + np.array([0, 0, -0.3])
        foot = ankle + 0.12 * out + np.array([0, 0, -0.06])
        lift = tuple(np.cross(out, _Z).tolist())
        name = f"leg{k}"
        bones += [(f"{name}.a", "body", tuple(head), tuple(knee), 0.035),
                  (f"{name}.b", f"{name}.a", tuple(knee), tuple(ankle), (0.03, 0.022)),
                  (f"{name}.c", f"{name}.b", tuple(ankle), tuple(foot), (0.022, 0.015))]
        sign = 1.0 if k % 2 else -1.0
        walk[f"{name}.a"] = (_Z, 20.0 * sign)
        walk[f"{name}.b"] = (lift, 25.0 * sign)
        tuck[f"{name}.a"] = (lift, -30.0)
        tuck[f"{name}.b"] = (lift, 60.0)
        tuck[f"{name}.c"] = (lift, 40.0)
    return capsule_creature(bones, {"walk": walk, "legs tucked 30/60/40°": tuck}, cell,
                            blend=0.03, pad=0.2)


def dragon_tail(cell=0.012):
    """Hips and a tail of twelve bones 0.1 long tapering from radius 0.14 by 0.88 per bone,
    curled up 25° at every joint (300° in all) and swung into a sideways S."""
    bones = [("hips", None, (0, 0.2, 0.5), (0, 0, 0.5), 0.16)]
    curl, s_curve = {}, {}
    parent, head, radius = "hips", np.array([0, 0, 0.5]), 0.14
    for k in range(12):
        tail = head + np.array([0, -0.1, 0.0])
        name = f"tail{k}"
        bones.append((name, parent, tuple(head), tuple(tail), (radius, 0.88 * radius)))
        curl[name] = (_X, 25.0)
        s_curve[name] = (_Z, 30.0 if k < 6 else -30.0)
        parent, head, radius = name, tail, 0.88 * radius
    return capsule_creature(bones, {"curled up 25° ×12": curl, "S sideways ±30° ×12": s_curve},
                            cell, blend=0.03, pad=0.2)


def low_poly_arm(cell=0.045):
    """A game-resolution arm (392 vertices, 8 around the forearm): clavicle, upper arm,
    forearm and hand."""
    bones = [("clavicle", None, (0, 0, 1.5), (0.2, 0, 1.5), 0.09),
             ("upper", "clavicle", (0.2, 0, 1.5), (0.55, 0, 1.5), (0.09, 0.07)),
             ("fore", "upper", (0.55, 0, 1.5), (0.85, 0, 1.5), (0.065, 0.05)),
             ("hand", "fore", (0.85, 0, 1.5), (0.97, 0, 1.5), 0.05)]
    poses = {"elbow 120°": {"fore": (_Y, -120.0)},
             "shoulder 80°, elbow 90°, wrist 50°": {"upper": (_Y, 80.0), "fore": (_Z, 90.0),
                                                     "hand": (_Y, -50.0)}}
    return capsule_creature(bones, poses, cell, blend=0.03, pad=0.15)


def hunched_torso(cell=0.02, behind=0.1):
    """A torso whose spine runs near its back: the skin of capsules about the middle of a body
    0.17-0.2 in radius, the pelvis, spine and neck bones `behind` (0.1) back from it (bones
    off the limb's axis, as a human spine lies); bowing forward and bending sideways with a
    twist."""
    bones = [("pelvis", None, (0, 0, 1.0), (0, 0, 1.15), (0.2, 0.18)),
             ("spine1", "pelvis", (0, 0, 1.15), (0, 0, 1.35), (0.18, 0.17)),
             ("spine2", "spine1", (0, 0, 1.35), (0, 0, 1.55), (0.17, 0.19)),
             ("neck", "spine2", (0, 0, 1.55), (0, -0.05, 1.7), 0.06),
             ("head", "neck", (0, -0.05, 1.7), (0, -0.08, 1.9), 0.11)]
    poses = {"bow 30° ×2, neck 30°": {"spine1": (_X, 30.0), "spine2": (_X, 30.0),
                                      "neck": (_X, 30.0)},
             "side bend 25° ×2, twist 30°": {"spine1": (_Y, 25.0),
                                              "spine2": [(_Y, 25.0), (_Z, 30.0)]}}
    skin = capsule_creature(bones, poses, cell, blend=0.06, pad=0.3)
    back = np.array([0.0, behind, 0.0])
    sk = skin.skeleton
    moved = Skeleton(sk.heads + back, sk.tails + back, sk.parents)
    return Creature(skin.vertices, skin.triangles, moved, skin.names,
                    distance_weights(skin.vertices, moved), poses)


def gapped_shoulder(cell=0.015):
    """A chest, a clavicle and an arm whose bones are not connected: the upper arm's head sits
    0.06 from the clavicle's tail, as in many game rigs."""
    bones = [("chest", None, (0, 0, 1.2), (0, 0, 1.5), 0.16),
             ("clavicle", "chest", (0.05, 0, 1.45), (0.16, 0, 1.47), 0.06),
             ("upper", "clavicle", (0.22, 0, 1.45), (0.5, 0, 1.40), (0.06, 0.05)),
             ("fore", "upper", (0.5, 0, 1.40), (0.75, 0, 1.38), (0.045, 0.035))]
    poses = {"arm down 70°, elbow 100°": {"upper": (_Y, -70.0), "fore": (_Z, 100.0)},
             "arm up 80°, clavicle 20°": {"clavicle": (_Y, 20.0), "upper": (_Y, 60.0)}}
    return capsule_creature(bones, poses, cell, blend=0.03, pad=0.2)


def hand(cell=0.02):
    """A hand: a flat rounded-box palm (0.88 × 0.94 × 0.18) and five fingers of three bones,
    the thumb set at an angle, one closed skin (a smooth union, surface nets); the palm bone
    has five children. Poses: one finger curled 90° at every joint, the thumb alone, a fist
    (every finger curled), and the fingers spread."""
    half, corner, blend = np.array([0.44, 0.47, 0.09]), 0.05, 0.02
    bones = [("palm", None, np.array([0.0, -0.45, 0.0]), np.array([0.0, 0.45, 0.0]), 0.12)]
    fingers = {  # knuckle, direction, phalanx lengths, radius
        "index": ((-0.33, 0.45, 0.0), (0.0, 1.0, 0.0), (0.40, 0.25, 0.20), 0.065),
        "middle": ((-0.11, 0.47, 0.0), (0.0, 1.0, 0.0), (0.44, 0.28, 0.21), 0.067),
        "ring": ((0.11, 0.45, 0.0), (0.0, 1.0, 0.0), (0.40, 0.26, 0.20), 0.064),
        "pinky": ((0.33, 0.40, 0.0), (0.0, 1.0, 0.0), (0.32, 0.20, 0.17), 0.058),
        "thumb": ((-0.40, -0.15, 0.0), (-0.75, 0.66, 0.0), (0.32, 0.25, 0.20), 0.075),
    }
    curls = {}
    for name, (knuckle, direction, lengths, radius) in fingers.items():
        d = np.array(direction) / np.linalg.norm(direction)
        head, parent = np.array(knuckle), "palm"
        axis = np.cross(d, _Z) / np.linalg.norm(np.cross(d, _Z))
        for k, length in enumerate(lengths):
            bone = f"{name}.{k + 1}"
            bones.append((bone, parent, head, head + length * d,
                          (radius * (1 - 0.08 * k), radius * (1 - 0.08 * (k + 1)))))
            curls.setdefault(name, {})[bone] = (tuple(axis), -90.0)
            head, parent = head + length * d, bone

    def sdf(p):
        q = np.abs(p) - (half - corner)
        box = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0) \
            - corner
        d = np.stack([box] + [_capsule_sdf(p, h, t, np.array(r)) for _, _, h, t, r in bones[1:]],
                     axis=1)
        m = d.min(axis=1, keepdims=True)
        return m[:, 0] - blend * np.log(np.exp(-(d - m) / blend).sum(axis=1))

    ends = np.array([b[2] for b in bones] + [b[3] for b in bones])
    vertices, triangles = surface_nets(sdf, np.minimum(ends.min(axis=0), -half) - 0.15,
                                       np.maximum(ends.max(axis=0), half) + 0.15, cell)
    names = [b[0] for b in bones]
    skeleton = Skeleton(np.array([b[2] for b in bones]), np.array([b[3] for b in bones]),
                        np.array([names.index(b[1]) if b[1] else -1 for b in bones]))
    poses = {"index curled 90° ×3": curls["index"], "thumb curled 90° ×3": curls["thumb"],
             "fist 90° ×3": {b: c for f in curls.values() for b, c in f.items()},
             "spread 20–30°": {"index.1": (_Z, 25.0), "ring.1": (_Z, -20.0),
                               "pinky.1": (_Z, -30.0), "thumb.1": (_Z, 25.0)}}
    return Creature(vertices, triangles, skeleton, names, distance_weights(vertices, skeleton),
                    poses)


def pose_transforms(skeleton, names, pose):
    """(B, 3, 4) rest-to-pose transforms: each named bone turns by (axis, degrees), or a list
    of them (R = R_1 R_2 ...), about its rest head, in its parent's posed frame; children
    follow."""
    from .rotations import axis_angle_matrix

    count = skeleton.count
    out = np.zeros((count, 3, 4))
    order = np.argsort(_depths(skeleton.parents), kind="stable")
    for b in order:  # per bone, not per vertex
        turns = pose.get(names[b], [])
        r = np.eye(3)
        for axis, deg in [turns] if isinstance(turns, tuple) else turns:
            r = r @ axis_angle_matrix(np.asarray(axis, float), np.radians(deg))
        h = skeleton.heads[b]
        local = np.concatenate([r, (h - r @ h)[:, None]], axis=1)
        p = skeleton.parents[b]
        if p < 0:
            out[b] = local
        else:
            out[b, :, :3] = out[p, :, :3] @ local[:, :3]
            out[b, :, 3] = out[p, :, :3] @ local[:, 3] + out[p, :, 3]
    return out


def _depths(parents):
    from .skeleton import bone_depths

    return bone_depths(parents)


def linear_blend(vertices, weights, transforms):
    """Linear blend skinning (the Armature modifier's default) of rest vertices."""
    m = np.einsum("vb,bij->vij", weights, transforms)
    return np.einsum("vij,vj->vi", m[:, :, :3], vertices) + m[:, :, 3]
