"""Pixel-level reuse matrices A and B, the image I = direct + A psi / N_s, and the variance split.

README, Methods M2-M4 (the seed paper's eqs. 1-9). Reconstruction ray i
of pixel p combines cached samples with weights w_{p,i,k} = c_{p,i} u_{p,i,k}
(c = rho at the primary hit, per RGB channel; u the reconstruction weights).
Aggregated per pixel,

    A_{p,k} = sum_i w_{p,i,k}        B_{p,k} = sum_i w_{p,i,k}^2

so the per-ray weights need never be held at once. With s_k^2 = Var[psi_k],

    V_p = sum_k B_{p,k} s_k^2                  (variance term, eq. 4)
    C_p = sum_k (A_{p,k}^2 - B_{p,k}) s_k^2    (covariance term, eq. 7)
    Var[I_p] = (V_p + C_p) / N_s^2             (eq. 3; N_s = supported rays)
    H_p = sum_k (A_{p,k}^2 - B_{p,k})          (the covariance heuristic, eqs. 8-9)

H_p is computed on luminance weights w^Y = Y(c) u, a scalar per ray as in
the paper; A and B are kept per RGB channel so V_p and C_p are exact per channel.

The image A psi / N_s is formed two ways, equal up to the order of the
additions: by the fused numba kernel that also yields H_p, V_p and C_p in the
same pass over the entries (``ReuseMatrices.pixel_terms``, ``apply``), and
as torch sparse products on the per-channel CSR matrices A_c [P, M]
(``channel_csr``, ``apply_torch``).

Rows summed over groups (``grouped``, ``grouped_terms``) give the window
terms of AAF (README, Method M8): H_Omega, V_Omega, C_Omega by the same
per-row kernel.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numba
import numpy as np
import torch

from ..color import LUMA
from ..numba_math import luminance3


@dataclass
class ReuseMatrices:
    """Sparse rows over P pixels and M cached samples (columns), with gaps allowed.

    Row p holds entries start[p] .. start[p] + length[p] of col [E] int64
    (sorted within a row), A [E, 3], B [E, 3] and B_lum [E] (sum of squared
    luminance weights); entries outside every row are unused space (the
    aggregation writes each pixel into a slot sized by an upper bound, and
    compacting would cost more than it saves). n_support [P] is the
    normaliser N_s (0 where the pixel has no indirect light).
    """

    num_samples: int
    start: np.ndarray
    length: np.ndarray
    col: np.ndarray
    A: np.ndarray
    B: np.ndarray
    B_lum: np.ndarray
    n_support: np.ndarray

    @property
    def num_pixels(self) -> int:
        return len(self.start)

    @property
    def nnz(self) -> int:
        return int(self.length.sum())

    def entries(self) -> np.ndarray:
        """[nnz] indices of the used entries, row by row."""
        return _mask_prefixes(self.start, self.length, len(self.col)).nonzero()[0]

    def csr(self, values: np.ndarray | None = None) -> torch.Tensor:
        """torch sparse CSR [P, M] float64 of per-entry ``values`` [E] (default: A's luminance)."""
        values = self.A @ LUMA if values is None else values
        return self._csr_tensors([values])[0]

    def channel_csr(self) -> list[torch.Tensor]:
        """A_c for c = R, G, B: three torch sparse CSR matrices [P, M] float64 (sharing row and column indices)."""
        return self._csr_tensors([self.A[:, c] for c in range(3)])

    def apply_torch(self, psi, A: list[torch.Tensor] | None = None) -> torch.Tensor:
        """Indirect radiance [P, 3] = A psi / N_s (eq. 2) as torch sparse products, psi [M, 3] (numpy or torch).

        One ``torch.mv`` per channel, I_c = A_c psi_c / N_s, with ``A`` from
        :meth:`channel_csr` (built here if not given). The same image as
        :meth:`apply` (the fused kernel) up to the order of the additions.
        """
        A = self.channel_csr() if A is None else A
        psi = torch.as_tensor(psi, dtype=torch.float64)
        ns = torch.from_numpy(self.n_support)[:, None]
        out = torch.stack([torch.mv(A_c, psi[:, c].contiguous()) for c, A_c in enumerate(A)], 1)
        return torch.where(ns > 0, out / torch.where(ns > 0, ns, 1.0), 0.0)

    def _csr_tensors(self, values: list[np.ndarray]) -> list[torch.Tensor]:
        """torch sparse CSR [P, M] float64 of each per-entry array in ``values`` [E], one shared index structure."""
        e = self.entries()
        crow = np.zeros(self.num_pixels + 1, np.int64)
        np.cumsum(self.length, out=crow[1:])
        crow_t, col_t = torch.from_numpy(crow), torch.from_numpy(self.col[e])
        with warnings.catch_warnings():  # torch's "sparse CSR is beta" notice, once per call site
            warnings.simplefilter("ignore", UserWarning)
            return [torch.sparse_csr_tensor(crow_t, col_t, torch.from_numpy(np.ascontiguousarray(v[e])),
                                            size=(self.num_pixels, self.num_samples), dtype=torch.float64,
                                            check_invariants=False) for v in values]

    def pixel_terms(self, psi: np.ndarray, s2: np.ndarray | None = None) -> "PixelTerms":
        """Everything per pixel in one pass over the entries (:func:`_row_terms`)."""
        out = PixelTerms.empty(self.num_pixels, s2 is not None)
        s2 = np.zeros((0, 3)) if s2 is None else np.ascontiguousarray(s2, np.float64)
        _row_terms(self.start, self.length, self.col, self.A, self.B, self.B_lum, self.n_support,
                   np.ascontiguousarray(psi, np.float64), s2, out.indirect, out.heuristic, out.V, out.C)
        return out

    def apply(self, psi: np.ndarray) -> np.ndarray:
        """Indirect radiance [P, 3] = A psi / N_s (eq. 2), psi [M, 3]."""
        return self.pixel_terms(psi).indirect

    def heuristic(self) -> np.ndarray:
        """H_p [P] = sum_k (A_{p,k}^2 - B_{p,k}) on luminance weights (eqs. 8-9); O(nnz)."""
        return self.pixel_terms(np.zeros((self.num_samples, 3))).heuristic

    def variance_terms(self, s2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(V_p, C_p), each [P, 3], for per-sample variances s2 [M, 3] (eqs. 4 and 7)."""
        t = self.pixel_terms(np.zeros((self.num_samples, 3)), s2)
        return t.V, t.C

    def predicted_variance(self, s2: np.ndarray) -> np.ndarray:
        """Var[I_p] [P, 3] = (V_p + C_p) / N_s^2 (eq. 3), conditioned on the weights."""
        return self.pixel_terms(np.zeros((self.num_samples, 3)), s2).predicted_variance(self.n_support)

    def grouped(self, group_ptr: np.ndarray, members: np.ndarray) -> "ReuseMatrices":
        """Rows summed in groups: row g sums rows members[group_ptr[g]:group_ptr[g+1]] (A, B, B_lum, N_s).

        README, Method M8, eqs. (M8.8)-(M8.10): with a filter window Omega as a
        group, the grouped row's A is sum_{p in Omega} w_{p,k} and its B is
        sum_{p in Omega} w_{p,k}^2, so :meth:`heuristic` gives H_Omega and
        :meth:`variance_terms` gives (V_Omega, C_Omega). Rows must be sorted by
        column (as every constructor here makes them); sums run in a fixed order.
        """
        group_ptr = np.ascontiguousarray(group_ptr, np.int64)
        members = np.ascontiguousarray(members, np.int64)
        G = len(group_ptr) - 1
        bound = np.zeros(len(members) + 1, np.int64)  # each group's slot: the sum of its members' lengths
        np.cumsum(self.length[members], out=bound[1:])
        start = np.ascontiguousarray(bound[group_ptr[:-1]])
        E = int(bound[-1])
        out_len = np.zeros(G, np.int64)
        col, A, B, B_lum, ns = np.zeros(E, np.int64), np.zeros((E, 3)), np.zeros((E, 3)), np.zeros(E), np.zeros(G)
        _group_rows(group_ptr, members, self.start, self.length, self.col, self.A, self.B, self.B_lum, self.n_support,
                    start, out_len, col, A, B, B_lum, ns)
        return ReuseMatrices(self.num_samples, start, out_len, col, A, B, B_lum, ns)

    def grouped_terms(self, group_ptr: np.ndarray, members: np.ndarray, s2: np.ndarray | None = None,
                      entries_per_chunk: int = 1 << 22) -> "PixelTerms":
        """:meth:`pixel_terms` of :meth:`grouped`, a block of groups at a time (bounded memory).

        Per group: H (the window heuristic H_Omega) and, given s2 [M, 3], V and C
        (V_Omega, C_Omega); ``indirect`` is the group's mean of psi = 0 (unused).
        """
        G = len(group_ptr) - 1
        out = PixelTerms.empty(G, s2 is not None)
        work = np.zeros(len(members) + 1, np.int64)
        np.cumsum(self.length[members], out=work[1:])
        cost = work[group_ptr]  # entries read by groups 0..g-1
        g0 = 0
        while g0 < G:
            g1 = int(np.searchsorted(cost, cost[g0] + entries_per_chunk, side="right")) - 1
            g1 = min(max(g1, g0 + 1), G)
            lo, hi = group_ptr[g0], group_ptr[g1]
            block = self.grouped(group_ptr[g0 : g1 + 1] - lo, members[lo:hi])
            psi = np.zeros((self.num_samples, 3))
            out.assign(slice(g0, g1), block.pixel_terms(psi, s2))
            g0 = g1
        return out

    @staticmethod
    def concat(parts: list["ReuseMatrices"], num_samples: int) -> "ReuseMatrices":
        """Stack row blocks (consecutive pixel ranges) into one matrix."""
        offsets = np.cumsum([0] + [len(p.col) for p in parts[:-1]])
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        start = np.concatenate([p.start + o for p, o in zip(parts, offsets)])
        return ReuseMatrices(num_samples, start, cat("length"), cat("col"), cat("A"), cat("B"), cat("B_lum"), cat("n_support"))


@dataclass
class PixelTerms:
    """Per-pixel results of a reconstruction: indirect [P, 3], H [P], V [P, 3], C [P, 3] (unnormalised)."""

    indirect: np.ndarray
    heuristic: np.ndarray
    V: np.ndarray
    C: np.ndarray

    @staticmethod
    def empty(P: int, with_variance: bool) -> "PixelTerms":
        k = P if with_variance else 0
        return PixelTerms(np.zeros((P, 3)), np.zeros(P), np.zeros((k, 3)), np.zeros((k, 3)))

    def assign(self, pixels, block: "PixelTerms") -> None:
        """Write the terms of a block of pixels (an index or slice into P) into these."""
        for name in ("indirect", "heuristic", "V", "C"):
            if len(getattr(block, name)):
                getattr(self, name)[pixels] = getattr(block, name)

    def predicted_variance(self, n_support: np.ndarray) -> np.ndarray:
        """(V + C) / N_s^2 [P, 3] (eq. 3)."""
        ns2 = (n_support**2)[:, None]
        return np.divide(self.V + self.C, ns2, out=np.zeros_like(self.V), where=ns2 > 0)


@numba.njit(cache=True, parallel=True)
def _row_terms(start, length, col, A, B, B_lum, n_support, psi, s2, indirect, heuristic, V, C):
    """Per row p: indirect = sum_k A psi / N_s, H = sum_k (A_Y^2 - B_Y), V = sum_k B s2, C = sum_k (A^2 - B) s2."""
    with_var = V.shape[0] > 0
    for p in numba.prange(start.shape[0]):
        acc0 = acc1 = acc2 = 0.0
        h = 0.0
        for e in range(start[p], start[p] + length[p]):
            k = col[e]
            acc0 += A[e, 0] * psi[k, 0]
            acc1 += A[e, 1] * psi[k, 1]
            acc2 += A[e, 2] * psi[k, 2]
            a_y = luminance3(A[e, 0], A[e, 1], A[e, 2])
            h += max(a_y * a_y - B_lum[e], 0.0)
            if with_var:
                for c in range(3):
                    V[p, c] += B[e, c] * s2[k, c]
                    C[p, c] += max(A[e, c] * A[e, c] - B[e, c], 0.0) * s2[k, c]
        ns = n_support[p]
        if ns > 0:
            indirect[p, 0], indirect[p, 1], indirect[p, 2] = acc0 / ns, acc1 / ns, acc2 / ns
        heuristic[p] = h


@numba.njit(cache=True, parallel=True)
def _group_rows(group_ptr, members, start, length, col, A, B, B_lum, n_support,
                out_start, out_len, out_col, out_a, out_b, out_bl, out_ns):
    """Per group: its member rows' entries merged by column, A, B, B_lum and N_s summed.

    Sums go into a dense scratch over the group's column range, in a fixed
    order (members in order, then their entries), and are written out in
    column order. Group g writes from out_start[g] into a slot sized by the
    sum of its members' lengths (the unused rest stays empty, as in
    :func:`aggregate_pixels`).
    """
    for g in numba.prange(len(group_ptr) - 1):
        lo, hi = np.int64(1) << 62, np.int64(-1)
        ns = 0.0
        for i in range(group_ptr[g], group_ptr[g + 1]):
            p = members[i]
            ns += n_support[p]
            if length[p] > 0:
                lo = min(lo, col[start[p]])
                hi = max(hi, col[start[p] + length[p] - 1])  # rows are sorted by column
        out_ns[g] = ns
        if hi < lo:
            out_len[g] = 0
            continue
        span = hi - lo + 1
        acc = np.zeros((span, 7))
        seen = np.zeros(span, np.bool_)
        for i in range(group_ptr[g], group_ptr[g + 1]):
            p = members[i]
            for e in range(start[p], start[p] + length[p]):
                j = col[e] - lo
                seen[j] = True
                for c in range(3):
                    acc[j, c] += A[e, c]
                    acc[j, 3 + c] += B[e, c]
                acc[j, 6] += B_lum[e]
        o = out_start[g]
        for j in range(span):
            if seen[j]:
                out_col[o] = lo + j
                for c in range(3):
                    out_a[o, c] = acc[j, c]
                    out_b[o, c] = acc[j, 3 + c]
                out_bl[o] = acc[j, 6]
                o += 1
        out_len[g] = o - out_start[g]


@numba.njit(cache=True, parallel=True)
def _aggregate_kernel(ray_ptr, disk_idx, weight, rho, supported, rays_per_pixel,
                      fb_ptr, fb_idx, fb_rho, fb_count,
                      out_base, out_col, out_a, out_b, out_bl, out_len, n_support):
    """Per pixel: sum w = rho u and w^2 over its rays' entries, grouped by disk (sorted).

    Pixel j owns rays j*N .. (j+1)*N - 1 (N = rays_per_pixel) and writes its
    unique disks from out_base[j] on (room for the larger of its entries and
    its fallback row); a pixel with no supported ray writes its fallback row instead.
    """
    for j in numba.prange(len(out_len)):
        r0, r1 = j * rays_per_pixel, (j + 1) * rays_per_pixel
        ns = 0
        for r in range(r0, r1):
            ns += supported[r]
        base = out_base[j]
        if ns == 0:
            # fallback: the pixel's own pass-1 estimate, rho_o psi_k averaged over its pass-1 rays
            n_fb = fb_ptr[j + 1] - fb_ptr[j]
            for t in range(n_fb):
                e = fb_ptr[j] + t
                out_col[base + t] = fb_idx[e]
                for c in range(3):
                    out_a[base + t, c] = fb_rho[e, c]
                    out_b[base + t, c] = fb_rho[e, c] ** 2
                y = luminance3(fb_rho[e, 0], fb_rho[e, 1], fb_rho[e, 2])
                out_bl[base + t] = y * y
            out_len[j] = n_fb
            n_support[j] = fb_count[j]
            continue
        n_support[j] = ns
        e0, e1 = ray_ptr[r0], ray_ptr[r1]
        m = e1 - e0
        if m == 0:
            out_len[j] = 0
            continue
        order = np.argsort(disk_idx[e0:e1], kind="mergesort")
        ray_of = np.empty(m, np.int64)
        for r in range(r0, r1):
            for e in range(ray_ptr[r], ray_ptr[r + 1]):
                ray_of[e - e0] = r
        n_out = -1
        last = -1
        for t in range(m):
            e = e0 + order[t]
            k = disk_idx[e]
            if k != last:
                n_out += 1
                last = k
                out_col[base + n_out] = k
                for c in range(3):
                    out_a[base + n_out, c] = 0.0
                    out_b[base + n_out, c] = 0.0
                out_bl[base + n_out] = 0.0
            r = ray_of[order[t]]
            w = (rho[r, 0] * weight[e], rho[r, 1] * weight[e], rho[r, 2] * weight[e])  # w_{p,i,k} = c_{p,i} u_{p,i,k}
            for c in range(3):
                out_a[base + n_out, c] += w[c]
                out_b[base + n_out, c] += w[c] * w[c]
            y = luminance3(w[0], w[1], w[2])
            out_bl[base + n_out] += y * y
        out_len[j] = n_out + 1


def aggregate_pixels(
    ray_ptr: np.ndarray,
    disk_idx: np.ndarray,
    weight: np.ndarray,
    rho: np.ndarray,
    supported: np.ndarray,
    rays_per_pixel: int,
    num_samples: int,
    fallback: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> ReuseMatrices:
    """Reuse matrices of a block of pixels from its rays' CSR weights.

    ray_ptr [R + 1], disk_idx [nnz], weight [nnz] (u_{i,k}): the rays of
    pixel j are rows j*N .. (j+1)*N - 1 (N = rays_per_pixel). rho [R, 3] is
    c_{p,i}; supported [R] bool says which rays count in N_s (a ray that sees
    no surface is supported with value 0). ``fallback`` = (ptr [P+1], sample
    index, rho_o [., 3], pass-1 ray count [P]) of each pixel's own pass-1
    samples, used where no ray is supported (README, Method M6, step 6).
    """
    P = (len(ray_ptr) - 1) // rays_per_pixel
    fb_ptr, fb_idx, fb_rho, fb_count = fallback
    span = np.maximum(np.diff(ray_ptr[::rays_per_pixel]), np.diff(fb_ptr))
    ptr = np.zeros(P + 1, np.int64)
    np.cumsum(span, out=ptr[1:])
    total = int(ptr[-1])
    out_col = np.zeros(total, np.int64)
    out_a, out_b, out_bl = np.zeros((total, 3)), np.zeros((total, 3)), np.zeros(total)
    out_len, n_support = np.zeros(P, np.int64), np.zeros(P)
    _aggregate_kernel(ray_ptr - ray_ptr[0], disk_idx, weight, rho, supported, rays_per_pixel,
                      fb_ptr, fb_idx, fb_rho, fb_count.astype(np.float64),
                      ptr[:-1], out_col, out_a, out_b, out_bl, out_len, n_support)
    return ReuseMatrices(num_samples, ptr[:-1].copy(), out_len, out_col, out_a, out_b, out_bl, n_support)


def _mask_prefixes(starts: np.ndarray, lengths: np.ndarray, total: int) -> np.ndarray:
    """[total] bool: True on [starts[j], starts[j] + lengths[j]) for every j."""
    delta = np.zeros(total + 1, np.int64)
    np.add.at(delta, starts, 1)
    np.add.at(delta, starts + lengths, -1)
    return np.cumsum(delta[:-1]) > 0
