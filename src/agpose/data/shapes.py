"""Procedural category shapes for the synthetic NOCS generator, with exact vectorised ray casting.

A :class:`Shape` is a union of a few analytic primitives, each in its own local frame:

* :class:`Revolution`: a surface of revolution about the local y axis, given by a profile polyline of
  ``(r, y)`` vertices (frustum, cylinder and annulus pieces; every ray hit is a closed-form root);
* :class:`Box`: an oriented box (slab test).

Shapes are built in a "build" frame (upright along +y) and carry the similarity that maps it to the
NOCS frame of their category: ``p_nocs = (p_build - centre) / diagonal``, i.e. centred on the tight
bounding box and scaled to a unit box diagonal. Ray casting and surface sampling work in NOCS
coordinates; hits are exact surface points (float64), so a rendered coord map is exact up to its 8-bit
quantisation.

Categories (0-based, as ``agpose.CATEGORIES``): bottle, bowl, can are rotationally symmetric about y;
a camera is a body box with a lens (a revolution along +z) and optional bumps; a laptop is a base box
with a lid box opened about a hinge on the back edge (-z); a mug is a hollow cylinder with a handle on
+x (a ring with an octagonal cross-section, clipped to the outside of the body) that can be hidden.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass
class Revolution:
    """Surface of revolution about the local y axis.

    ``profile`` is (K+1, 2) vertices ``(r, y)`` (r >= 0); ``parts`` (K,) is the colour part of each
    segment. The solid is the region enclosed by the profile and the axis (used for inside tests).
    ``clip_radius``: if set, the surface is kept only where the distance from the *build* frame's y axis
    is at least this value (a mug handle kept outside its body).
    """

    profile: np.ndarray
    parts: np.ndarray
    rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    trans: np.ndarray = field(default_factory=lambda: np.zeros(3))
    clip_radius: float | None = None

    def __post_init__(self) -> None:
        self.profile = np.asarray(self.profile, dtype=np.float64)
        self.parts = np.asarray(self.parts, dtype=np.int64)
        assert len(self.parts) == len(self.profile) - 1
        r0, y0 = self.profile[:-1, 0], self.profile[:-1, 1]
        r1, y1 = self.profile[1:, 0], self.profile[1:, 1]
        flat = np.abs(y1 - y0) < 1e-12
        self._cone = np.nonzero(~flat)[0]
        self._disk = np.nonzero(flat & (np.abs(r1 - r0) > 1e-12))[0]
        c = self._cone
        self._k = (r1[c] - r0[c]) / (y1[c] - y0[c])
        self._a = r0[c] - self._k * y0[c]
        self._ylo = np.minimum(y0[c], y1[c])
        self._yhi = np.maximum(y0[c], y1[c])
        d = self._disk
        self._dy = y0[d]
        self._rlo = np.minimum(r0[d], r1[d])
        self._rhi = np.maximum(r0[d], r1[d])
        ymid = 0.5 * (self.profile[:, 1].min() + self.profile[:, 1].max())
        self._sphere_c = np.array([0.0, ymid, 0.0])
        self._sphere_r = float(np.sqrt((self.profile[:, 0] ** 2 + (self.profile[:, 1] - ymid) ** 2).max()))

    # -- geometry -------------------------------------------------------------------------------
    def bbox_points(self) -> np.ndarray:
        """Points (build frame) whose bounding box is the primitive's (exact for axis-permuting rot)."""
        r, y = self.profile[:, 0], self.profile[:, 1]
        z = np.zeros_like(r)
        pts = np.concatenate(
            [np.stack([s * r, y, z], 1) for s in (1, -1)] + [np.stack([z, y, s * r], 1) for s in (1, -1)]
        )
        return pts @ self.rot.T + self.trans

    def area(self) -> np.ndarray:
        p = self.profile
        seg = np.linalg.norm(p[1:] - p[:-1], axis=1)
        return np.pi * (p[1:, 0] + p[:-1, 0]) * seg

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        a = self.area()
        seg = rng.choice(len(a), size=n, p=a / a.sum())
        p0, p1 = self.profile[seg], self.profile[seg + 1]
        r0, r1 = p0[:, 0], p1[:, 0]
        # density along the segment proportional to r: inverse CDF of a linear density
        u = rng.random(n)
        dr = r1 - r0
        with np.errstate(divide="ignore", invalid="ignore"):
            lin = np.abs(dr) > 1e-12 * np.maximum(r0 + r1, 1e-12)
            tq = np.where(lin, (-r0 + np.sqrt(np.maximum(r0**2 + u * (r1**2 - r0**2), 0))) / dr, u)
        tq = np.clip(np.nan_to_num(tq, nan=0.5), 0, 1)
        rr = r0 + tq * dr
        yy = p0[:, 1] + tq * (p1[:, 1] - p0[:, 1])
        th = rng.random(n) * 2 * np.pi
        pts = np.stack([rr * np.cos(th), yy, rr * np.sin(th)], 1)
        return pts @ self.rot.T + self.trans, self.parts[seg]

    def inside(self, pts: np.ndarray) -> np.ndarray:
        """Strictly-inside test (even-odd in the (r, y) half plane), points in the build frame."""
        loc = (pts - self.trans) @ self.rot
        r = np.hypot(loc[:, 0], loc[:, 2])[:, None]
        y = loc[:, 1][:, None]
        poly = self.profile
        if np.hypot(*(poly[0] - poly[-1])) > 1e-12:
            poly = np.concatenate([poly, poly[:1]])
        r0, y0, r1, y1 = poly[:-1, 0], poly[:-1, 1], poly[1:, 0], poly[1:, 1]
        cross = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            rx = r0 + (y - y0) * (r1 - r0) / (y1 - y0)
        res = (cross & (r < rx)).sum(1) % 2 == 1
        if self.clip_radius is not None:
            res &= np.hypot(pts[:, 0], pts[:, 2]) > self.clip_radius
        return res

    def keep(self, pts: np.ndarray) -> np.ndarray:
        if self.clip_radius is None:
            return np.ones(len(pts), bool)
        return np.hypot(pts[..., 0], pts[..., 2]) >= self.clip_radius

    def mesh(self, segments: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """Triangles of the surface: the profile swept about the local y axis in ``segments`` steps (a multiple
        of 4, so the profile's extremes along the local +-x and +-z are vertices, with exact cos/sin there).

        Returns vertices (V, 3) in the build frame and 0-based triangles (F, 3), counter-clockwise seen from
        outside (right-hand normals point out of the solid). A profile vertex on the axis is one vertex;
        zero-area triangles are left out. With ``clip_radius``, a triangle whose three vertices all lie inside
        the clip radius (build frame) is left out, so the kept ones cover all of the clipped surface."""
        if segments < 4 or segments % 4:
            raise ValueError(f"segments must be a positive multiple of 4, got {segments}")
        prof = self.profile
        j = np.arange(segments)
        th = 2 * np.pi * j / segments
        cos, sin = np.cos(th), np.sin(th)
        quarter = j % (segments // 4) == 0  # 0, 90, 180, 270 degrees: exactly 0 or +-1
        cos[quarter], sin[quarter] = np.rint(cos[quarter]), np.rint(sin[quarter])
        r, y = prof[:, 0:1], prof[:, 1:2]
        verts = np.stack([r * cos, np.broadcast_to(y, r.shape[:1] + th.shape), r * sin], -1).reshape(-1, 3)
        idx = np.arange(len(prof) * segments).reshape(len(prof), segments)
        on_axis = prof[:, 0] == 0
        idx[on_axis] = idx[on_axis, :1]
        a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
        c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
        faces = np.concatenate([np.stack([a, d, b], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
        verts = verts @ self.rot.T + self.trans
        keep = _nondegenerate(verts, faces)
        if self.clip_radius is not None:
            outside = np.hypot(verts[:, 0], verts[:, 2]) >= self.clip_radius
            keep &= outside[faces].any(1)
        return verts, faces[keep]

    # -- ray casting ----------------------------------------------------------------------------
    def intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of rays ``o + t d`` (build frame, o (3,), d (N,3)), t > 0.

        Returns t (N,) (inf where missed), local-frame unit normal (N,3) and part id (N,)."""
        n = len(d)
        t_best = np.full(n, np.inf)
        normal = np.zeros((n, 3))
        part = np.zeros(n, np.int64)
        ol = self.rot.T @ (o - self.trans)
        dl = d @ self.rot
        # bounding-sphere cull
        oc = ol - self._sphere_c
        dd = np.einsum("ij,ij->i", dl, dl)
        proj = dl @ oc
        dist2 = oc @ oc - proj**2 / dd
        idx = np.nonzero(dist2 <= self._sphere_r**2 * (1 + 1e-9))[0]
        if len(idx) == 0:
            return t_best, normal, part
        dl = dl[idx]
        cand_t, cand_seg = self._surface_hits(ol, dl)
        ct = np.concatenate(cand_t, 1)
        cs = np.concatenate(cand_seg, 1)
        if self.clip_radius is not None:
            # clip in the build frame: hit points o + t d
            dsel = d[idx]
            hx = o[0] + np.where(np.isfinite(ct), ct, 0) * dsel[:, 0:1]
            hz = o[2] + np.where(np.isfinite(ct), ct, 0) * dsel[:, 2:3]
            ct = np.where(np.hypot(hx, hz) >= self.clip_radius, ct, np.inf)
        j = np.argmin(ct, 1)
        rows = np.arange(len(idx))
        tb = ct[rows, j]
        seg = cs[rows, j]
        hit = np.isfinite(tb)
        tb, seg, sub = tb[hit], seg[hit], idx[hit]
        nl = self._normals(ol + tb[:, None] * dl[hit], seg)
        t_best[sub] = tb
        normal[sub] = nl @ self.rot.T
        part[sub] = self.parts[seg]
        return t_best, normal, part

    def _surface_hits(self, ol: np.ndarray, dl: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Ray parameters (M, S) of the cone and disk segments hit by rays ``ol + t dl`` (local frame, dl (M, 3)),
        inf where missed, and the segment index of each column: cones first, then disks."""
        dx, dy, dz = dl[:, 0:1], dl[:, 1:2], dl[:, 2:3]
        ox, oy, oz = ol
        cand_t: list[np.ndarray] = []
        cand_seg: list[np.ndarray] = []
        if len(self._cone):
            k, a = self._k[None], self._a[None]
            m = a + k * oy
            A = dx**2 + dz**2 - k**2 * dy**2
            B = 2 * (ox * dx + oz * dz - k * dy * m)
            C = ox**2 + oz**2 - m**2
            disc = B**2 - 4 * A * C
            sq = np.sqrt(np.maximum(disc, 0))
            q = -0.5 * (B + np.where(B >= 0, sq, -sq))
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = q / A
                t2 = C / q
            for tt in (t1, t2):
                yy = oy + tt * dy
                ok = (
                    (disc >= 0)
                    & np.isfinite(tt)
                    & (tt > 1e-9)
                    & (yy >= self._ylo)
                    & (yy <= self._yhi)
                    & (a + k * yy >= -1e-12)
                )
                cand_t.append(np.where(ok, tt, np.inf))
                cand_seg.append(np.broadcast_to(self._cone[None], tt.shape))
        if len(self._disk):
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = (self._dy[None] - oy) / dy
            rr = np.hypot(ox + tt * dx, oz + tt * dz)
            ok = np.isfinite(tt) & (tt > 1e-9) & (rr >= self._rlo) & (rr <= self._rhi)
            cand_t.append(np.where(ok, tt, np.inf))
            cand_seg.append(np.broadcast_to(self._disk[None], tt.shape))
        return cand_t, cand_seg

    def _normals(self, p: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Unit local-frame normals (M, 3) at hit points ``p`` (M, 3) of segments ``seg`` (M,)."""
        # normals: cone gradient (x, -k r(y), z); disk (0, 1, 0)
        nl = np.zeros_like(p)
        pr = self.profile
        r0, y0, r1, y1 = pr[seg, 0], pr[seg, 1], pr[seg + 1, 0], pr[seg + 1, 1]
        flat = np.abs(y1 - y0) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            kk = np.where(flat, 0.0, (r1 - r0) / np.where(flat, 1.0, y1 - y0))
        ry = r0 + kk * (p[:, 1] - y0)
        nl[:, 0] = p[:, 0]
        nl[:, 1] = -kk * ry
        nl[:, 2] = p[:, 2]
        nl[flat] = (0.0, 1.0, 0.0)
        nl /= np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-12)
        return nl


def _nondegenerate(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) True for the triangles with three distinct vertex indices and a non-zero area."""
    t = verts[faces]
    area2 = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    distinct = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return distinct & (area2 > 1e-14)


class Box:
    """Oriented box with half extents ``half`` (3,) in its local frame, one colour part; ``rot`` (3, 3) and
    ``trans`` (3,) place it in the build frame."""

    def __init__(
        self, half: npt.ArrayLike, part: int, rot: npt.ArrayLike | None = None, trans: npt.ArrayLike | None = None
    ) -> None:
        self.half = np.asarray(half, dtype=np.float64)
        self.part = part
        self.rot = np.eye(3) if rot is None else np.asarray(rot)
        self.trans = np.zeros(3) if trans is None else np.asarray(trans, dtype=np.float64)

    def bbox_points(self) -> np.ndarray:
        s = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        return (s * self.half) @ self.rot.T + self.trans

    def area(self) -> np.ndarray:
        hx, hy, hz = self.half
        return np.array([hy * hz, hy * hz, hx * hz, hx * hz, hx * hy, hx * hy]) * 4

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        a = self.area()
        face = rng.choice(6, size=n, p=a / a.sum())
        pts = (rng.random((n, 3)) * 2 - 1) * self.half
        ax = face // 2
        sign = np.where(face % 2 == 0, 1.0, -1.0)
        pts[np.arange(n), ax] = sign * self.half[ax]
        return pts @ self.rot.T + self.trans, np.full(n, self.part)

    def inside(self, pts: np.ndarray) -> np.ndarray:
        loc = (pts - self.trans) @ self.rot
        return np.all(np.abs(loc) < self.half * (1 - 1e-9), axis=1)

    def keep(self, pts: np.ndarray) -> np.ndarray:
        return np.ones(len(pts), bool)

    def mesh(self, segments: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """The 8 corners (build frame) and 12 triangles, counter-clockwise seen from outside (``segments``
        unused: the signature of :meth:`Revolution.mesh`)."""
        verts = self.bbox_points()  # corner k has the signs of the bits (x, y, z) = (k & 4, k & 2, k & 1)
        quads = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
        faces = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))], np.int64)
        return verts, faces

    def intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(d)
        t_best = np.full(n, np.inf)
        normal = np.zeros((n, 3))
        ol = self.rot.T @ (o - self.trans)
        dl = d @ self.rot
        # bounding-sphere cull
        dd = np.einsum("ij,ij->i", dl, dl)
        proj = dl @ ol
        idx = np.nonzero(ol @ ol - proj**2 / dd <= (self.half @ self.half) * (1 + 1e-9))[0]
        if len(idx) == 0:
            return t_best, normal, np.full(n, self.part, np.int64)
        dl = dl[idx]
        dl = np.where(np.abs(dl) < 1e-300, 1e-300, dl)
        inv = 1.0 / dl
        ta = (-self.half - ol) * inv
        tb = (self.half - ol) * inv
        tlo = np.minimum(ta, tb)
        t_in = tlo.max(1)
        t_out = np.maximum(ta, tb).min(1)
        ok = (t_out >= t_in) & (t_out > 1e-9)
        t = np.where(ok, np.where(t_in > 1e-9, t_in, t_out), np.inf)
        ax = np.argmax(tlo, 1)
        rows = np.arange(len(idx))
        nl = np.zeros((len(idx), 3))
        nl[rows, ax] = -np.sign(dl[rows, ax])
        t_best[idx] = t
        normal[idx] = nl @ self.rot.T
        return t_best, normal, np.full(n, self.part, np.int64)


@dataclass
class Shape:
    """A category instance: primitives in a build frame plus the similarity into its NOCS frame."""

    category: int  # 0-based
    prims: list
    part_colors: np.ndarray  # (P, 3) albedo in [0, 1]
    handle_part: int = -1  # part id of the mug handle, -1 if none
    centre: np.ndarray = field(init=False)
    diag: float = field(init=False)
    sizes: np.ndarray = field(init=False)  # NOCS-normalised extents (unit norm)

    def __post_init__(self) -> None:
        pts = np.concatenate([p.bbox_points() for p in self.prims])
        lo, hi = pts.min(0), pts.max(0)
        self.centre = 0.5 * (lo + hi)
        self.diag = float(np.linalg.norm(hi - lo))
        self.sizes = (hi - lo) / self.diag

    def to_nocs(self, pts_build: np.ndarray) -> np.ndarray:
        return (pts_build - self.centre) / self.diag

    def raycast(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays ``o + t d`` in the NOCS frame (o (3,), d (N,3)). Returns t (inf = miss), unit normal
        (NOCS frame, not oriented) and part id of the nearest hit. t is the same parameter in every
        frame, so with camera rays whose z component is 1 it is the depth."""
        ob = o * self.diag + self.centre
        db = d * self.diag
        t = np.full(len(d), np.inf)
        nrm = np.zeros((len(d), 3))
        part = np.zeros(len(d), np.int64)
        for prim in self.prims:
            ti, ni, pi = prim.intersect(ob, db)
            better = ti < t
            t[better], nrm[better], part[better] = ti[better], ni[better], pi[better]
        return t, nrm, part

    def mesh(self, segments: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """A triangle mesh of the shape in its NOCS frame: vertices (V, 3) float64 and 0-based triangles (F, 3)
        int64, the primitives' meshes (:meth:`Revolution.mesh`, :meth:`Box.mesh`) side by side (they may
        intersect, as the primitives do), only the vertices the triangles use. Revolutions are swept in
        ``segments`` steps (a multiple of 4); the vertex box is then the shape's box ``+-sizes / 2`` up to
        rounding (a profile's extremes and a box's corners are vertices)."""
        verts, faces, base = [], [], 0
        for prim in self.prims:
            v, f = prim.mesh(segments)
            verts.append(v)
            faces.append(f + base)
            base += len(v)
        all_faces = np.concatenate(faces)
        used, inverse = np.unique(all_faces, return_inverse=True)
        return self.to_nocs(np.concatenate(verts)[used]), inverse.reshape(all_faces.shape).astype(np.int64)

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """About ``n`` area-weighted points on the visible union surface, in the NOCS frame."""
        areas = np.array([p.area().sum() for p in self.prims])
        out = []
        need = n
        while need > 0:
            counts = rng.multinomial(int(need * 1.3) + 16, areas / areas.sum())
            for i, (prim, c) in enumerate(zip(self.prims, counts)):
                if c == 0:
                    continue
                pts, _ = prim.sample(int(c), rng)
                keep = prim.keep(pts)
                for j, other in enumerate(self.prims):
                    if j != i:
                        keep &= ~other.inside(pts)
                out.append(pts[keep])
            need = n - sum(len(o) for o in out)
        pts = np.concatenate(out)
        pts = pts[rng.permutation(len(pts))[:n]]
        return self.to_nocs(pts)


# ------------------------------------------------------------------------------------------------
# Category builders. Units are roughly metres but irrelevant: each shape is normalised to NOCS.
# ------------------------------------------------------------------------------------------------
def random_color(rng: np.random.Generator, s=(0.35, 0.9), v=(0.35, 0.95), h=None) -> np.ndarray:
    hue = rng.random() if h is None else h
    return np.array(colorsys.hsv_to_rgb(hue, rng.uniform(*s), rng.uniform(*v)))


def random_grey(rng: np.random.Generator, lo=0.15, hi=0.85) -> np.ndarray:
    return np.full(3, rng.uniform(lo, hi))


def make_bottle(rng: np.random.Generator) -> Shape:
    R = rng.uniform(0.028, 0.045)
    H = rng.uniform(0.17, 0.30)
    ys = H * rng.uniform(0.5, 0.72)
    rn = R * rng.uniform(0.28, 0.45)
    yn = ys + (H - ys) * rng.uniform(0.35, 0.65)
    cap_h = (H - yn) * rng.uniform(0.25, 0.5)
    rc = rn * rng.uniform(1.0, 1.25)
    b = R * 0.12
    la, lb = sorted(rng.uniform(0.15, 0.9, 2) * ys)
    if lb - la < 0.1 * ys:
        la, lb = 0.2 * ys, 0.7 * ys
    # shoulder: smooth curve from (R, ys) to (rn, yn)
    u = np.linspace(0, 1, 6)[1:]
    ex = rng.uniform(1.2, 2.5)
    sh = [(rn + (R - rn) * (1 - ui**ex) ** (1 / ex), ys + ui * (yn - ys)) for ui in u]
    prof = (
        [(0, 0), (R - b, 0), (R, b), (R, la), (R, lb), (R, ys)]
        + sh
        + [(rn, H - cap_h), (rc, H - cap_h), (rc, H), (0, H)]
    )
    # parts: 0 glass/plastic body, 1 label, 2 cap
    parts = [0, 0, 0, 1, 0] + [0] * len(sh) + [0, 2, 2, 2]
    colors = np.stack([random_color(rng), random_color(rng, s=(0.1, 0.9)), random_color(rng, v=(0.2, 0.9))])
    return Shape(0, [Revolution(np.array(prof, float), np.array(parts))], colors)


def make_bowl(rng: np.random.Generator) -> Shape:
    R = rng.uniform(0.06, 0.1)
    H = R * rng.uniform(0.4, 0.75)
    rf = R * rng.uniform(0.3, 0.55)
    fh = H * rng.uniform(0.03, 0.1)
    th = R * rng.uniform(0.03, 0.07)
    ex = rng.uniform(1.4, 2.6)
    u = np.linspace(0, 1, 8)
    ry = lambda uu: rf + (R - rf) * (1 - (1 - min(max(uu, 0.0), 1.0)) ** ex)
    outer = [(ry(ui), fh + ui * (H - fh)) for ui in u]
    yin = fh + th + u[::-1] * (H - fh - th)
    uin = (yin - fh) / (H - fh)
    inner = [(max(ry(ui) - th, 0.0), yi) for ui, yi in zip(uin, yin)]
    prof = [(0, 0), (rf, 0)] + outer + inner + [(0, fh + th)]
    # parts: 0 outside, 1 inside, 2 rim/foot
    parts = [2, 2] + [0] * (len(outer) - 1) + [2] + [1] * (len(inner) - 1) + [1]
    c = random_color(rng)
    inside = c if rng.random() < 0.5 else random_color(rng, s=(0.0, 0.3), v=(0.7, 0.95))
    colors = np.stack([c, inside, 0.8 * c + 0.2])
    return Shape(1, [Revolution(np.array(prof, float), np.array(parts))], colors)


def make_can(rng: np.random.Generator) -> Shape:
    R = rng.uniform(0.025, 0.045)
    H = R * rng.uniform(2.0, 3.6)
    b = R * rng.uniform(0.06, 0.14)
    rec = b * rng.uniform(0.3, 0.8)
    band = sorted(rng.uniform(0.25, 0.8, 2) * H)
    prof = [
        (0, 0),
        (R - b, 0),
        (R, b),
        (R, band[0]),
        (R, band[1]),
        (R, H - b),
        (R - b, H),
        (R - 1.3 * b, H - rec),
        (0, H - rec),
    ]
    # parts: 0 metal, 1 label, 2 second label colour
    parts = [0, 0, 1, 2, 1, 0, 0, 0]
    colors = np.stack([random_grey(rng, 0.55, 0.85), random_color(rng), random_color(rng)])
    return Shape(3, [Revolution(np.array(prof, float), np.array(parts))], colors)


def make_camera(rng: np.random.Generator) -> Shape:
    w, h, d = rng.uniform(0.09, 0.14), rng.uniform(0.055, 0.09), rng.uniform(0.03, 0.06)
    body = Box([w / 2, h / 2, d / 2], 0, trans=[0, h / 2, 0])
    rl = min(h, w) * rng.uniform(0.28, 0.42)
    L = rng.uniform(0.02, 0.08)
    L1 = L * rng.uniform(0.3, 0.7)
    rl2 = rl * rng.uniform(0.8, 1.1)
    prof = [
        (0, -0.002),
        (rl, -0.002),
        (rl, L1),
        (rl2, L1),
        (rl2, L),
        (rl2 * 0.75, L),
        (rl2 * 0.75, L - 0.004),
        (0, L - 0.004),
    ]
    parts = [1, 1, 1, 1, 1, 1, 2]
    xl = rng.uniform(-0.2, 0.2) * w
    yl = h / 2 + rng.uniform(-0.05, 0.05) * h
    lens = Revolution(np.array(prof, float), np.array(parts), rot=rot_x(np.pi / 2), trans=np.array([xl, yl, d / 2]))
    prims = [body, lens]
    if rng.random() < 0.6:  # viewfinder / flash bump on top
        bw, bh, bd = w * rng.uniform(0.2, 0.4), h * rng.uniform(0.12, 0.3), d * rng.uniform(0.5, 0.9)
        prims.append(Box([bw / 2, bh / 2, bd / 2], 3, trans=[rng.uniform(-0.2, 0.2) * w, h + bh / 2 - 1e-3, 0]))
    if rng.random() < 0.5:  # grip
        gw = w * rng.uniform(0.12, 0.22)
        gd = d * rng.uniform(0.25, 0.5)
        prims.append(
            Box(
                [gw / 2, h * 0.42, gd / 2],
                3,
                trans=[(w / 2 - gw / 2) * rng.choice([-1, 1]), h / 2, d / 2 + gd / 2 - 1e-3],
            )
        )
    body_c = random_grey(rng, 0.08, 0.75) if rng.random() < 0.6 else random_color(rng)
    colors = np.stack([body_c, random_grey(rng, 0.05, 0.2), np.array([0.1, 0.12, 0.25]), 0.8 * body_c])
    return Shape(2, prims, colors)


def make_laptop(rng: np.random.Generator) -> Shape:
    w, bt, dp = rng.uniform(0.28, 0.38), rng.uniform(0.012, 0.024), rng.uniform(0.19, 0.26)
    lt = rng.uniform(0.006, 0.012)
    L = dp * rng.uniform(0.93, 1.0)
    alpha = np.deg2rad(rng.uniform(65, 135))  # opening angle between base and lid
    base = Box([w / 2, bt / 2, dp / 2], 0, trans=[0, bt / 2, 0])
    Rl = rot_x(-alpha)
    hinge = np.array([0, bt, -dp / 2])
    lid = Box([w / 2, lt / 2, L / 2], 1, rot=Rl, trans=hinge + Rl @ np.array([0, lt / 2, L / 2]))
    screen = Box([w / 2 * 0.9, 0.0008, L / 2 * 0.86], 2, rot=Rl, trans=hinge + Rl @ np.array([0, 0.0, L / 2 * 1.02]))
    keys = Box([w / 2 * 0.85, 0.0008, dp / 2 * 0.4], 3, trans=[0, bt, -dp * 0.08])
    c = random_grey(rng, 0.15, 0.85) if rng.random() < 0.7 else random_color(rng, s=(0.2, 0.6))
    colors = np.stack([c, c, np.array([0.05, 0.06, 0.1]) + rng.uniform(0, 0.15), 0.5 * c])
    return Shape(4, [base, lid, screen, keys], colors)


def make_mug(rng: np.random.Generator) -> Shape:
    R = rng.uniform(0.035, 0.05)
    H = rng.uniform(0.075, 0.115)
    th = R * rng.uniform(0.08, 0.15)
    bt = H * rng.uniform(0.05, 0.1)
    prof = [(0, 0), (R, 0), (R, H), (R - th, H), (R - th, bt), (0, bt)]
    parts = [0, 0, 0, 1, 1]  # 0 outside, 1 inside
    body = Revolution(np.array(prof, float), np.array(parts))
    # handle: ring in the x-y plane (axis along z), octagonal cross-section, clipped to outside the body
    ro = H * rng.uniform(0.28, 0.4)
    rc = rng.uniform(0.004, 0.007)
    rm = ro - rc
    ri = rm - rc
    cx = R + rng.uniform(0.0, 0.4) * ri
    cy = H * rng.uniform(0.45, 0.55)
    ang = np.linspace(0, 2 * np.pi, 9)
    ring = np.stack([rm + rc * np.cos(ang), rc * np.sin(ang) * rng.uniform(0.8, 1.3)], 1)
    handle = Revolution(ring, np.full(8, 2), rot=rot_x(np.pi / 2), trans=np.array([cx, cy, 0.0]), clip_radius=R)
    c = random_color(rng)
    inside = c if rng.random() < 0.5 else random_color(rng, s=(0.0, 0.2), v=(0.75, 0.95))
    return Shape(5, [body, handle], np.stack([c, inside, c]), handle_part=2)


def make_distractor(rng: np.random.Generator) -> Shape:
    """A non-category object (box-like: book, phone, carton, optionally with a lid box); category -1."""
    ext = rng.uniform(0.02, 0.15, 3)
    prims = [Box(ext / 2, 0, trans=[0, ext[1] / 2, 0])]
    if rng.random() < 0.4:
        top = ext * rng.uniform([1.0, 0.1, 1.0], [1.08, 0.3, 1.08])
        prims.append(Box(top / 2, 1, trans=[0, ext[1] + top[1] / 2 - 1e-3, 0]))
    return Shape(-1, prims, np.stack([random_color(rng), random_color(rng)]))


BUILDERS = (make_bottle, make_bowl, make_camera, make_can, make_laptop, make_mug)


def build_shape(category: int, rng: np.random.Generator) -> Shape:
    """A random instance of ``category`` (0-based, ``agpose.CATEGORIES`` order)."""
    return BUILDERS[category](rng)
