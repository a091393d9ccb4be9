"""Plant dynamics against independent constructions: Jacobians, Christoffel symbols, energy."""

from __future__ import annotations

import numpy as np
import pytest

from ftclab.sim.plants import forward_kinematics_batch, planar, two_link_tool

TABLE1 = dict(m1=1.0, l1=1.0, lc1=0.5, I1=1 / 12, me=3.0, lce=1.0, Ie=2 / 5, de=0.0, e2=9.81, tool_length=1.0)
RNG = np.random.default_rng(7)


def paper_arm(e1: float = -7 / 12):
    return two_link_tool(e1=e1, **TABLE1)


def random_planar(n: int, rng: np.random.Generator):
    return planar(
        masses=rng.uniform(0.5, 3.0, n), lengths=rng.uniform(0.3, 1.2, n), com=rng.uniform(0.1, 0.6, n),
        inertias=rng.uniform(0.01, 0.5, n), g=9.81,
    )


def plants():
    yield "two_link_tool", paper_arm()
    for n in (1, 2, 3, 5):
        yield f"planar{n}", random_planar(n, np.random.default_rng(n))


@pytest.mark.parametrize("name,plant", list(plants()))
def test_mass_matrix_symmetric_positive_definite(name, plant):
    for _ in range(50):
        q = RNG.uniform(-np.pi, np.pi, plant.n)
        M = plant.mass_matrix(q)
        assert np.allclose(M, M.T, rtol=0, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("name,plant", list(plants()))
def test_mdot_minus_2c_is_skew_symmetric(name, plant):
    # Ṁ by a central difference along q̇: its error is O(ε²) ≈ 1e-12 relative, far below the 1e-7 bound.
    eps = 1e-6
    for _ in range(20):
        q = RNG.uniform(-np.pi, np.pi, plant.n)
        qd = RNG.uniform(-3, 3, plant.n)
        Mdot = (plant.mass_matrix(q + eps * qd) - plant.mass_matrix(q - eps * qd)) / (2 * eps)
        N = Mdot - 2 * plant.coriolis_matrix(q, qd)
        scale = np.abs(Mdot).max() + 1.0
        assert np.abs(N + N.T).max() < 1e-7 * scale
        # The bias is C q̇ + G with the same C.
        h = plant.bias(q, qd)
        assert np.allclose(h - plant.gravity(q), plant.coriolis_matrix(q, qd) @ qd, rtol=1e-12, atol=1e-10)


def _jacobian_mass_matrix(masses, lengths, com, inertias, q):
    """M = Σ m_i Jv_iᵀ Jv_i + I_i Jw_iᵀ Jw_i, built directly from link Jacobians."""
    n = len(q)
    th = np.cumsum(q)
    M = np.zeros((n, n))
    for i in range(n):
        Jv = np.zeros((2, n))
        for k in range(n):  # joint k moves every point beyond it
            if k > i:
                continue
            # position of link i's centre of mass relative to joint k
            p = np.zeros(2)
            for j in range(k, i):
                p += lengths[j] * np.array([np.cos(th[j]), np.sin(th[j])])
            p += com[i] * np.array([np.cos(th[i]), np.sin(th[i])])
            Jv[:, k] = [-p[1], p[0]]
        Jw = np.array([1.0 if k <= i else 0.0 for k in range(n)])
        M += masses[i] * Jv.T @ Jv + inertias[i] * np.outer(Jw, Jw)
    return M


def _potential(masses, lengths, com, g, q):
    th = np.cumsum(q)
    y = 0.0
    V = 0.0
    for i in range(len(q)):
        V += masses[i] * g * (y + com[i] * np.sin(th[i]))
        y += lengths[i] * np.sin(th[i])
    return V


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_planar_matches_jacobians_christoffel_and_potential(n):
    rng = np.random.default_rng(100 + n)
    m, ln, c, inertia = (rng.uniform(0.5, 3, n), rng.uniform(0.3, 1.2, n), rng.uniform(0.1, 0.6, n),
                         rng.uniform(0.01, 0.5, n))
    plant = planar(masses=m, lengths=ln, com=c, inertias=inertia, g=9.81)
    eps = 1e-6
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, n)
        qd = rng.uniform(-3, 3, n)
        M_ref = _jacobian_mass_matrix(m, ln, c, inertia, q)
        assert np.allclose(plant.mass_matrix(q), M_ref, rtol=1e-12, atol=1e-12)
        # Christoffel symbols from finite differences of the independent M (error O(ε²)).
        dM = np.stack([(_jacobian_mass_matrix(m, ln, c, inertia, q + eps * ek)
                        - _jacobian_mass_matrix(m, ln, c, inertia, q - eps * ek)) / (2 * eps)
                       for ek in np.eye(n)])  # dM[k] = ∂M/∂q_k
        # christ[i, j, k] = ½(∂M_ij/∂q_k + ∂M_ik/∂q_j - ∂M_jk/∂q_i)
        christ = 0.5 * (np.transpose(dM, (1, 2, 0)) + np.transpose(dM, (1, 0, 2)) - dM)
        cqd = np.einsum("ijk,j,k->i", christ, qd, qd)
        G_ref = np.array([(_potential(m, ln, c, 9.81, q + eps * ek) - _potential(m, ln, c, 9.81, q - eps * ek))
                          / (2 * eps) for ek in np.eye(n)])
        assert np.allclose(plant.bias(q, qd), cqd + G_ref, rtol=1e-6, atol=1e-6)
        assert np.isclose(plant.potential(q), _potential(m, ln, c, 9.81, q), rtol=1e-12, atol=1e-12)


def test_planar_two_links_equals_two_link_tool_with_rigid_body_gravity():
    # The tool is link 2: mass me, centre of mass lce, inertia Ie; e1 = m1 l1 lc1 - I1 - m1 lc1² = 1/6.
    arm = paper_arm(e1=1.0 * 1.0 * 0.5 - 1 / 12 - 1.0 * 0.25)
    pl = planar(masses=np.array([1.0, 3.0]), lengths=np.array([1.0, 1.0]), com=np.array([0.5, 1.0]),
                inertias=np.array([1 / 12, 2 / 5]), g=9.81)
    for _ in range(50):
        q = RNG.uniform(-np.pi, np.pi, 2)
        qd = RNG.uniform(-5, 5, 2)
        assert np.allclose(arm.mass_matrix(q), pl.mass_matrix(q), rtol=1e-13, atol=1e-13)
        assert np.allclose(arm.bias(q, qd), pl.bias(q, qd), rtol=1e-12, atol=1e-12)
        assert np.allclose(arm.coriolis_matrix(q, qd), pl.coriolis_matrix(q, qd), rtol=1e-12, atol=1e-12)


def test_paper_gravity_differs_from_rigid_body_by_e1():
    # G1 differs by (e1_paper - e1_rigid) e2 cos q1 = (-7/12 - 1/6) 9.81 cos q1; G2 is the same.
    q = np.array([0.3, -0.7])
    d = paper_arm().gravity(q) - paper_arm(e1=1 / 6).gravity(q)
    assert np.allclose(d, [(-7 / 12 - 1 / 6) * 9.81 * np.cos(0.3), 0.0], atol=1e-12)


def test_forward_kinematics_tip_and_batch():
    plant = paper_arm()
    q = np.array([np.pi / 2, -np.pi / 2])
    pts = plant.joint_positions(q)
    assert np.allclose(pts, [[0, 0], [0, 1], [1, 1]], atol=1e-12)
    qs = RNG.uniform(-3, 3, (20, 2))
    batch = forward_kinematics_batch(plant.lengths, qs)
    assert np.allclose(batch[7], plant.joint_positions(qs[7]))
