"""Control law: beta and eta on batches [statefeedback, section 3.1]."""

import numpy as np

from pyidapbc.control import beta, matching_residual_gperp
from pyidapbc.control import eta as matching_residual_eta


def test_matching_residuals() -> None:
    rng = np.random.default_rng(4)
    n_samples = 20
    f = rng.normal(size=(n_samples, 3))
    f_d = rng.normal(size=(n_samples, 3))
    # electromechanical plant: g = (0, 0, 1/R), g_perp = [[1,0,0],[0,1,0]]
    g = np.array([0.0, 0.0, 2.0])
    g_perp = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    r = matching_residual_gperp(g_perp, f, f_d)
    np.testing.assert_allclose(r, np.sum((f - f_d)[:, :2] ** 2, axis=1), rtol=1e-14)
    eta = matching_residual_eta(g, f, f_d)
    np.testing.assert_allclose(eta[:, :2], (f_d - f)[:, :2], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(eta[:, 2], 0.0, atol=1e-14)
    # state-dependent g: ||eta||^2 = ||g_perp (f - f_d)||^2 for orthonormal g_perp
    G = rng.normal(size=(n_samples, 3, 1))
    Gp = np.stack([np.linalg.svd(Gk.T)[2][1:] for Gk in G])  # (N, 2, 3) rows ⟂ g
    np.testing.assert_allclose(np.einsum("nij,njk->nik", Gp, G), 0.0, atol=1e-13)
    eta = matching_residual_eta(G, f, f_d)
    np.testing.assert_allclose(
        np.sum(eta**2, axis=1), matching_residual_gperp(Gp, f, f_d), rtol=1e-12
    )
    # closed loop f + g u with u = g^+ (f_d - f) equals f_d - eta  [eq. statefeedback]
    u = np.einsum("nij,nj->ni", np.linalg.pinv(G), f_d - f)
    np.testing.assert_allclose(f + np.einsum("nij,nj->ni", G, u), f_d - eta, atol=1e-12)


def test_beta_reconstructs_f_d_in_the_actuated_directions() -> None:
    rng = np.random.default_rng(11)
    g = rng.normal(size=(6, 4, 2))
    f, f_d = rng.normal(size=(6, 4)), rng.normal(size=(6, 4))
    u = beta(g, f, f_d)
    closed = f + np.einsum("nij,nj->ni", g, u)
    np.testing.assert_allclose(closed, f_d - matching_residual_eta(g, f, f_d), atol=1e-12)
    # eta is orthogonal to the range of g
    np.testing.assert_allclose(np.einsum("nij,ni->nj", g, matching_residual_eta(g, f, f_d)), 0,
                               atol=1e-12)
