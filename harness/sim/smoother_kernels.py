"""The batched RTS smoother's recursions (:func:`harness.sim.smoother.smooth_channels`) as compiled kernels.

Two calls a run, each over whole arrays: :func:`forward` (the data-independent covariance recursion of each
distinct (jerk, r) channel, every channel's forward filter and, for the channels asked, the log-likelihood of
its innovations) and :func:`backward` (the RTS pass of the channels asked). Imported by ``smooth_channels`` on
its first call, so that commands that fly nothing do not import numba.

The arithmetic is the numpy version's (information-form update ``P+ = (P^-1 + W)^-1``, the state recursion
``x_k = Pf_k (Pp_k^-1 F x_{k-1} + Wz_k)``, the RTS gain ``C_k = Pf_k F^T Pp_{k+1}^-1``, the Woodbury form of the
log-likelihood), on 3x3 matrices written out: the sums are associated differently from numpy's batched
products and its LAPACK inverse (cofactors here), so results agree with the numpy version to round-off
(~1e-13 relative, measured), not bit for bit. Each channel is computed alone, so a channel's numbers do not
depend on which other channels are in the call.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel


@kernel
def _inv3(a, out):
    """``out = a^-1`` for a 3x3 matrix (cofactors over the determinant); returns the determinant."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    d = 1.0 / det
    out[0, 0] = c00 * d
    out[1, 0] = c01 * d
    out[2, 0] = c02 * d
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * d
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * d
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * d
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * d
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * d
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * d
    return det


@kernel
def forward(F, Q, w, Wz, P0, x0, cov, uniq, ll_from, ll_chan, z, seen, r):
    """Covariances, forward states and log-likelihoods.

    F (3, 3); Q (cu, 3, 3), the process noise of each distinct recursion; w, Wz (n, c, 3): information of each
    reading and information times reading; P0 (3, 3) the first prior; x0 (c, 3) the first state's reading;
    cov (c,) the recursion of each channel, uniq (cu,) a channel of each recursion; ll_from: the first step of
    the log-likelihood (< 0: none), ll_chan (c,) bool: the channels whose log-likelihood is wanted; z, seen, r
    (n, c, 3): readings, where they exist, their variances.

    Returns Pf, Ppi (n, cu, 3, 3) (posterior, the prior's inverse), xf (n, c, 3), ll (c,) (NaN where not asked).
    """
    n, c = w.shape[0], w.shape[1]
    cu = Q.shape[0]
    Pf = np.empty((n, cu, 3, 3))
    Ppi = np.empty((n, cu, 3, 3))
    logdet_ratio = np.zeros((n, cu))  # log(det Pp_k / det Pf_k), where a log-likelihood needs it
    need_det = np.zeros(cu, dtype=np.bool_)
    for j in range(c):
        if ll_from >= 0 and ll_chan[j]:
            need_det[cov[j]] = True
    Pp = np.empty((3, 3))
    A = np.empty((3, 3))
    FP = np.empty((3, 3))
    for u in range(cu):
        jw = uniq[u]
        for k in range(n):
            if k == 0:
                for i in range(3):
                    for m in range(3):
                        Pp[i, m] = P0[i, m]
            else:
                Pk = Pf[k - 1, u]
                for i in range(3):
                    for m in range(3):
                        FP[i, m] = F[i, 0] * Pk[0, m] + F[i, 1] * Pk[1, m] + F[i, 2] * Pk[2, m]
                for i in range(3):
                    for m in range(3):
                        Pp[i, m] = FP[i, 0] * F[m, 0] + FP[i, 1] * F[m, 1] + FP[i, 2] * F[m, 2] + Q[u, i, m]
            det_p = _inv3(Pp, Ppi[k, u])
            for i in range(3):
                for m in range(3):
                    A[i, m] = Ppi[k, u, i, m]
                A[i, i] += w[k, jw, i]
            det_a = _inv3(A, Pf[k, u])  # det Pf = 1 / det A
            if need_det[u] and k >= ll_from:
                logdet_ratio[k, u] = math.log(det_p * det_a)
    xf = np.empty((n, c, 3))
    ll = np.full(c, np.nan)
    b = np.empty(3)
    xp = np.empty(3)
    e = np.empty(3)
    We = np.empty(3)
    for j in range(c):
        u = cov[j]
        want = ll_from >= 0 and ll_chan[j]
        acc = 0.0
        for i in range(3):
            xp[i] = x0[j, i]
        for k in range(n):
            if k:
                xk = xf[k - 1, j]
                for i in range(3):
                    xp[i] = F[i, 0] * xk[0] + F[i, 1] * xk[1] + F[i, 2] * xk[2]
            Pi = Ppi[k, u]
            for i in range(3):
                b[i] = Pi[i, 0] * xp[0] + Pi[i, 1] * xp[1] + Pi[i, 2] * xp[2] + Wz[k, j, i]
            Pk = Pf[k, u]
            for i in range(3):
                xf[k, j, i] = Pk[i, 0] * b[0] + Pk[i, 1] * b[1] + Pk[i, 2] * b[2]
            if want and k >= ll_from:
                # -1/2 (log det S + y' S^-1 y), S = H Pp H' + R: by the determinant lemma and Woodbury
                quad = 0.0
                logr = 0.0
                for i in range(3):
                    if seen[k, j, i]:
                        e[i] = z[k, j, i] - xp[i]
                        logr += math.log(r[k, j, i])
                    else:
                        e[i] = 0.0
                    We[i] = w[k, j, i] * e[i]
                    quad += We[i] * e[i]
                for i in range(3):
                    quad -= We[i] * (Pk[i, 0] * We[0] + Pk[i, 1] * We[1] + Pk[i, 2] * We[2])
                acc += logr + logdet_ratio[k, u] + quad
        if want:
            ll[j] = -0.5 * acc
    return Pf, Ppi, xf, ll


@kernel
def backward(F, Pf, Ppi, xf, cov, oc):
    """RTS pass of channels ``oc``: ``xs_k = xf_k + C_k (xs_{k+1} - F xf_k)``, ``C_k = Pf_k F^T Pp_{k+1}^-1``.

    Returns xs (n, len(oc), 3).
    """
    n = xf.shape[0]
    no = oc.shape[0]
    xs = np.empty((n, no, 3))
    PFT = np.empty((3, 3))
    C = np.empty((3, 3))
    d = np.empty(3)
    for o in range(no):
        j = oc[o]
        u = cov[j]
        for i in range(3):
            xs[n - 1, o, i] = xf[n - 1, j, i]
        for k in range(n - 2, -1, -1):
            Pk = Pf[k, u]
            Pi = Ppi[k + 1, u]
            for i in range(3):
                for m in range(3):
                    PFT[i, m] = Pk[i, 0] * F[m, 0] + Pk[i, 1] * F[m, 1] + Pk[i, 2] * F[m, 2]
            for i in range(3):
                for m in range(3):
                    C[i, m] = PFT[i, 0] * Pi[0, m] + PFT[i, 1] * Pi[1, m] + PFT[i, 2] * Pi[2, m]
            xk = xf[k, j]
            for i in range(3):
                d[i] = xs[k + 1, o, i] - (F[i, 0] * xk[0] + F[i, 1] * xk[1] + F[i, 2] * xk[2])
            for i in range(3):
                xs[k, o, i] = xk[i] + C[i, 0] * d[0] + C[i, 1] * d[1] + C[i, 2] * d[2]
    return xs
