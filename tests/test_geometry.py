"""Laplacian, spectrum, gradients and descriptors against closed forms."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh

from ncpkit import Shape, ShapeError
from ncpkit.geometry import (
    eigendecomposition,
    gradient_operators,
    hks,
    hks_times,
    laplacian_and_mass,
    spectral_projection,
    tangent_frames,
    wks,
    wks_energies,
)
from ncpkit.geometry import laplacian as lap_mod


def _sphere(sub=3, radius=1.0):
    m = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
    return Shape(m.vertices, m.faces, name=f"sphere{sub}")


def _bumpy(sub=3, seed=0):
    """A sphere with smooth random bumps: no symmetry, so a simple spectrum."""
    m = trimesh.creation.icosphere(subdivisions=sub)
    v = np.asarray(m.vertices)
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(3, 3))
    r = 1 + 0.15 * np.sin(v @ c[0] * 2) + 0.1 * np.cos(v @ c[1] * 3) + 0.3 * v[:, 0] ** 2
    return Shape(v * r[:, None], m.faces, name="bumpy")


def _plane(nx=20, ny=15, seed=0):
    """A flat, slightly jittered triangulated grid, randomly rotated in 3D."""
    x, y = np.meshgrid(np.linspace(0, 2, nx), np.linspace(0, 1.5, ny))
    rng = np.random.default_rng(seed)
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    pts[:, :2] += rng.uniform(-0.02, 0.02, size=(x.size, 2))
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                            np.stack([a, d, c], -1).reshape(-1, 3)])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Shape(pts @ q.T, faces, name="plane"), q


def _random_rotation(seed=0):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


# ---------------------------------------------------------------------- Laplacian
def test_laplacian_is_psd_symmetric_with_zero_row_sums():
    s = _bumpy(3)
    L, mass = laplacian_and_mass(s)
    assert sp.isspmatrix_csr(L) or isinstance(L, sp.csr_array)
    assert L.shape == (s.n_vertices, s.n_vertices)
    assert abs(L - L.T).max() < 1e-12
    np.testing.assert_allclose(np.asarray(L.sum(axis=1)).ravel(), 0, atol=1e-10)
    assert np.all(L.diagonal() > 0)
    assert mass.shape == (s.n_vertices,) and np.all(mass > 0)
    np.testing.assert_allclose(mass.sum(), s.area, rtol=1e-6)
    x = np.random.default_rng(0).normal(size=s.n_vertices)
    assert x @ (L @ x) > 0


def test_laplacian_memo_returns_independent_copies():
    s = _sphere(2)
    L1, m1 = laplacian_and_mass(s)
    m1[:] = -1
    L1.data[:] = 0
    L2, m2 = laplacian_and_mass(s)
    assert np.all(m2 > 0) and abs(L2).sum() > 0


def test_point_cloud_laplacian_and_errors():
    m = trimesh.creation.icosphere(3)
    cloud = Shape(m.vertices, None, name="cloud")
    L, mass = laplacian_and_mass(cloud)
    np.testing.assert_allclose(mass.sum(), 4 * np.pi, rtol=0.05)
    np.testing.assert_allclose(np.asarray(L.sum(axis=1)).ravel(), 0, atol=1e-8)
    # Shape.area of a cloud goes through laplacian_and_mass
    np.testing.assert_allclose(cloud.area, mass.sum())
    tiny = Shape(np.random.default_rng(0).normal(size=(10, 3)), None, name="tiny")
    with pytest.raises(ShapeError, match="tiny"):
        laplacian_and_mass(tiny)


# ---------------------------------------------------------------------- spectrum
def test_sphere_spectrum_matches_spherical_harmonics():
    s = _sphere(4)  # 2562 vertices
    L, mass = laplacian_and_mass(s)
    evals, evecs = eigendecomposition(L, mass, 25)
    expected = np.concatenate([[l * (l + 1)] * (2 * l + 1) for l in range(5)])
    assert evals[0] == pytest.approx(0, abs=1e-8)
    np.testing.assert_allclose(evals[1:], expected[1:], rtol=0.01)
    assert np.all(np.diff(evals) >= -1e-10)
    np.testing.assert_allclose(evecs.T @ (mass[:, None] * evecs), np.eye(25), atol=1e-9)
    # the first eigenvector is constant 1/sqrt(area), positive by the sign convention
    np.testing.assert_allclose(evecs[:, 0], 1 / np.sqrt(mass.sum()), rtol=1e-6)


def test_eigen_scale_covariance_and_determinism():
    s = _bumpy(3)
    L, mass = laplacian_and_mass(s)
    ev, phi = eigendecomposition(L, mass, 20)
    ev2, phi2 = eigendecomposition(L, mass, 20)
    # evals[0] is ~1e-15: equal up to the last bits (a threaded BLAS may reorder sums)
    np.testing.assert_allclose(ev, ev2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(phi, phi2, atol=1e-10)
    big = s.with_vertices(3.0 * s.vertices)
    Lb, mb = laplacian_and_mass(big)
    evb, phib = eigendecomposition(Lb, mb, 20)
    # scaling lengths by 3 divides eigenvalues by 9 and eigenvectors by 3
    np.testing.assert_allclose(evb[1:], ev[1:] / 9, rtol=1e-6)
    np.testing.assert_allclose(phib, phi / 3, atol=1e-6)
    # sign convention: the largest-|.| entry of each column is positive
    idx = np.argmax(np.abs(phi), axis=0)
    assert np.all(phi[idx, np.arange(20)] > 0)


def test_eigsh_agrees_with_dense_and_fallback(monkeypatch):
    s = _bumpy(3)  # 642 vertices: above the dense threshold
    L, mass = laplacian_and_mass(s)
    ev, phi = eigendecomposition(L, mass, 12)
    ev_d, phi_d = lap_mod._finalize(*lap_mod._dense_eigh(L, mass, 12), mass)
    np.testing.assert_allclose(ev, ev_d, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(phi, phi_d, atol=1e-6)

    def broken(*a, **k):
        raise RuntimeError("factor is exactly singular")

    monkeypatch.setattr(lap_mod, "_shift_invert", broken)
    with pytest.warns(RuntimeWarning, match="falling back"):
        ev_f, phi_f = eigendecomposition(L, mass, 12)
    np.testing.assert_allclose(ev_f, ev, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(phi_f, phi, atol=1e-6)
    # large shapes fall back to LOBPCG instead of the dense solver
    monkeypatch.setattr(lap_mod, "_DENSE_FALLBACK_MAX_N", 0)
    with pytest.warns(RuntimeWarning, match="falling back"):
        ev_l, phi_l = eigendecomposition(L, mass, 12)
    np.testing.assert_allclose(ev_l, ev, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(phi_l, phi, atol=1e-5)


def test_eigendecomposition_errors():
    s = _sphere(1)
    L, mass = laplacian_and_mass(s)
    with pytest.raises(ValueError, match="k < n"):
        eigendecomposition(L, mass, s.n_vertices)
    with pytest.raises(ValueError, match="mass"):
        eigendecomposition(L, np.zeros_like(mass), 3)
    with pytest.raises(ValueError, match="shape"):
        eigendecomposition(L, mass[:-1], 3)
    # small n takes the dense path and still gives the same conventions
    ev, phi = eigendecomposition(L, mass, s.n_vertices - 1)
    np.testing.assert_allclose(phi.T @ (mass[:, None] * phi), np.eye(len(ev)), atol=1e-9)


def test_spectral_projection_inverts_the_basis():
    s = _bumpy(2)
    L, mass = laplacian_and_mass(s)
    ev, phi = eigendecomposition(L, mass, 15)
    proj = spectral_projection(phi, mass)
    assert proj.shape == (15, s.n_vertices)
    np.testing.assert_allclose(proj @ phi, np.eye(15), atol=1e-10)
    coefs = np.random.default_rng(1).normal(size=15)
    np.testing.assert_allclose(proj @ (phi @ coefs), coefs, atol=1e-10)
    with pytest.raises(ValueError):
        spectral_projection(phi, mass[:-1])


# ---------------------------------------------------------------------- gradients
def test_frames_are_orthonormal_and_normals_outward():
    s = _sphere(3)
    fr = tangent_frames(s)
    assert fr.shape == (s.n_vertices, 3, 3)
    gram = np.einsum("nij,nkj->nik", fr, fr)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(fr), 1, atol=1e-12)  # right-handed
    radial = s.vertices / np.linalg.norm(s.vertices, axis=1)[:, None]
    assert np.einsum("ni,ni->n", fr[:, 2], radial).min() > 0.999
    cloud = Shape(s.vertices, None, name="cloud")
    frc = tangent_frames(cloud)
    assert np.einsum("ni,ni->n", frc[:, 2], radial).min() > 0.99
    with pytest.raises(ShapeError, match="normals"):
        tangent_frames(s, normals=np.zeros((3, 3)))


def test_gradient_of_linear_function_on_plane_is_exact():
    s, q = _plane()
    a = np.array([0.4, -1.3, 2.0])
    fr = tangent_frames(s)
    gx, gy = gradient_operators(s, fr)
    f = s.vertices @ a
    np.testing.assert_allclose(gx @ f, fr[:, 0] @ a, atol=1e-4 * np.linalg.norm(a))
    np.testing.assert_allclose(gy @ f, fr[:, 1] @ a, atol=1e-4 * np.linalg.norm(a))
    # constants have zero gradient
    np.testing.assert_allclose(np.asarray(gx.sum(axis=1)).ravel(), 0, atol=1e-8)


@pytest.mark.parametrize("cloud", [False, True])
def test_gradient_on_sphere_matches_tangent_projection(cloud):
    s = _sphere(4)
    if cloud:
        s = Shape(s.vertices, None, name="cloud")
    a = np.array([0.3, -1.2, 0.7])
    fr = tangent_frames(s)
    gx, gy = gradient_operators(s, fr)
    f = s.vertices @ a
    err = np.hypot(gx @ f - fr[:, 0] @ a, gy @ f - fr[:, 1] @ a) / np.linalg.norm(a)
    assert err.max() < (0.03 if cloud else 0.015)
    assert np.median(err) < 0.002
    if cloud:
        return  # kNN ties on the icosphere make neighbourhoods rotation-dependent
    # a rotated copy gives the same gradient magnitudes
    R = _random_rotation(3)
    sr = s.with_vertices(s.vertices @ R.T)
    frr = tangent_frames(sr)
    gxr, gyr = gradient_operators(sr, frr)
    fr_ = sr.vertices @ (R @ a)
    np.testing.assert_allclose(np.hypot(gxr @ fr_, gyr @ fr_), np.hypot(gx @ f, gy @ f),
                               atol=1e-6)


def test_gradient_frames_shape_error():
    s = _sphere(1)
    with pytest.raises(ShapeError, match="frames"):
        gradient_operators(s, np.zeros((2, 3, 3)))


# ---------------------------------------------------------------------- descriptors
def test_hks_on_sphere_matches_closed_form():
    # On a sphere, sum over the (2l+1) harmonics of degree l of phi^2 is (2l+1)/(4 pi)
    # at every point, so HKS is constant: sum_l (2l+1)/(4 pi) exp(-l(l+1) t).
    s = _sphere(4)
    L, mass = laplacian_and_mass(s)
    ev, phi = eigendecomposition(L, mass, 16)  # l = 0..3, complete eigenspaces
    t = np.array([0.05, 0.2, 1.0])
    h = hks(ev, phi, times=t, scaled=False)
    ls = np.arange(1, 4)
    expected = ((2 * ls + 1)[None, :] / (4 * np.pi) * np.exp(-np.outer(t, ls * (ls + 1)))).sum(1)
    np.testing.assert_allclose(h, np.broadcast_to(expected, h.shape), rtol=0.02)
    hs = hks(ev, phi, times=t, scaled=True)
    np.testing.assert_allclose(hs.std(axis=0) / hs.mean(axis=0), 0, atol=0.02)


def test_hks_wks_invariant_to_rotation_and_permutation():
    s = _bumpy(3, seed=2)
    n = s.n_vertices
    rng = np.random.default_rng(0)
    perm = rng.permutation(n)  # new vertex i is old vertex perm[i]
    inv = np.argsort(perm)
    R = _random_rotation(5)
    faces = inv[s.faces][rng.permutation(s.n_faces)]
    s2 = Shape(s.vertices[perm] @ R.T + 0.3, faces, name="copy")
    k = 30
    d = []
    for shape in (s, s2):
        L, mass = laplacian_and_mass(shape)
        ev, phi = eigendecomposition(L, mass, k)
        d.append((hks(ev, phi, n_times=16), wks(ev, phi, n_energies=16)))
    np.testing.assert_allclose(d[1][0], d[0][0][perm], rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(d[1][1], d[0][1][perm], rtol=1e-6, atol=1e-10)


def test_descriptor_sampling_and_errors():
    ev = np.array([0.0, 1.0, 4.0, 100.0])
    t = hks_times(ev, 5)
    np.testing.assert_allclose([t[0], t[-1]], [4 * np.log(10) / 100, 4 * np.log(10) / 1])
    assert np.allclose(np.diff(np.log(t)), np.diff(np.log(t))[0])
    e, sigma = wks_energies(ev, 10, sigma_factor=7)
    np.testing.assert_allclose([e[0], e[-1]], [0, np.log(100)], atol=1e-12)
    assert sigma == pytest.approx(7 * np.log(100) / 10)
    phi = np.random.default_rng(0).normal(size=(6, 4))
    out = wks(ev, phi, n_energies=10)
    assert out.shape == (6, 10) and np.all(out > 0)
    # the zero eigenvalue is skipped: changing its eigenvector changes nothing
    phi2 = phi.copy()
    phi2[:, 0] = 7
    np.testing.assert_allclose(hks(ev, phi2, n_times=5), hks(ev, phi, n_times=5))
    with pytest.raises(ValueError):
        hks(ev, phi[:, :3])
    with pytest.raises(ValueError):
        hks(np.zeros(4), phi)
    with pytest.raises(ValueError):
        hks(ev, phi, times=[-1.0])
