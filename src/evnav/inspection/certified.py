"""Exact closest model points of laser profiles from a few queries and a certificate (docs/inspection.md sec. 2).

A profile's points are ordered along the stripe (0.13 mm apart), so neighbours mostly share their closest
triangle. Every ``stride``-th point (an *anchor*, and each profile's last point) is queried exactly
(:meth:`ShapeModel.closest`); every other point tries the triangle ``f`` of its left anchor, then of its
right one, in closed form: ``D = (p - v0).n`` (float64, signed along ``f``'s normal ``n``), ``cp = p - D n``.
That is the mesh's closest point to within ``tol_m`` when a certificate holds, else the point is queried.

Certificate (``s = sign D``, ``e(cp)`` the distance from ``cp`` to ``f``'s edges, bins of ``bin_m``):
1. ``cp`` lies inside ``f`` with ``e(cp) > |D| + tol_m`` and ``2 |D| <= margin_m``;
2. of the faces ``g != f`` whose bounding boxes meet ``cp``'s bin grown by ``margin_m``, those neither
   *behind* ``f`` (all vertices at ``s (v - v0).n <= tol_m``) nor *beside* it (all vertices' projections
   at most ``tol_m`` inside one edge line of ``f``) are *in the way*; the box of their bounding boxes cut
   to the grown bin (per bin, face and side, computed once) lies farther than ``2 |D|`` from ``cp``.
A run of points between two anchors whose closest points share a bin is tested at once with the box of
its closest points and its largest ``|D|`` (the same bound for each point), the others point by point.

Why it is exact: a point ``x`` of the mesh closer to ``p`` than ``|D|`` lies in the open ball of radius
``|D|`` about ``p``, which lies strictly on side ``s`` of ``f``'s plane and within ``2 |D| <= margin_m`` of
``cp``, so on a face whose box meets the grown bin, and inside the grown bin. Behind ``f``: no point above
the plane by more than ``tol_m``, so ``|x - p| >= |D| - tol_m``; beside ``f``: ``|x - p| >= |cp - proj x| >=
e(cp) - tol_m > |D|``; in the way: ``x`` lies in the box, farther than ``2 |D|`` from ``cp``, a contradiction.
Hence ``|D| - tol_m <= dist(p, mesh) <= |D|``: exact to ``tol_m`` whatever the anchors were (they only
propose ``f``). Where a feature narrower than the anchor spacing (a bolt, a rail's foot) lies between two
anchors on the same triangle, it is in the way and the points near it are queried.
Queried points whose closest point lies inside its triangle get the same closed form on Open3D's face
(Open3D answers in float32: ~1e-6 m at 10 m from the model's centre); on an edge or a vertex Open3D's point.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

from evnav.geometry.shape import ShapeModel
from evnav.inspection.cells import pack, voxel_keys

_LARGE_M = 0.05  # faces with a box half-extent above this are tested against every bin, the rest via a tree


class CertifiedClosest:
    """Closest model points of ordered runs of points (profiles); see the module docstring.

    ``stride`` points between anchors [count]; ``bin_m`` [m] the certificate's bins; ``margin_m`` [m]
    how far around a bin the faces are examined (deviations up to ``margin_m / 2`` are certified);
    ``tol_m`` [m] the certificate's slack (the bound on the distance error). ``queried`` counts the
    exact queries, ``certified`` the points answered in closed form."""

    def __init__(self, model: ShapeModel, duals, *, stride: int = 16, bin_m: float = 0.02, margin_m: float = 0.01,
                 tol_m: float = 1e-9):
        if stride < 1 or not (bin_m > 0 and margin_m > 0 and tol_m >= 0):
            raise ValueError(f"certified closest points: stride={stride!r} must be >= 1, bin_m={bin_m!r} and "
                             f"margin_m={margin_m!r} > 0, tol_m={tol_m!r} >= 0")
        self.model = model
        self.stride, self.bin_m, self.margin_m, self.tol_m = stride, bin_m, margin_m, tol_m
        self.v0, self.g1, self.g2, self.h = duals
        # per face the affine maps p -> (dev, distances to the edges opposite v1, v2, v0) [m]: the rows n,
        # g1 h1, g2 h2, -(g1 + g2) h0 and their offsets at v0 (b1 = (p - v0).g1, b0 = 1 - b1 - b2)
        g0 = -(self.g1 + self.g2)
        rows = np.stack([model.face_normals_T, self.g1 * self.h[:, 1:2], self.g2 * self.h[:, 2:3],
                         g0 * self.h[:, 0:1]], axis=1)
        off = -np.einsum("fkj,fj->fk", rows, self.v0)
        off[:, 3] += self.h[:, 0]
        self._lin, self._off = rows, off  # (F, 4, 3), (F, 4)
        fv = model.vertices_T[model.faces]
        self._fv = fv
        self._lo, self._hi = fv.min(axis=1), fv.max(axis=1)
        half = 0.5 * (self._hi - self._lo)
        large = half.max(axis=1) > _LARGE_M
        self._large = np.flatnonzero(large)
        # their boxes' bounds as contiguous rows (3, L), gathered once, not per new bin
        self._large_lo, self._large_hi = self._lo[self._large].T.copy(), self._hi[self._large].T.copy()
        self._small = np.flatnonzero(~large)
        self._tree = cKDTree(0.5 * (self._lo + self._hi)[self._small])
        # the bins examined so far: sorted packed keys, and per (bin row, face) the certificate per side
        self._bin_key = np.zeros(0, np.int64)
        self._pair_key = np.zeros(0, np.int64)  # bin row * F + face, sorted
        self._pair_box = np.zeros((0, 2, 2, 3))  # [s = -1, s = +1] x [lo, hi]: the box of the faces in the way
        self.queried = 0
        self.certified = 0

    # --- the bins' certificates -------------------------------------------------------------------
    def _faces_near(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs ``(k into keys, face)`` of the faces whose boxes meet bin ``k`` grown by the margin."""
        ijk = np.stack([(keys >> 42) & ((1 << 21) - 1), (keys >> 21) & ((1 << 21) - 1), keys & ((1 << 21) - 1)],
                       axis=1) - (1 << 20)
        lo = ijk * self.bin_m - self.margin_m
        hi = (ijk + 1) * self.bin_m + self.margin_m
        c = 0.5 * (lo + hi)
        r = 0.5 * self.bin_m + self.margin_m + _LARGE_M
        cand = self._tree.query_ball_point(c, r, p=np.inf)
        size = np.fromiter(map(len, cand), np.int64, len(cand))
        rows = [np.repeat(np.arange(len(cand)), size)]
        faces = [self._small[np.fromiter(itertools.chain.from_iterable(cand), np.int64, int(size.sum()))]]
        # the large faces near any of the bins first (axis by axis), then bin by bin
        h_all, l_all = hi.max(axis=0), lo.min(axis=0)
        near_all = np.ones(self._large.size, bool)
        for a in range(3):
            near_all &= (self._large_lo[a] <= h_all[a]) & (self._large_hi[a] >= l_all[a])
        big = self._large[near_all]
        meet = np.all((self._lo[big][None] <= hi[:, None]) & (self._hi[big][None] >= lo[:, None]), axis=2)
        kk, jj = np.nonzero(meet)
        rows.append(kk)
        faces.append(big[jj])
        k, f = np.concatenate(rows), np.concatenate(faces)
        keep = np.all((self._lo.take(f, axis=0) <= hi[k]) & (self._hi.take(f, axis=0) >= lo[k]), axis=1)
        return k[keep], f[keep], lo, hi

    def _add_bins(self, keys: np.ndarray) -> None:
        k, f, lo, hi = self._faces_near(keys)
        # every ordered pair (f, g) of faces of the same bin, g != f
        order = np.argsort(k, kind="stable")
        k, f = k[order], f[order]
        cnt = np.bincount(k, minlength=len(keys))
        start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        # entry a of bin k (entries [start[k], start[k] + cnt[k])) pairs with every entry b of its bin
        a = np.repeat(np.arange(len(k)), cnt[k])
        b = np.repeat(start[k], cnt[k]) + np.arange(len(a)) - np.repeat(np.cumsum(cnt[k]) - cnt[k], cnt[k])
        fa, gb = f[a], f[b]
        other = fa != gb
        a, fa, gb, kb = a[other], fa[other], gb[other], k[a[other]]
        w = self._fv.take(gb, axis=0) - self.v0.take(fa, axis=0)[:, None, :]  # (P, 3 vertices, 3)
        nrm = self.model.face_normals_T.take(fa, axis=0)
        hgt = np.einsum("pvj,pj->pv", w, nrm)
        b1, b2 = np.einsum("pvj,pj->pv", w, self.g1.take(fa, axis=0)), np.einsum("pvj,pj->pv", w, self.g2.take(fa, axis=0))
        sig = np.stack([1.0 - b1 - b2, b1, b2], axis=2) * self.h.take(fa, axis=0)[:, None, :]  # (P, vertex, edge) [m]
        # the reductions over 3 vertices pairwise (numpy's axis reductions of length 3 cost several times more)
        edge = np.maximum(np.maximum(sig[:, 0], sig[:, 1]), sig[:, 2]) <= self.tol_m  # (P, edge)
        beside = edge[:, 0] | edge[:, 1] | edge[:, 2]
        bad_minus = ~(beside | (np.minimum(np.minimum(hgt[:, 0], hgt[:, 1]), hgt[:, 2]) >= -self.tol_m))
        bad_plus = ~(beside | (np.maximum(np.maximum(hgt[:, 0], hgt[:, 1]), hgt[:, 2]) <= self.tol_m))
        # per (bin, f, side): the box of the other faces that are neither behind nor beside f, cut to the
        # grown bin (a point of the mesh within the margin of cp lies in it if on such a face)
        n = len(k)
        g_lo, g_hi = np.maximum(self._lo.take(gb, axis=0), lo[kb]), np.minimum(self._hi.take(gb, axis=0), hi[kb])
        box = np.empty((n, 2, 2, 3))  # (pair, side -/+, lo/hi, xyz)
        box[:, :, 0], box[:, :, 1] = np.inf, -np.inf
        for si, bad in enumerate((bad_minus, bad_plus)):
            np.minimum.at(box[:, si, 0], a[bad], g_lo[bad])
            np.maximum.at(box[:, si, 1], a[bad], g_hi[bad])
        base = len(self._bin_key)
        pair = (base + k).astype(np.int64) * self.model.n_triangles + f
        self._bin_key = np.concatenate([self._bin_key, keys])
        allk = np.concatenate([self._pair_key, pair])
        allbox = np.concatenate([self._pair_box, box])
        o = np.argsort(allk, kind="stable")
        self._pair_key, self._pair_box = allk[o], allbox[o]
        self._bin_order = np.argsort(self._bin_key, kind="stable")

    def _bin_rows(self, keys: np.ndarray) -> np.ndarray:
        """Row of each packed bin key in the cache, adding the missing bins."""
        if len(self._bin_key):
            sk = self._bin_key[self._bin_order]
            i = np.minimum(np.searchsorted(sk, keys), len(sk) - 1)
            have = sk[i] == keys
        else:
            have = np.zeros(len(keys), bool)
        if not have.all():
            self._add_bins(np.unique(keys[~have]))
        sk = self._bin_key[self._bin_order]
        return self._bin_order[np.searchsorted(sk, keys)]

    # --- one face proposed per point --------------------------------------------------------------
    def _lookup(self, keys: np.ndarray, face: np.ndarray, side_plus: np.ndarray):
        """``(found, box lo, box hi)`` of the certificate of (bin ``keys``, ``face``) on each point's side."""
        rows = self._bin_rows(keys)
        pk = rows.astype(np.int64) * self.model.n_triangles + face
        j = np.minimum(np.searchsorted(self._pair_key, pk), len(self._pair_key) - 1)
        box = self._pair_box[j, side_plus.astype(np.int64)]
        return self._pair_key[j] == pk, box[:, 0], box[:, 1]

    def _try(self, pts: np.ndarray, face: np.ndarray, seg: np.ndarray):
        """Closed form on ``face`` for each point: ``(ok, cp, dev)``, ``ok`` where the certificate holds.
        ``seg`` (non-decreasing) groups consecutive points of one proposed face: a group whose closest
        points share a bin is certified at once from its box, the others point by point."""
        # (take: several times cheaper than fancy indexing rows of (F, 4, 3))
        val = np.einsum("ikj,ij->ik", self._lin.take(face, axis=0), pts) + self._off.take(face, axis=0)
        dev = val[:, 0]  # and the three edge distances [m]
        ad = np.abs(dev)
        ok = (np.minimum(np.minimum(val[:, 1], val[:, 2]), val[:, 3]) > ad + self.tol_m) & (2.0 * ad <= self.margin_m)
        cp = pts - dev[:, None] * self.model.face_normals_T.take(face, axis=0)
        if not ok.any():
            return ok, cp, dev
        start = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
        lo, hi = np.minimum.reduceat(cp, start), np.maximum.reduceat(cp, start)
        dmax = np.maximum.reduceat(ad, start)
        plus = np.maximum.reduceat(dev > 0, start)
        minus = np.maximum.reduceat(dev <= 0, start)
        key = pack(voxel_keys(lo, self.bin_m))
        single = np.flatnonzero(key == pack(voxel_keys(hi, self.bin_m)))
        seg_ok = np.zeros(len(start), bool)
        if single.size:  # a group in one bin: the gap from its closest points' box to the faces in the way
            fs, ks = face[start[single]], key[single]
            good = np.ones(single.size, bool)
            for side, has in ((True, plus[single]), (False, minus[single])):
                found, blo, bhi = self._lookup(ks, fs, np.full(single.size, side))
                gap = np.maximum(np.maximum(blo - hi[single], lo[single] - bhi), 0.0)
                good &= ~has | (found & (np.einsum("ij,ij->i", gap, gap) > 4.0 * dmax[single] ** 2))
            seg_ok[single] = good
        each = np.flatnonzero(ok & ~np.repeat(seg_ok, np.diff(np.r_[start, len(seg)])))
        if each.size:  # point by point
            found, blo, bhi = self._lookup(pack(voxel_keys(cp[each], self.bin_m)), face[each], dev[each] > 0)
            gap = np.maximum(np.maximum(blo - cp[each], cp[each] - bhi), 0.0)
            ok[each] = found & (np.einsum("ij,ij->i", gap, gap) > 4.0 * ad[each] ** 2)
        return ok, cp, dev

    def closest(self, pts_T: np.ndarray, counts) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``cp_T``, ``normal_T``, ``dev`` [m] (signed along the normal) and ``queried`` (bool) of ``pts_T``
        ``(N, 3)`` [m], runs of ``counts`` points each (the profiles, in stripe order)."""
        counts = np.asarray(counts, np.int64)
        n = int(counts.sum())
        start = np.repeat(np.cumsum(counts) - counts, counts)
        last = np.repeat(np.cumsum(counts) - 1, counts)
        i = np.arange(n) - start  # position in its run
        left = start + (i // self.stride) * self.stride
        right = np.minimum(left + self.stride, last)
        anchor = (i % self.stride == 0) | (np.arange(n) == last)
        cp = np.empty((n, 3))
        face = np.empty(n, np.int64)
        dev = np.empty(n)
        q = np.flatnonzero(anchor)
        cp[q], face[q] = self.model.closest(pts_T[q], with_ids=True)[::3]
        rest = np.flatnonzero(~anchor)
        for side in (left, right):
            if rest.size == 0:
                break
            f = face[side[rest]]
            ok, c, d = self._try(pts_T[rest], f, side[rest])
            cp[rest], dev[rest], face[rest] = c, d, f  # those not certified are answered again below
            rest = rest[~ok]
        self.certified += n - len(q) - len(rest)
        queried = anchor.copy()
        queried[rest] = True
        q = np.flatnonzero(queried)
        if rest.size:
            cp[rest], face[rest] = self.model.closest(pts_T[rest], with_ids=True)[::3]
        self.queried += len(q)
        nrm = self.model.face_normals_T.take(face, axis=0)
        # a queried point whose closest point lies inside its triangle: the same plane in float64 (Open3D
        # answers in float32); on an edge or a vertex Open3D's point
        fq = face[q]
        val = np.einsum("ikj,ij->ik", self._lin.take(fq, axis=0), pts_T[q]) + self._off.take(fq, axis=0)
        inside = np.minimum(np.minimum(val[:, 1], val[:, 2]), val[:, 3]) > 0.0
        dev[q] = np.where(inside, val[:, 0], np.einsum("ij,ij->i", pts_T[q] - cp[q], nrm[q]))
        cp[q[inside]] = pts_T[q[inside]] - val[inside, :1] * nrm[q[inside]]
        return cp, nrm, dev, queried
