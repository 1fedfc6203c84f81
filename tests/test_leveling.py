"""The paper's leveling solver: the properties of docs/design.md ("The method") on random feet."""

import numpy as np
import pytest

from robot import load_robot
from services.leveling import fit_plane, level


def random_feet(rng: np.random.Generator, roughness_m: float = 0.01) -> np.ndarray:
    """Stance feet, displaced as rough ground and a tilted body would displace them."""
    p = load_robot().stance_feet()
    p[:, :2] += rng.uniform(-0.04, 0.04, (6, 2))
    a, b = rng.uniform(-0.6, 0.6, 2)  # up to ~31 deg of pitch/roll
    p[:, 2] = a * p[:, 0] + b * p[:, 1] - rng.uniform(0.05, 0.15) + rng.normal(0, roughness_m, 6)
    return p


@pytest.mark.parametrize("roughness_m", [0.0, 0.01], ids=["coplanar", "rough"])
@pytest.mark.parametrize("seed", range(100))
def test_leveling_properties(seed, roughness_m):
    rng = np.random.default_rng(seed)
    feet = random_feet(rng, roughness_m)
    h = float(rng.uniform(0.05, 0.15))
    L = level(feet, height=h)
    R = L.rotation
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert R[1, 0] == 0.0  # bx has no y part: heading kept
    d0 = np.linalg.norm(feet[:, None] - feet[None], axis=2)
    d1 = np.linalg.norm(L.feet[:, None] - L.feet[None], axis=2)
    assert np.allclose(d0, d1, atol=1e-12)  # a rigid motion
    a, b, c = fit_plane(L.feet)
    # Body parallel to the feet's plane, h above it: exact for coplanar feet; for rough
    # ground nearly (least squares weighs vertical residuals, which the rotation tilts).
    tol = 1e-9 if roughness_m == 0 else 0.01
    assert abs(a) < tol and abs(b) < tol
    assert c == pytest.approx(-h, abs=tol * 0.1)
    assert abs(L.feet[:, 0].sum()) < 1e-12 and abs(L.feet[:, 1].sum()) < 1e-12  # centred
    assert L.feet[:, 2].mean() == pytest.approx(-h, abs=1e-12)


def test_matches_paper_equations_term_by_term():
    feet = random_feet(np.random.default_rng(7))
    L = level(feet, 0.1)
    a, b, c = L.plane
    # eq. 3, written out
    R = np.array([[1, -a * b, -a], [0, a * a + 1, -b], [a, b, 1]]) / np.array(
        [np.sqrt(1 + a * a), np.sqrt((a * b) ** 2 + (a * a + 1) ** 2 + b * b), np.sqrt(a * a + b * b + 1)])
    assert np.allclose(L.rotation, R)
    # eq. 2: p' = R^T p - t
    assert np.allclose(L.feet, (R.T @ feet.T).T - L.translation)
    # eq. 7 tx, ty; tz with the sign that puts the body above the plane
    sx, sy, sz = feet.sum(axis=0)
    assert L.translation[0] == pytest.approx((sx + a * sz) / (6 * np.sqrt(1 + a * a)))
    assert L.translation[2] == pytest.approx(c / np.sqrt(a * a + b * b + 1) + 0.1)


def test_flat_ground_only_recentres():
    feet = load_robot().stance_feet()
    feet[0, 0] += 0.06  # LF swung forward 6 cm
    L = level(feet, 0.1)
    assert np.allclose(L.rotation, np.eye(3))
    assert L.translation[0] == pytest.approx(0.01)  # the body follows by step/6


@pytest.mark.parametrize("feet, message", [
    (np.zeros((5, 3)), "shape"),
    (np.zeros((6, 2)), "shape"),
    ("not numbers", "array of numbers"),
    (np.full((6, 3), np.nan), "NaN"),
    (np.where(np.eye(6, 3, dtype=bool), np.inf, 0.0), "NaN or inf"),
    (np.zeros((6, 3)), "coincident"),
    (np.column_stack([np.linspace(-0.2, 0.2, 6), np.zeros(6), -0.1 * np.ones(6)]), "collinear"),
    (np.column_stack([np.linspace(-0.2, 0.2, 6), np.linspace(-0.1, 0.1, 6), np.zeros(6)]), "collinear"),
], ids=["5-feet", "2-columns", "text", "nan", "inf", "coincident", "collinear-x", "collinear-diagonal"])
def test_degenerate_input_says_what_is_wrong(feet, message):
    with pytest.raises(ValueError, match=message):
        level(feet)


@pytest.mark.parametrize("h", [0.0, -0.1, float("nan"), float("inf")])
def test_bad_height(h):
    with pytest.raises(ValueError, match="height"):
        level(load_robot().stance_feet(), height=h)


@pytest.mark.parametrize("seed", range(20))
def test_a_foot_without_ground_is_left_out_of_the_fit(seed):
    """The plane through the five feet on the ground, as though the sixth were not there;
    the sixth moves with the body."""
    rng = np.random.default_rng(seed)
    feet = random_feet(rng, 0.0)
    hanging = feet.copy()
    leg = int(rng.integers(6))
    hanging[leg, 2] -= 0.05  # searched 5 cm into a hole and found nothing
    on = np.ones(6, dtype=bool)
    on[leg] = False
    L = level(hanging, 0.1, support=on)
    assert np.allclose(L.plane, fit_plane(feet[on]), atol=1e-12)
    assert L.feet[on, 2].mean() == pytest.approx(-0.1, abs=1e-12)
    assert abs(L.feet[on, 0].sum()) < 1e-12 and abs(L.feet[on, 1].sum()) < 1e-12
    assert np.allclose(L.feet, hanging @ L.rotation - L.translation)  # all six moved rigidly
    # The negative control: fitted with the hanging foot, the plane tilts.
    assert not np.allclose(level(hanging, 0.1).plane, L.plane, atol=1e-3)


def test_fewer_than_three_feet_on_the_ground_is_an_error():
    feet = load_robot().stance_feet()
    with pytest.raises(ValueError, match="only 2 feet on the ground"):
        level(feet, 0.1, support=[True, True, False, False, False, False])
    with pytest.raises(ValueError, match="6 booleans"):
        level(feet, 0.1, support=[True] * 5)
