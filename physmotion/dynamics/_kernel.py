"""A fused float64 kernel for the root residual (forward and its hand-derived adjoint).

Eager PyTorch evaluates ``root_residual`` as ~600 element-wise passes over (bodies x frames)
arrays forward and ~2500 backward, each a separate allocation and a memory round trip; at
T = 2000 that costs 50-70 ms on this 2-core VM (docs/dynamics.md). This module does the same
arithmetic frame by frame in C, everything in registers and on the stack: the forward pass
and, for autograd, the reverse-mode adjoint written out by hand (verified against the torch
paths and by ``torch.autograd.gradcheck`` in tests/test_dynamics.py).

The C source below is compiled once per machine with the system C compiler (``cc``, or
``$CC``) into a cache folder (``$PHYSMOTION_KERNEL_CACHE``, else ``$XDG_CACHE_HOME`` or
``~/.cache``, ``physmotion/``; the file name carries a hash of the source and the flags) and
loaded with ctypes. No Python package is needed. Without a compiler, or with
``PHYSMOTION_NO_KERNEL=1``, ``available()`` is False and physmotion.dynamics.rnea falls back to
its torch implementation (same numbers, slower).

Formulation (one frame; body frames; the RNEA's root row with the contacts folded in):

* forward recursion, root first: w_k = r_k^T w_p + u_k, alpha_k = r_k^T alpha_p + u'_k +
  w_k x u_k, a_k = r_k^T (a_p + alpha_p x o_k + w_p x (w_p x o_k)) (classical acceleration
  of joint k's origin; root: a_0 = v_lin' + w_0 x v_lin + g R_0^T e_z, gravity as an upward
  acceleration of the base);
* each body's rate of momentum about its origin: f = m a + alpha x h + w x (w x h),
  n = I_o alpha + w x I_o w + h x a, with h = m c and I_o = I_c + m ([c]x [c]x^T) (inputs);
* contact i on ankle A: its force in A's frame, phi_i = (R_0 r_.. r_A)^T f_i (rotated down
  the chain), is subtracted: f_A -= phi_i, n_A -= c_i x phi_i;
* backward recursion, deepest first: f_p += r_k f_k, n_p += r_k n_k + o_k x r_k f_k. The
  root's (f_0, n_0) is the wrench.

Frames are split over ``torch.get_num_threads()`` Python threads (ctypes releases the GIL).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

Tensor = torch.Tensor

_SOURCE = r"""
#include <stdint.h>
#include <string.h>

#define NB 24
#define NC 8
#define MAXD 24

static inline void cross(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}
static inline void cross_acc(const double *a, const double *b, double *c) { /* c += a x b */
    c[0] += a[1] * b[2] - a[2] * b[1];
    c[1] += a[2] * b[0] - a[0] * b[2];
    c[2] += a[0] * b[1] - a[1] * b[0];
}
static inline void mv(const double *m, const double *x, double *y) { /* y = m x */
    y[0] = m[0] * x[0] + m[1] * x[1] + m[2] * x[2];
    y[1] = m[3] * x[0] + m[4] * x[1] + m[5] * x[2];
    y[2] = m[6] * x[0] + m[7] * x[1] + m[8] * x[2];
}
static inline void mv_acc(const double *m, const double *x, double *y) { /* y += m x */
    y[0] += m[0] * x[0] + m[1] * x[1] + m[2] * x[2];
    y[1] += m[3] * x[0] + m[4] * x[1] + m[5] * x[2];
    y[2] += m[6] * x[0] + m[7] * x[1] + m[8] * x[2];
}
static inline void mtv(const double *m, const double *x, double *y) { /* y = m^T x */
    y[0] = m[0] * x[0] + m[3] * x[1] + m[6] * x[2];
    y[1] = m[1] * x[0] + m[4] * x[1] + m[7] * x[2];
    y[2] = m[2] * x[0] + m[5] * x[1] + m[8] * x[2];
}
static inline void mtv_acc(const double *m, const double *x, double *y) { /* y += m^T x */
    y[0] += m[0] * x[0] + m[3] * x[1] + m[6] * x[2];
    y[1] += m[1] * x[0] + m[4] * x[1] + m[7] * x[2];
    y[2] += m[2] * x[0] + m[5] * x[1] + m[8] * x[2];
}
static inline void outer_acc(const double *x, const double *y, double *m) { /* m += x y^T */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) m[3 * i + j] += x[i] * y[j];
}

/* physmotion.dynamics.spatial.quat_to_matrix: (w, x, y, z) -> row-major R */
static inline void quat_rot(const double *q, double *r) {
    double w = q[0], x = q[1], y = q[2], z = q[3];
    double x2 = x + x, y2 = y + y, z2 = z + z;
    double xx = x * x2, yy = y * y2, zz = z * z2, xy = x * y2, xz = x * z2, yz = y * z2;
    double wx = w * x2, wy = w * y2, wz = w * z2;
    r[0] = 1.0 - yy - zz; r[1] = xy - wz; r[2] = xz + wy;
    r[3] = xy + wz; r[4] = 1.0 - xx - zz; r[5] = yz - wx;
    r[6] = xz - wy; r[7] = yz + wx; r[8] = 1.0 - xx - yy;
}
/* qb = sum_ij rb_ij dR_ij/dq (overwrites qb) */
static inline void quat_rot_adj(const double *q, const double *b, double *qb) {
    double w = q[0], x = q[1], y = q[2], z = q[3];
    qb[0] = 2.0 * (-z * b[1] + y * b[2] + z * b[3] - x * b[5] - y * b[6] + x * b[7]);
    qb[1] = 2.0 * (y * b[1] + z * b[2] + y * b[3] - 2.0 * x * b[4] - w * b[5] + z * b[6]
                   + w * b[7] - 2.0 * x * b[8]);
    qb[2] = 2.0 * (-2.0 * y * b[0] + x * b[1] + w * b[2] + x * b[3] + z * b[5] - w * b[6]
                   + z * b[7] - 2.0 * y * b[8]);
    qb[3] = 2.0 * (-2.0 * z * b[0] - w * b[1] + x * b[2] + w * b[3] - 2.0 * z * b[4] + y * b[5]
                   + x * b[6] + y * b[7]);
}

typedef struct {
    const int64_t *parent;   /* (24) */
    const int64_t *ankle;    /* (8) */
    const int64_t *chain;    /* (8, MAXD) joints from the root's child down to the ankle */
    const int64_t *chain_n;  /* (8) */
    const double *mass;   /* (24) */
    const double *h;      /* (24, 3) m c */
    const double *io;     /* (24, 9) inertia about the body origin */
    const double *off;    /* (24, 3) */
    const double *cp;     /* (8, 3) */
    double g;
} Model;

typedef struct {
    double r[NB][9], w[NB][3], al[NB][3], ac[NB][3], f[NB][3], n[NB][3];
    double y[NC][MAXD + 1][3]; /* contact forces rotated down their chains */
} Frame;

static void forward(const Model *md, const double *rq, const double *lq, const double *v,
                    const double *a, const double *fc, Frame *s) {
    quat_rot(rq, s->r[0]);
    for (int k = 1; k < NB; k++) quat_rot(lq + 4 * (k - 1), s->r[k]);
    const double *r0 = s->r[0];
    memcpy(s->w[0], v + 3, 3 * sizeof(double));
    memcpy(s->al[0], a + 3, 3 * sizeof(double));
    cross(v + 3, v, s->ac[0]);
    for (int j = 0; j < 3; j++) s->ac[0][j] += a[j] + md->g * r0[6 + j];
    for (int k = 1; k < NB; k++) {
        int p = (int)md->parent[k];
        const double *r = s->r[k], *o = md->off + 3 * k;
        const double *u = v + 6 + 3 * (k - 1), *ud = a + 6 + 3 * (k - 1);
        double t1[3], b[3];
        mtv(r, s->w[p], s->w[k]);
        for (int j = 0; j < 3; j++) s->w[k][j] += u[j];
        mtv(r, s->al[p], s->al[k]);
        for (int j = 0; j < 3; j++) s->al[k][j] += ud[j];
        cross_acc(s->w[k], u, s->al[k]);
        cross(s->w[p], o, t1);
        cross(s->al[p], o, b);
        cross_acc(s->w[p], t1, b);
        for (int j = 0; j < 3; j++) b[j] += s->ac[p][j];
        mtv(r, b, s->ac[k]);
    }
    for (int k = 0; k < NB; k++) {
        double m = md->mass[k];
        const double *h = md->h + 3 * k, *io = md->io + 9 * k;
        const double *w = s->w[k], *al = s->al[k], *ac = s->ac[k];
        double t1[3], l[3];
        double *f = s->f[k], *n = s->n[k];
        cross(al, h, f);
        cross(w, h, t1);
        cross_acc(w, t1, f);
        for (int j = 0; j < 3; j++) f[j] += m * ac[j];
        mv(io, w, l);
        mv(io, al, n);
        cross_acc(w, l, n);
        cross_acc(h, ac, n);
    }
    if (fc) {
        for (int i = 0; i < NC; i++) {
            int an = (int)md->ankle[i], nd = (int)md->chain_n[i];
            mtv(r0, fc + 3 * i, s->y[i][0]);
            for (int d = 0; d < nd; d++)
                mtv(s->r[md->chain[MAXD * i + d]], s->y[i][d], s->y[i][d + 1]);
            const double *phi = s->y[i][nd];
            double t1[3];
            cross(md->cp + 3 * i, phi, t1);
            for (int j = 0; j < 3; j++) {
                s->f[an][j] -= phi[j];
                s->n[an][j] -= t1[j];
            }
        }
    }
    for (int k = NB - 1; k > 0; k--) {
        int p = (int)md->parent[k];
        const double *r = s->r[k], *o = md->off + 3 * k;
        double phi[3];
        mv(r, s->f[k], phi);
        mv_acc(r, s->n[k], s->n[p]);
        cross_acc(o, phi, s->n[p]);
        for (int j = 0; j < 3; j++) s->f[p][j] += phi[j];
    }
}

void rr_forward(const Model *md, int64_t t0, int64_t t1, const double *rq, const double *lq,
                const double *v, const double *a, const double *fc, double *out) {
    Frame s;
    for (int64_t t = t0; t < t1; t++) {
        forward(md, rq + 4 * t, lq + 92 * t, v + 75 * t, a + 75 * t, fc ? fc + 24 * t : 0, &s);
        memcpy(out + 6 * t, s.f[0], 3 * sizeof(double));
        memcpy(out + 6 * t + 3, s.n[0], 3 * sizeof(double));
    }
}

/* Adjoint: given the upstream gradient gw (T, 6), write the gradients of the per-frame inputs
   (rqb, lqb, vb, ab, fcb; fcb may be NULL) and add those of the model's parameters
   (mb, hb, iob, offb, cpb) summed over frames t0 .. t1. */
void rr_backward(const Model *md, int64_t t0, int64_t t1, const double *rq, const double *lq,
                 const double *v, const double *a, const double *fc, const double *gw,
                 double *rqb, double *lqb, double *vb, double *ab, double *fcb,
                 double *mb, double *hb, double *iob, double *offb, double *cpb) {
    Frame s;
    double fb[NB][3], nb[NB][3], wb[NB][3], alb[NB][3], acb[NB][3], rb[NB][9];
    for (int64_t t = t0; t < t1; t++) {
        const double *vt = v + 75 * t, *at = a + 75 * t, *fct = fc ? fc + 24 * t : 0;
        const double *lqt = lq + 92 * t;
        double *vbt = vb + 75 * t, *abt = ab + 75 * t;
        forward(md, rq + 4 * t, lqt, vt, at, fct, &s);
        memset(rb, 0, sizeof(rb));
        memset(wb, 0, sizeof(wb));
        memset(alb, 0, sizeof(alb));
        memset(acb, 0, sizeof(acb));
        memcpy(fb[0], gw + 6 * t, 3 * sizeof(double));
        memcpy(nb[0], gw + 6 * t + 3, 3 * sizeof(double));
        /* backward recursion, reversed: root first */
        for (int k = 1; k < NB; k++) {
            int p = (int)md->parent[k];
            const double *r = s.r[k], *o = md->off + 3 * k;
            double phi[3], phib[3];
            mv(r, s.f[k], phi);
            mtv(r, nb[p], nb[k]);
            cross(nb[p], o, phib);
            for (int j = 0; j < 3; j++) phib[j] += fb[p][j];
            cross_acc(phi, nb[p], offb + 3 * k);
            mtv(r, phib, fb[k]);
            outer_acc(phib, s.f[k], rb[k]);
            outer_acc(nb[p], s.n[k], rb[k]);
        }
        if (fct) {
            for (int i = 0; i < NC; i++) {
                int an = (int)md->ankle[i], nd = (int)md->chain_n[i];
                const double *c = md->cp + 3 * i, *phi = s.y[i][nd];
                double yb[MAXD + 1][3], t1[3];
                cross(nb[an], c, t1);
                for (int j = 0; j < 3; j++) yb[nd][j] = -fb[an][j] - t1[j];
                cross(phi, nb[an], t1);
                for (int j = 0; j < 3; j++) cpb[3 * i + j] -= t1[j];
                for (int d = nd - 1; d >= 0; d--) {
                    const int64_t jt = md->chain[MAXD * i + d];
                    mv(s.r[jt], yb[d + 1], yb[d]);
                    outer_acc(s.y[i][d], yb[d + 1], rb[jt]);
                }
                mv(s.r[0], yb[0], fcb + 24 * t + 3 * i);
                outer_acc(fct + 3 * i, yb[0], rb[0]);
            }
        }
        /* body wrenches */
        for (int k = 0; k < NB; k++) {
            double m = md->mass[k];
            const double *h = md->h + 3 * k, *io = md->io + 9 * k;
            const double *w = s.w[k], *al = s.al[k], *ac = s.ac[k], *f_b = fb[k], *n_b = nb[k];
            double sv[3], sb[3], l[3], lb[3];
            double *hbk = hb + 3 * k, *iobk = iob + 9 * k;
            for (int j = 0; j < 3; j++) acb[k][j] += m * f_b[j];
            cross_acc(n_b, h, acb[k]);
            mb[k] += f_b[0] * ac[0] + f_b[1] * ac[1] + f_b[2] * ac[2];
            cross_acc(h, f_b, alb[k]);
            mtv_acc(io, n_b, alb[k]);
            outer_acc(n_b, al, iobk);
            cross(w, h, sv);
            cross(f_b, w, sb);
            cross_acc(f_b, al, hbk);
            cross_acc(sb, w, hbk);
            cross_acc(ac, n_b, hbk);
            cross_acc(sv, f_b, wb[k]);
            cross_acc(h, sb, wb[k]);
            mv(io, w, l);
            cross_acc(l, n_b, wb[k]);
            cross(n_b, w, lb);
            mtv_acc(io, lb, wb[k]);
            outer_acc(lb, w, iobk);
        }
        /* forward recursion, reversed: deepest first */
        for (int k = NB - 1; k > 0; k--) {
            int p = (int)md->parent[k];
            const double *r = s.r[k], *o = md->off + 3 * k;
            const double *u = vt + 6 + 3 * (k - 1);
            double *ub = vbt + 6 + 3 * (k - 1), *udb = abt + 6 + 3 * (k - 1);
            double sv[3], b[3], bb[3], sb[3];
            cross(s.w[p], o, sv);
            cross(s.al[p], o, b);
            cross_acc(s.w[p], sv, b);
            for (int j = 0; j < 3; j++) b[j] += s.ac[p][j];
            mv(r, acb[k], bb);
            outer_acc(b, acb[k], rb[k]);
            for (int j = 0; j < 3; j++) acb[p][j] += bb[j];
            cross_acc(o, bb, alb[p]);
            cross_acc(bb, s.al[p], offb + 3 * k);
            cross_acc(sv, bb, wb[p]);
            cross(bb, s.w[p], sb);
            cross_acc(o, sb, wb[p]);
            cross_acc(sb, s.w[p], offb + 3 * k);
            mv_acc(r, alb[k], alb[p]);
            outer_acc(s.al[p], alb[k], rb[k]);
            for (int j = 0; j < 3; j++) udb[j] = alb[k][j];
            cross_acc(u, alb[k], wb[k]);
            cross(alb[k], s.w[k], ub);
            mv_acc(r, wb[k], wb[p]);
            outer_acc(s.w[p], wb[k], rb[k]);
            for (int j = 0; j < 3; j++) ub[j] += wb[k][j];
        }
        /* root */
        for (int j = 0; j < 3; j++) {
            abt[j] = acb[0][j];
            abt[3 + j] = alb[0][j];
            rb[0][6 + j] += md->g * acb[0][j];
        }
        cross(acb[0], vt + 3, vbt);                 /* v_lin: acb x w0 */
        cross(vt, acb[0], vbt + 3);                 /* w0: v_lin x acb + wb */
        for (int j = 0; j < 3; j++) vbt[3 + j] += wb[0][j];
        quat_rot_adj(rq + 4 * t, rb[0], rqb + 4 * t);
        for (int k = 1; k < NB; k++)
            quat_rot_adj(lqt + 4 * (k - 1), rb[k], lqb + 92 * t + 4 * (k - 1));
    }
}
"""

_MAXD = 24
_FLAGS = ["-O3", "-fPIC", "-shared", "-fno-math-errno"]


class _Model(ctypes.Structure):
    _fields_ = [
        ("parent", ctypes.c_void_p),
        ("ankle", ctypes.c_void_p),
        ("chain", ctypes.c_void_p),
        ("chain_n", ctypes.c_void_p),
        ("mass", ctypes.c_void_p),
        ("h", ctypes.c_void_p),
        ("io", ctypes.c_void_p),
        ("off", ctypes.c_void_p),
        ("cp", ctypes.c_void_p),
        ("g", ctypes.c_double),
    ]


_LIB: ctypes.CDLL | None = None
_LIB_ERROR: str | None = None
_LOCK = threading.Lock()


def _cache_dir() -> Path:
    env = os.environ.get("PHYSMOTION_KERNEL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "physmotion"


def _compile() -> ctypes.CDLL:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler (cc, gcc or $CC) found")
    key = hashlib.sha256((_SOURCE + " ".join(_FLAGS) + sys.platform).encode()).hexdigest()[:16]
    folder = _cache_dir()
    lib = folder / f"root_residual_{key}.so"
    if not lib.exists():
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            src = Path(tmp) / "root_residual.c"
            src.write_text(_SOURCE)
            out = Path(tmp) / lib.name
            proc = subprocess.run(
                [cc, *_FLAGS, str(src), "-o", str(out)], capture_output=True, text=True
            )
            if proc.returncode != 0:
                raise RuntimeError(f"compiling the kernel failed: {proc.stderr.strip()[:2000]}")
            os.replace(out, lib)  # atomic: concurrent processes see a whole file or none
    dll = ctypes.CDLL(str(lib))
    ptr, lng = ctypes.c_void_p, ctypes.c_int64
    dll.rr_forward.argtypes = [ctypes.POINTER(_Model), lng, lng, ptr, ptr, ptr, ptr, ptr, ptr]
    dll.rr_forward.restype = None
    dll.rr_backward.argtypes = [ctypes.POINTER(_Model), lng, lng] + [ptr] * 16
    dll.rr_backward.restype = None
    return dll


def _lib() -> ctypes.CDLL | None:
    global _LIB, _LIB_ERROR
    if _LIB is None and _LIB_ERROR is None:
        with _LOCK:
            if _LIB is None and _LIB_ERROR is None:
                if os.environ.get("PHYSMOTION_NO_KERNEL"):
                    _LIB_ERROR = "disabled by PHYSMOTION_NO_KERNEL"
                else:
                    try:
                        _LIB = _compile()
                    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
                        _LIB_ERROR = str(exc)
    return _LIB


def available() -> bool:
    """Whether the compiled kernel could be built and loaded (compiles on first call)."""
    return _lib() is not None


def unavailable_reason() -> str | None:
    """Why ``available()`` is False (None when it is True)."""
    _lib()
    return _LIB_ERROR


# --- the tree, as the kernel wants it --------------------------------------------------------


def _tree(parents: tuple[int, ...], ankles: tuple[int, ...]) -> dict[str, np.ndarray]:
    chain = np.zeros((len(ankles), _MAXD), dtype=np.int64)
    chain_n = np.zeros(len(ankles), dtype=np.int64)
    for i, an in enumerate(ankles):
        path = []
        j = an
        while j > 0:
            path.append(j)
            j = parents[j]
        path.reverse()  # the root's child first, the ankle last
        chain[i, : len(path)] = path
        chain_n[i] = len(path)
    return {
        "parent": np.asarray(parents, dtype=np.int64),
        "ankle": np.asarray(ankles, dtype=np.int64),
        "chain": chain,
        "chain_n": chain_n,
    }


def _ptr(x: np.ndarray | None) -> int | None:
    return None if x is None else x.ctypes.data


def _np(x: Tensor) -> np.ndarray:
    return x.detach().to(torch.float64).contiguous().numpy()


_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0


def _run_split(fn, t: int, threads: int) -> None:
    """Call ``fn(t0, t1)`` over [0, t) in ``threads`` contiguous pieces, in parallel."""
    global _POOL, _POOL_SIZE
    threads = max(1, min(threads, t // 64 or 1))
    if threads == 1:
        fn(0, t)
        return
    if _POOL is None or _POOL_SIZE < threads:
        _POOL = ThreadPoolExecutor(max_workers=threads)
        _POOL_SIZE = threads
    bounds = np.linspace(0, t, threads + 1).astype(np.int64)
    futures = [_POOL.submit(fn, int(bounds[i]), int(bounds[i + 1])) for i in range(threads)]
    for f in futures:
        f.result()


class _ModelArrays:
    """The model's arrays (kept alive while the kernel runs) and the ctypes struct."""

    def __init__(self, tree: dict[str, np.ndarray], params: list[np.ndarray], gravity: float):
        self.keep = [*tree.values(), *params]
        mass, h, io, off, cp = params
        self.struct = _Model(
            tree["parent"].ctypes.data,
            tree["ankle"].ctypes.data,
            tree["chain"].ctypes.data,
            tree["chain_n"].ctypes.data,
            mass.ctypes.data,
            h.ctypes.data,
            io.ctypes.data,
            off.ctypes.data,
            cp.ctypes.data,
            float(gravity),
        )


class _RootWrench(torch.autograd.Function):
    @staticmethod
    def forward(ctx, tree, gravity, root_quat, local_quat, v, a, forces, mass, h, io, off, cp):
        lib = _lib()
        assert lib is not None
        t = root_quat.shape[0]
        ins = [_np(x) for x in (root_quat, local_quat, v, a)]
        fc = None if forces is None else _np(forces)
        params = [_np(x) for x in (mass, h, io, off, cp)]
        model = _ModelArrays(tree, params, gravity)
        out = np.empty((t, 6))
        ref = ctypes.byref(model.struct)

        def run(t0: int, t1: int) -> None:
            lib.rr_forward(ref, t0, t1, *(_ptr(x) for x in ins), _ptr(fc), _ptr(out))

        _run_split(run, t, torch.get_num_threads())
        # the tensors, so that autograd checks they are not modified in place before backward
        ctx.save_for_backward(root_quat, local_quat, v, a, forces)
        ctx.model = model
        return torch.from_numpy(out)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        lib = _lib()
        assert lib is not None
        saved = ctx.saved_tensors
        ins = [_np(x) for x in saved[:4]]
        fc = None if saved[4] is None else _np(saved[4])
        model = ctx.model
        t = ins[0].shape[0]
        gw = _np(grad)
        rqb, lqb = np.empty_like(ins[0]), np.empty_like(ins[1])
        vb, ab = np.empty_like(ins[2]), np.empty_like(ins[3])
        fcb = None if fc is None else np.empty_like(fc)
        threads = max(1, min(torch.get_num_threads(), t // 64 or 1))
        acc = [[np.zeros_like(p) for p in model.keep[4:]] for _ in range(threads)]
        ref = ctypes.byref(model.struct)
        lock = threading.Lock()
        free = list(range(threads))

        def run(t0: int, t1: int) -> None:
            with lock:
                slot = free.pop()
            lib.rr_backward(
                ref, t0, t1, *(_ptr(x) for x in ins), _ptr(fc), _ptr(gw),
                _ptr(rqb), _ptr(lqb), _ptr(vb), _ptr(ab), _ptr(fcb),
                *(_ptr(x) for x in acc[slot]),
            )  # fmt: skip

        _run_split(run, t, threads)
        body_grads = [sum(parts) for parts in zip(*acc, strict=True)]
        grads = [torch.from_numpy(x) for x in (rqb, lqb, vb, ab)]
        f_grad = None if fcb is None else torch.from_numpy(fcb)
        return (None, None, *grads, f_grad, *(torch.from_numpy(g) for g in body_grads))


def root_wrench(
    parents: tuple[int, ...],
    ankles: tuple[int, ...],
    root_quat: Tensor,
    local_quat: Tensor,
    v: Tensor,
    a: Tensor,
    forces: Tensor | None,
    mass: Tensor,
    com: Tensor,
    inertia: Tensor,
    offsets: Tensor,
    contact_offsets: Tensor,
    gravity: float,
) -> Tensor:
    """(T, 6) root wrench [force, torque] (root frame) of eq. 3, differentiable.

    The kernel computes in float64; float32 inputs are cast (differentiably) and the result
    cast back to their dtype. The body's mass parameters enter through h = m c and the
    inertia about the body origin I_o = I_c + m (|c|^2 1 - c c^T), formed here with torch (so
    autograd carries their gradients on to mass, com and inertia). Needs ``available()``.
    """
    key = (parents, ankles)
    tree = _TREES.get(key)
    if tree is None:
        tree = _TREES[key] = _tree(parents, ankles)
    out_dtype = v.dtype
    dt = torch.float64
    root_quat, local_quat, v, a = (x.to(dt) for x in (root_quat, local_quat, v, a))
    forces = None if forces is None else forces.to(dt)
    mass, com, inertia = mass.to(dt), com.to(dt), inertia.to(dt)
    h = mass[:, None] * com
    eye = torch.eye(3, dtype=dt)
    io = inertia + mass[:, None, None] * (
        (com * com).sum(-1)[:, None, None] * eye - com[:, :, None] * com[:, None, :]
    )
    return _RootWrench.apply(
        tree,
        float(gravity),
        root_quat,
        local_quat,
        v,
        a,
        forces,
        mass,
        h,
        io.reshape(-1, 9),
        offsets.to(dt),
        contact_offsets.to(dt),
    ).to(out_dtype)


_TREES: dict[tuple, dict[str, np.ndarray]] = {}
