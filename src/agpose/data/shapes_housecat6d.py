"""Procedural shapes of HouseCat6D's ten categories, and their triangle meshes, for the synthetic HouseCat6D set.

Built from the primitives of :mod:`agpose.data.shapes` (surfaces of revolution about y, oriented boxes) in the
same way as the NOCS shapes: a build frame with y up, normalised into a frame centred on the tight box with a
unit box diagonal (``Shape.to_nocs``). Bottle, can and glass are surfaces of revolution about y (the released
code's y-symmetric training ids 1, 2, 7); every other category has a part that breaks that symmetry. Categories
(0-based, :data:`agpose.geometry.HOUSECAT6D_CATEGORIES`): box (a carton, optionally with a lid), bottle and can
(the NOCS builders), cup (the NOCS mug: a hollow cylinder with a handle), remote (a slab with buttons), teapot
(a round body with lid knob, spout and handle), cutlery (a spoon, fork or knife lying flat), glass (a tumbler or a
stemmed glass, hollow), shoe (sole, heel and upper), tube (a lying cylinder with a crimped end and a cap).

:func:`shape_mesh` triangulates a shape (revolutions as lathes of their profile, boxes as 12 triangles), in its
normalised frame; the generator scales it to metres and writes it as the instance's ``.obj`` model.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agpose.data.shapes import Box, Revolution, Shape, make_bottle, make_can, make_mug, random_color, random_grey, rot_x

__all__ = ["BUILDERS", "build_housecat6d_shape", "shape_mesh", "rot_z"]


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _recat(shape: Shape, category: int) -> Shape:
    shape.category = category
    return shape


def make_box(rng: np.random.Generator) -> Shape:
    w, h, d = rng.uniform(0.06, 0.2), rng.uniform(0.03, 0.14), rng.uniform(0.04, 0.15)
    prims: list = [Box([w / 2, h / 2, d / 2], 0, trans=[0, h / 2, 0])]
    if rng.random() < 0.5:  # a lid, a little wider than the carton
        lid = np.array([w, h * rng.uniform(0.12, 0.3), d]) * rng.uniform(1.02, 1.08)
        prims.append(Box(lid / 2, 1, trans=[0, h + lid[1] / 2 - 1e-3, 0]))
    if rng.random() < 0.5:  # a label band on the front (+z)
        prims.append(Box([w * 0.35, h * 0.25, 0.001], 2, trans=[rng.uniform(-0.2, 0.2) * w, h * 0.5, d / 2 + 5e-4]))
    colors = np.stack([random_color(rng, s=(0.2, 0.8)), random_color(rng), random_color(rng)])
    return Shape(0, prims, colors)


def make_remote(rng: np.random.Generator) -> Shape:
    w, h, length = rng.uniform(0.04, 0.06), rng.uniform(0.015, 0.028), rng.uniform(0.14, 0.22)
    prims: list = [Box([w / 2, h / 2, length / 2], 0, trans=[0, h / 2, 0])]
    rows = int(rng.integers(3, 7))
    for k in range(rows):  # button rows towards the front (+z), a big button at the top
        z = length * (0.35 - 0.55 * k / max(rows - 1, 1))
        bw = w * (0.5 if k == 0 else rng.uniform(0.15, 0.25))
        for x in [0.0] if k == 0 else [-w * 0.25, w * 0.25]:
            prims.append(Box([bw / 2, 0.002, bw / 2], 1 if k else 2, trans=[x, h + 0.0015, z]))
    return Shape(4, prims, np.stack([random_grey(rng, 0.05, 0.4), random_grey(rng, 0.4, 0.9), random_color(rng)]))


def make_teapot(rng: np.random.Generator) -> Shape:
    R = rng.uniform(0.055, 0.08)
    H = R * rng.uniform(1.1, 1.6)
    rb, rt = R * rng.uniform(0.55, 0.75), R * rng.uniform(0.45, 0.6)
    u = np.linspace(0, 1, 9)
    body = [
        (rb + (R - rb) * np.sin(np.pi * ui) ** 0.7 if ui < 0.5 else rt + (R - rt) * np.sin(np.pi * ui) ** 0.7, ui * H)
        for ui in u
    ]
    knob_r, knob_h = rt * rng.uniform(0.25, 0.4), H * rng.uniform(0.08, 0.14)
    prof = [(0, 0)] + body + [(knob_r, H), (knob_r, H + knob_h), (0, H + knob_h)]
    parts = [0] * len(body) + [0, 1, 1]
    prims: list = [Revolution(np.array(prof, float), np.array(parts))]
    # spout: a frustum from inside the body, tilted up towards +x
    a = np.deg2rad(rng.uniform(35, 60))
    length, r0 = R * rng.uniform(0.9, 1.3), R * rng.uniform(0.18, 0.25)
    spout = [(0, 0), (r0, 0), (r0 * rng.uniform(0.35, 0.6), length), (0, length)]
    prims.append(
        Revolution(np.array(spout, float), np.array([2, 2, 2]), rot=rot_z(-a), trans=np.array([R * 0.6, H * 0.35, 0]))
    )
    # handle on -x: a ring with an octagonal cross-section, kept outside the body's radius
    ro, rc = H * rng.uniform(0.3, 0.4), rng.uniform(0.006, 0.009)
    ang = np.linspace(0, 2 * np.pi, 9)
    ring = np.stack([ro - rc + rc * np.cos(ang), rc * np.sin(ang)], 1)
    handle = Revolution(
        ring, np.full(8, 2), rot=rot_x(np.pi / 2), trans=np.array([-R * 0.95, H * 0.5, 0.0]), clip_radius=R * 0.98
    )
    prims.append(handle)
    c = random_color(rng)
    return Shape(5, prims, np.stack([c, 0.7 * c + 0.2, 0.85 * c]))


def make_cutlery(rng: np.random.Generator) -> Shape:
    """A spoon, fork or knife lying flat, its handle along -z, the head along +z."""
    t = rng.uniform(0.002, 0.004)
    lh, wh = rng.uniform(0.09, 0.12), rng.uniform(0.01, 0.016)
    prims: list = [Box([wh / 2, t / 2, lh / 2], 0, trans=[0, t / 2, -lh / 2])]
    kind = int(rng.integers(3))
    if kind == 0:  # spoon: a flat disc
        rh = rng.uniform(0.018, 0.025)
        disc = [(0, 0), (rh, 0), (rh, t * 1.5), (0, t * 1.5)]
        prims.append(Revolution(np.array(disc, float), np.array([1, 1, 1]), trans=np.array([0, 0, rh * 0.9])))
    elif kind == 1:  # fork: a neck and four tines
        wf, ln = rng.uniform(0.02, 0.026), rng.uniform(0.015, 0.02)
        prims.append(Box([wf / 2, t / 2, ln / 2], 1, trans=[0, t / 2, ln / 2]))
        lt = rng.uniform(0.03, 0.04)
        for x in np.linspace(-wf / 2 + 0.002, wf / 2 - 0.002, 4):
            prims.append(Box([0.0015, t / 2, lt / 2], 1, trans=[x, t / 2, ln + lt / 2]))
    else:  # knife: a long thin blade
        lb, wb = rng.uniform(0.08, 0.11), rng.uniform(0.014, 0.022)
        prims.append(Box([wb / 2, t * 0.35, lb / 2], 1, trans=[wb * 0.15, t * 0.35, lb / 2]))
    metal = random_grey(rng, 0.6, 0.9)
    return Shape(6, prims, np.stack([metal if rng.random() < 0.6 else random_color(rng), metal]))


def make_glass(rng: np.random.Generator) -> Shape:
    H = rng.uniform(0.08, 0.17)
    rt = rng.uniform(0.03, 0.045)
    th = rng.uniform(0.0015, 0.003)
    if rng.random() < 0.5:  # tumbler: a frustum with a thick bottom
        rb, bt = rt * rng.uniform(0.7, 0.95), H * rng.uniform(0.06, 0.12)
        prof = [(0, 0), (rb, 0), (rt, H), (rt - th, H), (rb - th, bt), (0, bt)]
        parts = [0, 0, 1, 1, 1]
    else:  # stemmed: foot, stem, bowl
        rf, rs = rt * rng.uniform(0.8, 1.0), rng.uniform(0.003, 0.005)
        hs, ft = H * rng.uniform(0.35, 0.5), 0.003
        u = np.linspace(0, 1, 7)[1:]
        bowl = [(rs + (rt - rs) * np.sin(0.5 * np.pi * ui) ** 0.6, hs + ui * (H - hs)) for ui in u]
        inner = [(max(r - th, 0.0), y) for r, y in bowl[::-1]][:-1] + [(0, hs + 0.01)]
        prof = [(0, 0), (rf, 0), (rf, ft), (rs, ft), (rs, hs)] + bowl + inner
        parts = [0, 0, 0, 0] + [0] * len(bowl) + [1] * len(inner)
    tint = np.array([0.75, 0.85, 0.9]) * rng.uniform(0.8, 1.0)
    return Shape(7, [Revolution(np.array(prof, float), np.array(parts))], np.stack([tint, 0.8 * tint]))


def make_shoe(rng: np.random.Generator) -> Shape:
    """A sole along z (toe at +z), a heel block and an upper over the back two thirds."""
    length, w = rng.uniform(0.24, 0.3), rng.uniform(0.08, 0.11)
    hs, hu = rng.uniform(0.015, 0.03), rng.uniform(0.05, 0.09)
    prims: list = [Box([w / 2, hs / 2, length / 2], 0, trans=[0, hs / 2, 0])]
    heel = rng.uniform(0.0, 0.025)
    if heel > 0.005:
        prims.append(Box([w * 0.45, heel / 2, length * 0.12], 0, trans=[0, hs + heel / 2 - 1e-3, -length * 0.36]))
    lu = length * rng.uniform(0.55, 0.7)
    prims.append(Box([w * 0.47, hu / 2, lu / 2], 1, trans=[0, hs + heel + hu / 2 - 2e-3, -length / 2 + lu / 2]))
    toe = length - lu
    prims.append(Box([w * 0.45, hu * 0.22, toe / 2], 2, trans=[0, hs + hu * 0.22 - 1e-3, length / 2 - toe / 2]))
    c = random_color(rng)
    return Shape(8, prims, np.stack([random_grey(rng, 0.1, 0.9), c, 0.8 * c]))


def make_tube(rng: np.random.Generator) -> Shape:
    """A tube lying along z: a cylinder with a cap at -z and a flat crimp at +z."""
    r, length = rng.uniform(0.012, 0.022), rng.uniform(0.1, 0.18)
    body = [(0, 0), (r, 0), (r, length * 0.8), (r * 0.5, length * 0.95), (0, length * 0.95)]
    prims: list = [
        Revolution(np.array(body, float), np.array([0, 0, 0, 0]), rot=rot_x(np.pi / 2), trans=np.array([0, r, 0]))
    ]
    rc, lc = r * rng.uniform(0.45, 0.7), rng.uniform(0.01, 0.02)
    cap = [(0, 0), (rc, 0), (rc, lc), (0, lc)]
    prims.append(
        Revolution(np.array(cap, float), np.array([1, 1, 1]), rot=rot_x(-np.pi / 2), trans=np.array([0, r, 0.0]))
    )
    prims.append(Box([r * 1.3, 0.0015, length * 0.04], 0, trans=[0, r, length * 0.97]))
    return Shape(9, prims, np.stack([random_color(rng, s=(0.0, 0.6), v=(0.6, 0.95)), random_color(rng)]))


#: One builder per HouseCat6D category, in its 0-based order.
BUILDERS: tuple[Callable[[np.random.Generator], Shape], ...] = (
    make_box,
    lambda rng: _recat(make_bottle(rng), 1),
    lambda rng: _recat(make_can(rng), 2),
    lambda rng: _recat(make_mug(rng), 3),
    make_remote,
    make_teapot,
    make_cutlery,
    make_glass,
    make_shoe,
    make_tube,
)


def build_housecat6d_shape(category: int, rng: np.random.Generator) -> Shape:
    """A random instance of HouseCat6D ``category`` (0-based, :data:`agpose.geometry.HOUSECAT6D_CATEGORIES`)."""
    return BUILDERS[category](rng)


def _lathe(prim: Revolution, segments: int) -> tuple[np.ndarray, np.ndarray]:
    prof = prim.profile
    th = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    r, y = prof[:, 0][:, None], prof[:, 1][:, None]
    v = np.stack([r * np.cos(th), np.broadcast_to(y, r.shape[:1] + th.shape), r * np.sin(th)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(prof) - 1), np.arange(segments), indexing="ij")
    a, b = i * segments + j, i * segments + (j + 1) % segments
    c, d = a + segments, b + segments
    # the profiles run counter-clockwise in the (r, y) half plane, so (a, d, b) and (a, c, d) face outwards
    f = np.concatenate([np.stack([a, d, b], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v @ prim.rot.T + prim.trans, f


def _box_mesh(prim: Box) -> tuple[np.ndarray, np.ndarray]:
    s = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T  # index = 4x + 2y + z
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])
    return (s * prim.half) @ prim.rot.T + prim.trans, f


def shape_mesh(shape: Shape, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh of ``shape`` in its normalised frame: vertices ``(V, 3)``, triangles ``(F, 3)`` (0-based,
    counter-clockwise seen from outside the primitive: the right-hand normals point outwards).

    Revolutions are lathed with ``segments`` steps (a multiple of 4, so their extremes along x and z are
    vertices and the mesh has the shape's box); the part of a clipped revolution (a handle) inside its clip
    radius is left out; zero-area triangles (at the axis) are dropped."""
    verts, faces, base = [], [], 0
    for prim in shape.prims:
        v, f = _lathe(prim, segments) if isinstance(prim, Revolution) else _box_mesh(prim)
        t = v[f]
        keep = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) > 1e-12
        if isinstance(prim, Revolution) and prim.clip_radius is not None:
            cen = t.mean(1)
            keep &= np.hypot(cen[:, 0], cen[:, 2]) >= prim.clip_radius
        verts.append(v)
        faces.append(f[keep] + base)
        base += len(v)
    return shape.to_nocs(np.concatenate(verts)), np.concatenate(faces)
