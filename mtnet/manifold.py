"""Representation-space analysis: silhouette, linear CKA, cosine similarity, isolated-touch labels.

Pure numpy/scipy.

* :func:`silhouette` -- mean silhouette coefficient (Rousseeuw 1987),
  euclidean distance by default, ``metric="cosine"`` for cosine distance
  ``1 - cos``. Samples with a negative label (the ``-1`` "no isolated touch"
  label of :func:`isolated_touch_labels`) are left out by default.
* :func:`linear_cka` -- linear centred kernel alignment (Kornblith et al.
  2019): ``||Yc^T Xc||_F^2 / (||Xc^T Xc||_F ||Yc^T Yc||_F)`` with
  column-centred ``Xc, Yc``.
* :func:`cosine_similarity_matrix` -- all pairwise cosine similarities.
* :func:`isolated_touch_labels` -- per-frame label: the index of the only
  sensor in contact, else -1.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.distance import cdist

__all__ = ["cosine_similarity_matrix", "isolated_touch_labels", "linear_cka", "silhouette"]


def silhouette(features, labels, metric: str = "euclidean", ignore_negative: bool = True, chunk: int = 1024) -> float:
    """Mean silhouette coefficient of ``features (M, D)`` clustered by ``labels (M,)``.

    For sample ``i`` in cluster ``A``: ``a(i)`` = mean distance to the *other*
    members of ``A``; ``b(i)`` = smallest mean distance to the members of any
    other cluster; ``s(i) = (b - a) / max(a, b)`` (0 when ``a == b == 0``).
    A sample alone in its cluster gets ``s(i) = 0`` (the scikit-learn
    convention). The result is the mean of ``s(i)`` over all kept samples.

    ``metric``: ``"euclidean"`` (default) or ``"cosine"`` (``1 - cosine
    similarity``; a zero feature vector is at distance 1 from everything).
    ``ignore_negative``: drop samples whose label is < 0 first (default True).
    Returns NaN unless there are at least 2 clusters and more samples than
    clusters (where the coefficient is undefined). Distances are computed
    ``chunk`` rows at a time, so memory is O(chunk * M), not O(M^2).
    """
    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels).ravel()
    if x.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"features must be (M, D) with M = len(labels); got {x.shape} and {y.shape}")
    if metric not in ("euclidean", "cosine"):
        raise ValueError("metric must be 'euclidean' or 'cosine'")
    if ignore_negative:
        keep = y >= 0
        x, y = x[keep], y[keep]
    classes, inv = np.unique(y, return_inverse=True)
    k, m = classes.size, y.size
    if k < 2 or m <= k:
        return math.nan
    if metric == "cosine":
        n = np.linalg.norm(x, axis=1, keepdims=True)
        x = np.divide(x, n, out=np.zeros_like(x), where=n > 0)
    onehot = np.zeros((m, k))
    onehot[np.arange(m), inv] = 1.0
    size = onehot.sum(0)
    s = np.zeros(m)
    for start in range(0, m, chunk):
        stop = min(m, start + chunk)
        if metric == "euclidean":
            dist = cdist(x[start:stop], x, "euclidean")
        else:
            dist = np.clip(1.0 - x[start:stop] @ x.T, 0.0, 2.0)
        sums = dist @ onehot  # (chunk, k): total distance to each cluster
        own = inv[start:stop]
        rows = np.arange(stop - start)
        own_size = size[own]
        a = np.where(own_size > 1, sums[rows, own] / np.maximum(own_size - 1, 1), 0.0)
        means = sums / size
        means[rows, own] = np.inf
        b = means.min(axis=1)
        den = np.maximum(a, b)
        si = np.where(den > 0, (b - a) / np.where(den > 0, den, 1.0), 0.0)
        s[start:stop] = np.where(own_size > 1, si, 0.0)
    return float(s.mean())


def linear_cka(x, y) -> float:
    """Linear CKA of ``X (M, D1)`` and ``Y (M, D2)`` (Kornblith et al. 2019).

    Columns are centred, then ``CKA = ||Yc^T Xc||_F^2 / (||Xc^T Xc||_F ||Yc^T Yc||_F)``,
    equal to HSIC with linear kernels normalised. In [0, 1]; invariant to
    orthogonal transforms and isotropic scaling of either input. Computed in
    feature space or via the ``M x M`` Gram matrices, whichever is cheaper.
    NaN when either input has zero variance.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"linear_cka needs (M, D1) and (M, D2) with the same M; got {x.shape}, {y.shape}")
    x = x - x.mean(axis=0)
    y = y - y.mean(axis=0)
    m, d1, d2 = x.shape[0], x.shape[1], y.shape[1]
    if m * m * (d1 + d2) < m * (d1 + d2) ** 2:
        kx, ky = x @ x.T, y @ y.T
        hsic, nx, ny = np.sum(kx * ky), np.linalg.norm(kx), np.linalg.norm(ky)
    else:
        hsic = np.linalg.norm(y.T @ x) ** 2
        nx, ny = np.linalg.norm(x.T @ x), np.linalg.norm(y.T @ y)
    if nx <= 0 or ny <= 0:
        return math.nan
    return float(hsic / (nx * ny))


def cosine_similarity_matrix(a, b=None) -> np.ndarray:
    """``(M, D)`` and ``(K, D)`` -> ``(M, K)`` cosine similarities of all row pairs.

    ``b`` defaults to ``a``. A zero row has similarity 0 with everything
    (including itself).
    """
    a = np.asarray(a, dtype=np.float64)
    b = a if b is None else np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"need (M, D) and (K, D); got {a.shape}, {b.shape}")
    na = np.linalg.norm(a, axis=1, keepdims=True)
    nb = np.linalg.norm(b, axis=1, keepdims=True)
    an = np.divide(a, na, out=np.zeros_like(a), where=na > 0)
    bn = np.divide(b, nb, out=np.zeros_like(b), where=nb > 0)
    return np.clip(an @ bn.T, -1.0, 1.0)


def isolated_touch_labels(contact) -> np.ndarray:
    """``(T, S)`` bool contact -> ``(T,)`` int64: the sensor index where exactly one sensor is in contact, else -1."""
    c = np.asarray(contact).astype(bool)
    if c.ndim != 2:
        raise ValueError(f"contact must be (T, S), got {c.shape}")
    one = c.sum(axis=1) == 1
    return np.where(one, np.argmax(c, axis=1), -1).astype(np.int64)
