"""Representation-space helpers: silhouette, linear CKA, cosine similarity, isolated-touch labels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mtnet.manifold import (
    cosine_similarity_matrix,
    isolated_touch_labels,
    linear_cka,
    silhouette,
)


def test_linear_cka_identical_orthogonal_and_scaled():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 8))
    assert linear_cka(x, x) == pytest.approx(1.0)
    q, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    assert linear_cka(x, 3.7 * x @ q) == pytest.approx(1.0)
    assert linear_cka(x, x + 5.0) == pytest.approx(1.0)  # centred: offsets do not matter
    # different widths: an orthogonal embedding into more dimensions
    q2, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    assert linear_cka(x, np.hstack([x, np.zeros((300, 4))]) @ q2) == pytest.approx(1.0)


def test_linear_cka_independent_is_near_zero():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(2000, 5)), rng.normal(size=(2000, 6))
    assert 0.0 <= linear_cka(x, y) < 0.02


def test_linear_cka_gram_and_feature_paths_agree():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(10, 40)), rng.normal(size=(10, 30))  # D > M: Gram path
    xc, yc = x - x.mean(0), y - y.mean(0)
    want = np.linalg.norm(yc.T @ xc) ** 2 / (np.linalg.norm(xc.T @ xc) * np.linalg.norm(yc.T @ yc))
    assert linear_cka(x, y) == pytest.approx(want)
    x, y = rng.normal(size=(50, 3)), rng.normal(size=(50, 2))  # feature path
    kx, ky = (x - x.mean(0)) @ (x - x.mean(0)).T, (y - y.mean(0)) @ (y - y.mean(0)).T
    assert linear_cka(x, y) == pytest.approx(np.sum(kx * ky) / (np.linalg.norm(kx) * np.linalg.norm(ky)))
    assert math.isnan(linear_cka(np.ones((5, 2)), x[:5]))


def test_silhouette_hand_value_and_ignored_label():
    f = np.array([[0.0], [1.0], [10.0], [11.0], [100.0]])
    lab = np.array([0, 0, 1, 1, -1])
    # points 0 and 11: a = 1, b = 10.5; points 1 and 10: a = 1, b = 9.5
    want = (9.5 / 10.5 + 8.5 / 9.5) / 2
    assert silhouette(f, lab) == pytest.approx(want)
    assert silhouette(f, lab, chunk=1) == pytest.approx(want)
    assert math.isnan(silhouette(f[:2], lab[:2]))  # one cluster


def test_silhouette_well_separated_clusters():
    rng = np.random.default_rng(3)
    centres = rng.normal(size=(4, 16)) * 20
    lab = np.repeat(np.arange(4), 50)
    f = centres[lab] + rng.normal(size=(200, 16))
    assert silhouette(f, lab) > 0.8
    assert silhouette(f, rng.permutation(lab)) < 0.1  # random labels
    # cosine: clusters by direction, at very different norms
    dirs = np.eye(16)[:4]
    g = dirs[lab] * rng.uniform(1, 50, size=(200, 1)) + rng.normal(size=(200, 16)) * 0.05
    assert silhouette(g, lab, metric="cosine") > 0.9


def test_cosine_similarity_matrix():
    a = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0, 2.0], [3.0, 0.0]])
    s = cosine_similarity_matrix(a, b)
    np.testing.assert_allclose(s, [[0, 1], [1 / np.sqrt(2), 1 / np.sqrt(2)], [0, 0]])
    np.testing.assert_allclose(np.diag(cosine_similarity_matrix(a)), [1, 1, 0])


def test_isolated_touch_labels():
    c = np.array([[0, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 0]], bool)
    assert isolated_touch_labels(c).tolist() == [-1, 1, -1, 2, 0]
