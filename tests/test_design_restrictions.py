"""Restrictions as data (paper eqs. 10-13) and the grouping of weight products (Theorem 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from design.config import Box
from design.errors import SpecificationError
from design.restrictions import check_box_covers, five_bar_restrictions
from design.theorem1 import stacked_restriction, weight_product_groups
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference

P = FiveBarParameters()
TIGHT = Box((2.3, 3.0), (0.2, 1.2))


def random_points(box: Box, n: int, seed: int = 1) -> np.ndarray:
    iv = box.intervals()
    return iv[:, 0] + np.random.default_rng(seed).random((n, 4)) * (iv[:, 1] - iv[:, 0])


def test_paper_bounds_on_the_papers_box_match_the_closed_form():
    r = five_bar_restrictions("paper", P, Box())
    pi2 = 3 * math.pi**2 - 6  # th^2 + th thd + thd^2 - 6 at th = thd = pi
    expected = [[-P.l11 * math.pi, 0.0], [0.0, P.l21 * math.pi],
                [-P.l11 / 6 * pi2, P.l11], [-P.l21, P.l21 / 6 * pi2]]
    assert r.p == 4 and r.n_vertices == 16
    np.testing.assert_allclose(r.bounds, expected, atol=1e-12)


def test_vertex_zero_is_all_lower_bounds_and_bits_read_like_the_paper():
    r = five_bar_restrictions("paper", P, TIGHT)
    vertices = r.vertex_matrices()
    lo, hi = r.bounds[:, 0], r.bounds[:, 1]
    np.testing.assert_array_equal(vertices[0][:, :2], [[lo[0], lo[1]], [lo[2], lo[3]]])
    np.testing.assert_array_equal(vertices[15][:, :2], [[hi[0], hi[1]], [hi[2], hi[3]]])
    # R_{0100}: only z2 at its upper bound
    assert r.vertex_bits(0b0100) == (0, 1, 0, 0)
    np.testing.assert_array_equal(vertices[0b0100][:, :2], [[lo[0], hi[1]], [lo[2], lo[3]]])
    # R1 only: the velocity block is zero (the paper gives no R2, R3)
    assert all(np.all(v[:, 2:] == 0.0) for v in vertices)


@pytest.mark.parametrize("kind", ["paper", "exact"])
@pytest.mark.parametrize("box", [Box(), TIGHT], ids=["paper box", "tight box"])
def test_sector_rewriting_is_exact_inside_the_box(kind, box):
    r = five_bar_restrictions(kind, P, box)
    vertices = np.array(r.vertex_matrices())
    for q in random_points(box, 50):
        w = r.vertex_weights(q)
        assert np.all(w >= -1e-15) and w.sum() == pytest.approx(1.0)
        np.testing.assert_allclose(np.tensordot(w, vertices, axes=1), r.evaluate(q),
                                   atol=1e-14)


def test_exact_factorisation_reproduces_the_active_angle_differences():
    r = five_bar_restrictions("exact", P, Box())
    for q in random_points(Box(), 50):
        th11, th21, d11, d21 = q
        e = np.array([d11 - th11, d21 - th21, 0.0, 0.0])
        lhs = r.evaluate(q) @ e
        rhs = [P.l11 * (math.cos(d11) - math.cos(th11)) - P.l21 * (math.cos(d21) - math.cos(th21)),
               P.l11 * (math.sin(d11) - math.sin(th11)) - P.l21 * (math.sin(d21) - math.sin(th21))]
        np.testing.assert_allclose(lhs, rhs, atol=1e-15)


def test_taylor_restriction_is_the_small_angle_limit_of_the_exact_one():
    taylor = five_bar_restrictions("paper", P, Box())
    exact = five_bar_restrictions("exact", P, Box())
    q = np.array([0.01, 0.02, 0.015, 0.005])
    np.testing.assert_allclose(taylor.evaluate(q), exact.evaluate(q), atol=1e-6)
    q_far = np.array([2.7, 0.4, 2.8, 0.3])  # the paper's posture: the truncation is poor
    assert np.max(np.abs(taylor.evaluate(q_far) - exact.evaluate(q_far))) > 0.05


def test_grouping_has_3_to_the_p_groups_covering_every_pair_once():
    for p in range(5):
        groups = weight_product_groups(p)
        assert len(groups) == 3**p
        pairs = [pair for _, g in groups for pair in g]
        assert len(pairs) == len(set(pairs)) == 4**p
        for _, g in groups:  # in a group each j has exactly one partner i
            js = [j for _, j in g]
            assert len(js) == len(set(js))


def test_pairs_share_a_group_exactly_when_their_weight_products_are_equal():
    p = 3
    rng = np.random.default_rng(3)
    w1 = rng.random(p)
    w = np.stack([1 - w1, w1], axis=1)  # generic weights: equal products only by identity
    bits = [tuple((v >> (p - 1 - k)) & 1 for k in range(p)) for v in range(2**p)]
    product = {(i, j): np.prod([w[k, bits[i][k]] * w[k, bits[j][k]] for k in range(p)])
               for i in range(2**p) for j in range(2**p)}
    groups = weight_product_groups(p)
    for _, g in groups:
        values = [product[pair] for pair in g]
        assert np.ptp(values) < 1e-15
    keys = [product[g[0]] for _, g in groups]
    assert len(set(np.round(keys, 14))) == len(groups)


def test_stacked_restriction_sums_the_group_products():
    r = five_bar_restrictions("paper", P, TIGHT)
    vr = r.vertex_matrices()
    n = np.random.default_rng(0).standard_normal((16, 4, 2))
    n_all = np.concatenate(list(n), axis=1)  # [N_0 ... N_15]
    for _, pairs in weight_product_groups(4)[:10]:
        direct = sum(n[j] @ vr[i] for i, j in pairs)
        np.testing.assert_allclose(n_all @ stacked_restriction(pairs, vr), direct, atol=1e-14)


def test_box_must_contain_the_trajectory_and_the_initial_state():
    ref = CircleReference()
    check_box_covers(TIGHT, P, ref, (2.3, 1.1))  # the soundness test's box is legitimate
    with pytest.raises(SpecificationError, match="does not contain the desired trajectory"):
        check_box_covers(Box((2.3, 2.8), (0.2, 1.2)), P, ref, (2.3, 1.1))  # th11_d up to 2.87
    with pytest.raises(SpecificationError, match=r"initial state th21\(0\) = 1.1"):
        check_box_covers(Box((2.3, 3.0), (0.2, 1.0)), P, ref, (2.3, 1.1))


@pytest.mark.parametrize("interval", [(math.nan, 1.0), (0.0, math.inf), (1.0, 0.5)])
def test_bad_box_intervals_are_clear_errors(interval):
    with pytest.raises(SpecificationError, match="th11"):
        Box(interval, (0.0, 1.0))


def test_given_bounds_are_checked():
    good = tuple(map(tuple, five_bar_restrictions("paper", P, TIGHT).bounds))
    wider = tuple((lo - 0.1, hi + 0.1) for lo, hi in good)
    r = five_bar_restrictions("paper", P, TIGHT, wider)
    np.testing.assert_array_equal(r.bounds, wider)
    with pytest.raises(SpecificationError, match="z3 .* not finite"):
        five_bar_restrictions("paper", P, TIGHT, good[:2] + ((math.nan, 0.0),) + good[3:])
    narrow = ((good[0][0] + 0.01, good[0][1]),) + good[1:]
    with pytest.raises(SpecificationError, match="z1 .* do not contain its range"):
        five_bar_restrictions("paper", P, TIGHT, narrow)
    with pytest.raises(SpecificationError, match="expected 4 pairs"):
        five_bar_restrictions("paper", P, TIGHT, good[:3])
