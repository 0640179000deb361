"""Tests of ncpkit.nn: ShapeTensors, DiffusionNet and augmentation."""

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

torch = pytest.importorskip("torch")

from ncpkit import Shape  # noqa: E402
from ncpkit.nn import (DiffusionNet, LearnedTimeDiffusion, ShapeBatch, ShapeTensors,  # noqa: E402
                       SpatialGradientFeatures, augment, random_rotation, sparse_mm,
                       take_rows, torch_threads)
from ncpkit.nn.tensors import SparseOperator  # noqa: E402


# ---------------------------------------------------------------------- fixtures
def bumpy_sphere(subdivisions=3, seed=0, name="bumpy"):
    """An icosphere pushed by a smooth random radial function: no symmetries, so the
    spectrum has no repeated eigenvalues."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    u = np.asarray(m.vertices)
    rng = np.random.RandomState(seed)
    dirs = rng.randn(6, 3)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = 1.0 + 0.25 * np.tanh(3 * (u @ dirs.T - 0.3)).clip(0).sum(1) + 0.1 * u[:, 0]
    return Shape(u * r[:, None] * np.array([1.0, 0.8, 0.6]), np.asarray(m.faces), name=name)


def operators(shape, k=32):
    """Operators from ncpkit.geometry (compute_operators when available)."""
    import ncpkit.geometry as geo

    if hasattr(geo, "compute_operators"):
        return geo.compute_operators(shape, k=k, gradients=True)
    from ncpkit.geometry.gradients import gradient_operators, tangent_frames
    L, mass = geo.laplacian_and_mass(shape)
    evals, evecs = geo.eigendecomposition(L, mass, k)
    frames = tangent_frames(shape)
    gx, gy = gradient_operators(shape, frames)
    return SimpleNamespace(mass=mass, L=L, evals=evals, evecs=evecs,
                           evecs_trans=(evecs * mass[:, None]).T, grad_x=gx, grad_y=gy,
                           frames=frames)


@pytest.fixture(scope="module")
def bumpy():
    s = bumpy_sphere(3)
    return s, operators(s)


@pytest.fixture(scope="module")
def st(bumpy):
    s, ops = bumpy
    return ShapeTensors.from_operators(ops, s)


def small_net(**kw):
    kw.setdefault("random_state", 0)
    return DiffusionNet(**{"in_channels": 3, "out_channels": 16, "width": 32, "n_blocks": 2,
                           **kw})


def hks_torch(st, n=8):
    t = torch.logspace(-1, 0.5, n, dtype=st.dtype)  # low modes only: converged
    return (st.evecs ** 2) @ torch.exp(-st.evals[:, None] * t[None, :])


# ---------------------------------------------------------------------- ShapeTensors
def test_shape_tensors_fields(bumpy, st):
    s, ops = bumpy
    n = s.n_vertices
    assert st.n_vertices == n and st.k == 32 and st.dtype == torch.float32
    assert st.grad_x.matrix.layout == torch.sparse_csr
    assert torch.allclose(st.evecs_trans, (st.evecs * st.mass[:, None]).T, atol=1e-5)
    # M-orthonormal basis: Phi^T M Phi = I
    assert torch.allclose(st.evecs_trans @ st.evecs, torch.eye(32), atol=1e-4)
    x = torch.randn(n, 5)
    g = sparse_mm(st.grad_xy, x)
    gx = torch.as_tensor(ops.grad_x @ x.numpy().astype(float), dtype=torch.float32)
    gy = torch.as_tensor(ops.grad_y @ x.numpy().astype(float), dtype=torch.float32)
    assert torch.allclose(g[:n], gx, atol=1e-4) and torch.allclose(g[n:], gy, atol=1e-4)
    st64 = st.to("cpu", torch.float64)
    assert st64.evecs.dtype == torch.float64 and st64.grad_x.matrix.dtype == torch.float64
    assert st.to("cpu") is st
    small = ShapeTensors.from_operators(ops, s, k=8)
    assert small.k == 8 and small.evecs.shape == (n, 8)


def test_shape_tensors_errors_name_the_field(bumpy):
    s, ops = bumpy
    bad = SimpleNamespace(**{**vars(ops)}) if isinstance(ops, SimpleNamespace) else \
        SimpleNamespace(mass=ops.mass, evals=ops.evals, evecs=ops.evecs,
                        evecs_trans=ops.evecs_trans, grad_x=ops.grad_x, grad_y=ops.grad_y)
    bad.mass = ops.mass[:-1]
    with pytest.raises(ValueError, match="'bumpy'.*mass"):
        ShapeTensors.from_operators(bad, s)
    bad.mass = ops.mass
    bad.evecs = ops.evecs[:-3]
    with pytest.raises(ValueError, match="evecs"):
        ShapeTensors.from_operators(bad, s)
    bad.evecs = ops.evecs
    bad.grad_x = sp.eye(5, format="csr")
    with pytest.raises(ValueError, match="grad_x"):
        ShapeTensors.from_operators(bad, s)
    with pytest.raises(ValueError, match="k must"):
        ShapeTensors.from_operators(ops, s, k=1000)


def test_sparse_mm_gradient_is_transpose_product():
    rng = np.random.RandomState(0)
    A = sp.random(30, 20, density=0.2, random_state=rng, format="csr")
    At = torch.as_tensor(A.toarray())
    csr = At.to_sparse_csr()
    op = SparseOperator.from_csr(csr)
    x = torch.randn(20, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: sparse_mm(op, v), (x,))
    y = sparse_mm(op, x)
    assert torch.allclose(y, At @ x)



def test_take_rows_gradient_is_the_gathers_and_repeats_exactly():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(50, 8, generator=g, dtype=torch.float64, requires_grad=True)
    idx = torch.randint(0, 5, (400, 3), generator=g)  # each row named about 240 times
    w = torch.randn(400, 3, 8, generator=g, dtype=torch.float64)
    np.testing.assert_array_equal(take_rows(x, idx).detach(), x[idx].detach())
    assert torch.autograd.gradcheck(lambda v: take_rows(v, idx), (x,))
    grads = []
    with torch_threads(2):
        for _ in range(3):
            x.grad = None
            (take_rows(x.float(), idx) * w.float()).sum().backward()
            grads.append(x.grad.clone())
    assert all(torch.equal(grads[0], gr) for gr in grads[1:])


# ---------------------------------------------------------------------- layers
def test_diffusion_of_an_eigenvector_is_exponential_decay(st):
    layer = LearnedTimeDiffusion(3)
    t = torch.tensor([0.0, 0.05, 0.5])
    with torch.no_grad():
        layer.diffusion_time.copy_(t)
    j = 5
    x = st.evecs[:, j:j + 1].repeat(1, 3)
    out = layer(x, st)
    expected = st.evecs[:, j:j + 1] * torch.exp(-st.evals[j] * t.clamp_min(1e-8))[None, :]
    assert torch.allclose(out, expected, atol=1e-4)
    # time is clamped non-negative in place, as in the reference implementation
    with torch.no_grad():
        layer.diffusion_time.fill_(-1.0)
    layer(x, st)
    assert (layer.diffusion_time >= 0).all()


@pytest.mark.parametrize("rotations", [True, False])
def test_gradient_features_are_frame_invariant(rotations):
    torch.manual_seed(0)
    layer = SpatialGradientFeatures(8, with_gradient_rotations=rotations)
    gx, gy = torch.randn(50, 8), torch.randn(50, 8)
    theta = torch.rand(50, 1) * 6.28  # one rotation of the tangent frame per vertex
    rx = torch.cos(theta) * gx - torch.sin(theta) * gy
    ry = torch.sin(theta) * gx + torch.cos(theta) * gy
    assert torch.allclose(layer(gx, gy), layer(rx, ry), atol=1e-5)
    # ... but not invariant to a reflection of the frame when rotations are learned
    if rotations:
        assert not torch.allclose(layer(gx, gy), layer(gx, -gy), atol=1e-3)


# ---------------------------------------------------------------------- network
def test_output_shapes_and_global_mean(st):
    net = small_net()
    out = net(None, st)
    assert out.shape == (st.n_vertices, 16) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    g = small_net(outputs_at="global_mean")(None, st)
    assert g.shape == (16,)
    assert torch.allclose(g, (st.mass[:, None] * out).sum(0) / st.mass.sum(), atol=1e-5)
    with pytest.raises(ValueError, match="input features must have shape"):
        net(torch.zeros(st.n_vertices, 4), st)
    with pytest.raises(ValueError, match="outputs_at"):
        DiffusionNet(outputs_at="faces")


def test_supplement_defaults():
    net = DiffusionNet()
    assert (net.in_channels, net.out_channels, net.width, net.n_blocks) == (3, 128, 128, 4)
    assert not any(isinstance(m, torch.nn.Dropout) for m in net.modules())
    assert any(isinstance(m, torch.nn.Dropout) for m in DiffusionNet(dropout=True).modules())


def test_seeded_init_is_reproducible_and_leaves_global_rng_alone():
    torch.manual_seed(123)
    before = torch.rand(3)
    torch.manual_seed(123)
    a = small_net(random_state=7)
    b = small_net(random_state=7)
    after = torch.rand(3)
    assert torch.equal(before, after)  # the global generator did not move
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    c = small_net(random_state=8)
    assert not torch.equal(a.first_lin.weight, c.first_lin.weight)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(small_net(random_state=g1).last_lin.weight,
                       small_net(random_state=g2).last_lin.weight)


def test_forward_many_equals_single_forwards(st):
    s2 = bumpy_sphere(2, seed=1, name="small")
    st2 = ShapeTensors.from_operators(operators(s2), s2)
    net = small_net(init_time=0.01)
    items = [(None, st), (hks_torch(st2)[:, :3], st2), (None, st2)]
    many = net.forward_many(items)
    for (x, t), out in zip(items, many):
        assert torch.allclose(out, net(x, t), atol=1e-5)
    batch = ShapeBatch([t for _, t in items])
    again = net.forward_many(items, batch=batch)
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(many, again))  # float32
    with pytest.raises(ValueError, match="batch must hold"):
        net.forward_many(items[:2], batch=batch)


def test_gradients_reach_every_parameter(st):
    net = small_net(init_time=0.01)
    net(None, st).pow(2).mean().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_permutation_equivariance(bumpy, st):
    """Permuting the vertices of a mesh permutes its features (operators recomputed)."""
    s, _ = bumpy
    perm = np.random.RandomState(1).permutation(s.n_vertices)
    inv = np.argsort(perm)
    s_p = Shape(s.vertices[perm], inv[s.faces], name="permuted")
    st_p = ShapeTensors.from_operators(operators(s_p), s_p)
    net = small_net(init_time=0.02)
    with torch.no_grad():
        f, f_p = net(None, st), net(None, st_p)
    assert torch.allclose(f_p, f[perm], atol=1e-3 * f.abs().max())


def test_rotation_behaviour(bumpy, st):
    """xyz input: not rotation invariant (documented); intrinsic (HKS) input: invariant."""
    s, _ = bumpy
    R = random_rotation(0, dtype=torch.float64).numpy()
    s_r = Shape(s.vertices @ R.T, s.faces, name="rotated")
    st_r = ShapeTensors.from_operators(operators(s_r), s_r)
    with torch.no_grad():
        net = small_net(init_time=0.02)
        f, f_r = net(None, st), net(None, st_r)
        rel = (f - f_r).norm() / f.norm()
        assert rel > 0.05  # xyz features change under rotation
        net_h = small_net(in_channels=8, init_time=0.02)
        h, h_r = net_h(hks_torch(st), st), net_h(hks_torch(st_r), st_r)
        assert (h - h_r).norm() / h.norm() < 1e-3


def test_discretisation_agnostic():
    """Features of a coarse and a fine mesh of the same surface agree at shared points."""
    from scipy.spatial import cKDTree

    coarse, fine = bumpy_sphere(3, name="coarse"), bumpy_sphere(4, name="fine")
    # same surface, same deformation: coarse vertices are (up to round-off) fine vertices
    d, idx = cKDTree(fine.vertices).query(coarse.vertices)
    assert d.max() < 1e-9
    st_c = ShapeTensors.from_operators(operators(coarse), coarse)
    st_f = ShapeTensors.from_operators(operators(fine), fine)
    perm = torch.as_tensor(np.random.RandomState(0).permutation(len(idx)))
    idx = torch.as_tensor(idx)

    def ratio(a, b):  # discrepancy at matched points / discrepancy at random points
        return float((a - b).norm(dim=1).mean() / (a - b[perm]).norm(dim=1).mean())

    # xyz input, the NCP default: features agree closely across resolutions
    net3 = small_net(init_time=0.01)
    with torch.no_grad():
        assert ratio(net3(None, st_c), net3(None, st_f)[idx]) < 0.05
    # intrinsic input: the network does not amplify the (small) discretisation
    # differences of its input
    hc, hf = hks_torch(st_c), hks_torch(st_f)
    net = small_net(init_time=0.01, in_channels=8)
    with torch.no_grad():
        out_ratio = ratio(net(hc, st_c), net(hf, st_f)[idx])
    assert out_ratio < 1.2 * ratio(hc, hf[idx])


def test_missing_gradients_error(bumpy):
    s, ops = bumpy
    bare = SimpleNamespace(mass=ops.mass, evals=ops.evals, evecs=ops.evecs)
    st0 = ShapeTensors.from_operators(bare, s)
    with pytest.raises(ValueError, match="grad_x"):
        small_net()(None, st0)
    out = small_net(with_gradient_features=False)(None, st0)
    assert out.shape == (s.n_vertices, 16)


# ---------------------------------------------------------------------- augmentation
def test_random_rotations():
    g = torch.Generator().manual_seed(0)
    Rs = torch.stack([random_rotation(g, dtype=torch.float64) for _ in range(2000)])
    eye = torch.eye(3, dtype=torch.float64).expand(2000, 3, 3)
    assert torch.allclose(Rs.transpose(1, 2) @ Rs, eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(Rs), torch.ones(2000, dtype=torch.float64))
    # Haar measure on SO(3): E[R] = 0 and E[R_ij^2] = 1/3
    assert Rs.mean(0).abs().max() < 0.05
    assert ((Rs ** 2).mean(0) - 1 / 3).abs().max() < 0.03
    up = torch.stack([random_rotation(g, mode="up", up_axis="y", dtype=torch.float64)
                      for _ in range(10)])
    assert torch.allclose(up[:, :, 1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
                          .expand(10, 3))
    assert torch.allclose(torch.linalg.det(up), torch.ones(10, dtype=torch.float64))
    with pytest.raises(ValueError, match="mode"):
        random_rotation(g, mode="bad")


def test_random_rotations_within_max_angle():
    g = torch.Generator().manual_seed(0)
    limit = np.radians(30)
    Rs = [random_rotation(g, mode="up", up_axis="y", dtype=torch.float64, max_angle=limit)
          for _ in range(500)]
    # about y: angle from the (z, x) plane
    angles = np.array([np.arctan2(R[0, 2].item(), R[0, 0].item()) for R in Rs])
    assert np.abs(angles).max() <= limit + 1e-12
    assert angles.min() < -0.8 * limit and angles.max() > 0.8 * limit  # both ways, spread
    # the full turn draws as before max_angle existed: theta = u * 2 pi from one draw
    a = random_rotation(torch.Generator().manual_seed(3), "up", dtype=torch.float64)
    b = random_rotation(torch.Generator().manual_seed(3), "up", dtype=torch.float64,
                        max_angle=np.pi)
    assert torch.equal(a, b)
    u = float(torch.rand(1, generator=torch.Generator().manual_seed(3), dtype=torch.float64))
    # (the angle's cosine and sine are taken in float32, whatever dtype)
    assert a[0, 0].item() == pytest.approx(np.cos(u * 2 * np.pi), abs=1e-6)
    assert a[0, 2].item() == pytest.approx(np.sin(u * 2 * np.pi), abs=1e-6)
    with pytest.raises(ValueError, match="mode='so3'"):
        random_rotation(g, mode="so3", max_angle=limit)
    with pytest.raises(ValueError, match="max_angle"):
        random_rotation(g, mode="up", max_angle=4.0)


def test_augment():
    x = torch.randn(5000, 3, dtype=torch.float64)
    assert torch.equal(augment(x, 0, rotate=False, scale=None, jitter=None), x)
    out, (R, s) = augment(x, 1, rotate=True, scale=(0.9, 1.1), jitter=0.0,
                          return_transform=True)
    assert 0.9 <= s <= 1.1
    assert torch.allclose(out, s * x @ R.T)
    # pairwise distances scale by s under rotation + scaling
    assert torch.allclose((out[0] - out[1]).norm(), s * (x[0] - x[1]).norm())
    noisy = augment(x, 2, rotate=False, scale=None, jitter=0.01)
    assert abs(float((noisy - x).std()) - 0.01) < 5e-4
    up, (R, _) = augment(x, 3, rotate="up", return_transform=True)
    assert torch.allclose(R[1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    # reproducible with a seed, and float32 stays float32
    a = augment(x.float(), 4)
    assert a.dtype == torch.float32 and torch.equal(a, augment(x.float(), 4))
    with pytest.raises(ValueError, match="xyz"):
        augment(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="scale"):
        augment(x, scale=(1.1, 0.9))


def test_networks_built_at_once_in_threads_get_their_seeds_weights():
    # joblib's threading backend builds one network per pair at once; torch's layers draw
    # their initial weights from the one global generator of the process.
    from concurrent.futures import ThreadPoolExecutor

    def weights(seed):
        net = DiffusionNet(in_channels=3, out_channels=4, width=32, n_blocks=2, random_state=seed)
        return torch.cat([p.detach().flatten() for p in net.parameters()])

    reference = {seed: weights(seed) for seed in (0, 1)}
    with ThreadPoolExecutor(2) as pool:
        built = list(pool.map(weights, [0, 1] * 40))
    assert all(torch.equal(w, reference[i % 2]) for i, w in enumerate(built))
