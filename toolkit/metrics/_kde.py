"""Batched Gaussian kernel density estimates with Scott's bandwidth (those of ``scipy.stats.gaussian_kde``).

The engine below the sample-view metrics: :func:`gaussian_kde_logpdf` serves
the KDE negative log-likelihood (:func:`toolkit.metrics.scores.kde_nll`) and
the highest-density regions of the sample coverage curves
(:func:`toolkit.metrics.calibration.sample_region_coverage`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from toolkit.gaussian import (
    LOG_2PI,
    add_to_diagonal,
    floored_cholesky,
    sample_moments,
    whiten,
)

__all__ = ["KDE_VARIANCE_FLOOR", "KERNEL_BLOCK", "scott_factor", "log_kernel_sums", "gaussian_kde_logpdf",
           "pairwise_sum_first_axis"]

#: Variance (m^2) added to the diagonal of every covariance a kernel density estimate uses,
#: so that samples that coincide (a degenerate cloud) still give a finite density.
KDE_VARIANCE_FLOOR = 1e-10
#: Elements of the kernel matrix computed at once (small enough to stay in the processor's cache).
KERNEL_BLOCK = 65536
#: Samples up to which the kernel matrix is laid out samples first (:func:`_sums_samples_first`): 1.4 times faster
#: for the coverage curves' 16 samples and 17 points, 2.5 times for an ensemble's 5 members, slower from 32 on.
_SAMPLES_FIRST = 16
#: Samples up to which the smallest squared distance of each point is taken down the columns of a transposed copy
#: (the same value: a minimum is exact in any order; 2.7 times faster for rows of 32 samples).
_SHORT_ROWS = 64


def scott_factor(m: int, dim: int = 2) -> float:
    """Scott's bandwidth factor ``m ** (-1 / (dim + 4))`` (that of ``scipy.stats.gaussian_kde``)."""
    return float(m) ** (-1.0 / (dim + 4))


def log_kernel_sums(p0: np.ndarray, p1: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
    """``log sum_j exp(-|p_i - s_j|^2 / 2)`` for whitened points and samples, in cache-sized blocks.

    Parameters
    ----------
    p0, p1 : ndarray, shape (B or 1, k)
        Point coordinates.
    s0, s1 : ndarray, shape (B or 1, m)
        Sample coordinates.

    Returns
    -------
    ndarray, shape (B, k), float64
    """
    batch = max(p0.shape[0], s0.shape[0])
    k, m = p0.shape[1], s0.shape[1]
    out = np.empty((batch, k))
    rows = max(1, KERNEL_BLOCK // max(k * m, 1))
    if m <= _SAMPLES_FIRST:
        return _sums_samples_first(p0, p1, s0, s1, out, rows)
    cols = k if k * m <= KERNEL_BLOCK else max(1, KERNEL_BLOCK // m)
    for b in range(0, batch, rows):
        bp = slice(b, b + rows) if p0.shape[0] > 1 else slice(0, 1)
        bs = slice(b, b + rows) if s0.shape[0] > 1 else slice(0, 1)
        a0, a1 = s0[bs, None, :], s1[bs, None, :]
        for c in range(0, k, cols):
            q = p0[bp, c : c + cols, None] - a0
            np.square(q, out=q)
            t = p1[bp, c : c + cols, None] - a1
            np.square(t, out=t)
            q += t
            if m <= _SHORT_ROWS:  # a min per short row costs a call each: take it down the columns of a copy
                qmin = np.ascontiguousarray(q.reshape(-1, m).T).min(axis=0).reshape(q.shape[:-1] + (1,))
            else:
                qmin = q.min(axis=-1, keepdims=True)
            q -= qmin
            q *= -0.5
            np.exp(q, out=q)
            out[b : b + rows, c : c + cols] = np.log(q.sum(axis=-1, dtype=np.float64)) - 0.5 * qmin[..., 0]
    return out


def _sums_samples_first(p0: np.ndarray, p1: np.ndarray, s0: np.ndarray, s1: np.ndarray, out: np.ndarray,
                        rows: int) -> np.ndarray:
    """:func:`log_kernel_sums` for few samples, the kernel matrix laid out samples first ``(m, rows, k)``.

    Every element is the same float32 operation on the same numbers, and
    each point's minimum and sum run down the first axis as vector
    operations (:func:`pairwise_sum_first_axis`: numpy's own order of the
    sums), instead of one call per point over a short row.
    """
    s0t, s1t = np.ascontiguousarray(s0.T), np.ascontiguousarray(s1.T)  # (m, B or 1)
    for b in range(0, out.shape[0], rows):
        bp = slice(b, b + rows) if p0.shape[0] > 1 else slice(0, 1)
        bs = slice(b, b + rows) if s0.shape[0] > 1 else slice(0, 1)
        q = p0[None, bp, :] - s0t[:, bs, None]  # (m, rows, k)
        np.square(q, out=q)
        t = p1[None, bp, :] - s1t[:, bs, None]
        np.square(t, out=t)
        q += t
        qmin = q.min(axis=0)
        q -= qmin
        q *= -0.5
        np.exp(q, out=q)
        out[b : b + rows] = np.log(pairwise_sum_first_axis(q.astype(np.float64))) - 0.5 * qmin
    return out


def pairwise_sum_first_axis(values: np.ndarray) -> np.ndarray:
    """``values.sum(axis=0)`` of ``(m, ...)`` float64 values, ``m <= 128``, in the order numpy sums a contiguous row.

    numpy adds a contiguous row of ``m`` numbers starting from 0: one after
    the other for ``m < 8``, else into eight partial sums (element ``i`` into
    sum ``i % 8`` up to the last multiple of eight), combined as
    ``((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))``, then the rest one
    after the other. Done here with one vector addition per step, over all
    the rows at once: each result is the one ``np.sum`` gives for that row,
    bit for bit, because every addition is the same.

    Raises
    ------
    ValueError
        For ``m > 128`` (numpy then splits the row in halves).
    """
    m = values.shape[0]
    if m > 128:
        raise ValueError(f"pairwise_sum_first_axis takes at most 128 rows, got {m}")
    if m < 8:
        total = np.zeros(values.shape[1:])
        for i in range(m):
            total += values[i]
        return total
    partial = values[:8].copy()
    i = 8
    while i < m - m % 8:
        partial += values[i : i + 8]
        i += 8
    s0, s1, s2, s3, s4, s5, s6, s7 = partial
    total = ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))
    for j in range(i, m):
        total += values[j]
    return 0.0 + total


def gaussian_kde_logpdf(samples: np.ndarray, points: np.ndarray, *, dtype: Any = np.float64) -> np.ndarray:
    """Log-density of a Gaussian kernel density estimate, batched.

    Equal to ``scipy.stats.gaussian_kde(samples.T).logpdf(points.T)`` for each
    batch element: Gaussian kernels with covariance ``f^2 S`` where ``S`` is
    the unbiased sample covariance and ``f = m^(-1/6)`` Scott's factor;
    :data:`KDE_VARIANCE_FLOOR` is added to the diagonal of ``S``.

    Parameters
    ----------
    samples : ndarray, shape (..., m, 2)
    points : ndarray, shape (..., k, 2)
        Leading dimensions broadcast against those of ``samples``.
    dtype : numpy dtype
        Precision of the kernel matrix (``float32`` halves the time; the
        result is then accurate to about ``1e-4``).

    Returns
    -------
    ndarray, shape (..., k)

    Raises
    ------
    ValueError
        When ``samples`` or ``points`` do not end with a coordinate axis of 2.
    """
    samples = np.asarray(samples, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    if samples.ndim < 2 or samples.shape[-1] != 2 or points.ndim < 2 or points.shape[-1] != 2:
        raise ValueError(f"samples and points must end with (m, 2) and (k, 2), got {samples.shape}, {points.shape}")
    m = samples.shape[-2]
    factor = scott_factor(m)
    centre, cov = sample_moments(samples)  # whiten relative to the cloud's centre: small numbers
    cov = add_to_diagonal(cov, KDE_VARIANCE_FLOOR)
    l11, l21, l22 = floored_cholesky(cov * factor**2)
    f11, f21, f22 = l11[..., None], l21[..., None], l22[..., None]
    s0, s1 = whiten(samples - centre, f11, f21, f22)
    p0, p1 = whiten(points - centre, f11, f21, f22)
    lead = np.broadcast_shapes(s0.shape[:-1], p0.shape[:-1])
    k = p0.shape[-1]

    def flat(a: np.ndarray, width: int) -> np.ndarray:
        if a.shape[:-1] == lead:
            return np.ascontiguousarray(a.reshape(-1, width), dtype=dtype)
        if int(np.prod(a.shape[:-1], dtype=np.int64)) == 1:
            return np.ascontiguousarray(a.reshape(1, width), dtype=dtype)
        return np.ascontiguousarray(np.broadcast_to(a, lead + (width,)).reshape(-1, width), dtype=dtype)

    sums = log_kernel_sums(flat(p0, k), flat(p1, k), flat(s0, m), flat(s1, m))
    if sums.shape[0] == 1 and int(np.prod(lead, dtype=np.int64)) != 1:
        sums = np.broadcast_to(sums, (int(np.prod(lead, dtype=np.int64)), k))
    log_norm = math.log(m) + LOG_2PI + np.log(l11 * l22)
    return sums.reshape(lead + (k,)) - np.broadcast_to(log_norm, lead)[..., None]
