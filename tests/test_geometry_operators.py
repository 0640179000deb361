"""The operator cache: content keys, disk and memory hits, errors."""

import numpy as np
import pytest
import trimesh

import ncpkit
from ncpkit import Shape, ShapeError
from ncpkit.geometry import (
    ShapeOperators,
    clear_operator_cache,
    compute_operators,
    precompute_operators,
    shape_descriptors,
)
from ncpkit.geometry import operators as ops_mod


def _shape(sub=2, scale=1.0, name="s"):
    m = trimesh.creation.icosphere(subdivisions=sub)
    v = np.asarray(m.vertices)
    v = v * (1 + 0.2 * v[:, :1] ** 2) * scale
    return Shape(v, m.faces, name=name)


@pytest.fixture
def counted(monkeypatch, tmp_path):
    """Count eigen solves, in a fresh disk cache and an empty memory cache."""
    # give the session's cache folder back afterwards (set_cache_dir is process-wide)
    monkeypatch.setattr(ncpkit._config, "_cache_dir", ncpkit._config._cache_dir)
    ncpkit.set_cache_dir(tmp_path / "cache")
    clear_operator_cache()
    calls = []
    real = ops_mod.eigendecomposition

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(ops_mod, "eigendecomposition", counting)
    yield calls
    clear_operator_cache()


def test_operators_content(counted):
    s = _shape(3)
    ops = compute_operators(s, k=20)
    assert isinstance(ops, ShapeOperators)
    assert ops.k == 20 and ops.n_vertices == s.n_vertices
    assert ops.evecs.shape == (s.n_vertices, 20) and ops.mass.shape == (s.n_vertices,)
    assert ops.frames.shape == (s.n_vertices, 3, 3)
    assert ops.grad_x.shape == ops.grad_y.shape == (s.n_vertices,) * 2
    np.testing.assert_allclose(ops.evecs_trans @ ops.evecs, np.eye(20), atol=1e-9)
    assert ops.evecs_trans is ops.evecs_trans  # computed once
    with pytest.raises(ValueError):
        ops.evecs[0, 0] = 1.0  # shared: read-only
    with pytest.raises(Exception):
        ops.k_new = 3  # frozen


def test_second_call_hits_memory_then_disk(counted, tmp_path):
    s = _shape(2)
    a = compute_operators(s, k=10)
    assert len(counted) == 1
    b = compute_operators(s, k=10)
    assert b is a and len(counted) == 1
    # same geometry, other name: the key is the content, not the object
    c = compute_operators(_shape(2, name="renamed"), k=10)
    assert c is a and len(counted) == 1
    # memory cleared: the disk cache answers
    clear_operator_cache()
    d = compute_operators(s, k=10)
    assert len(counted) == 1
    np.testing.assert_array_equal(d.evecs, a.evecs)
    assert any((tmp_path / "cache").rglob("*.pkl")) or any((tmp_path / "cache").rglob("*"))
    # gradients=False served from the full entry
    e = compute_operators(s, k=10, gradients=False)
    assert e.grad_x is None and e.frames is None and len(counted) == 1
    # other parameters or geometry: recomputed
    compute_operators(s, k=11)
    compute_operators(_shape(2, scale=2.0), k=10)
    assert len(counted) == 3
    # cache=False always recomputes
    compute_operators(s, k=10, cache=False)
    assert len(counted) == 4


def test_disk_cache_off(counted):
    ncpkit.set_cache_dir(None)
    s = _shape(2)
    compute_operators(s, k=8)
    clear_operator_cache()
    compute_operators(s, k=8)
    assert len(counted) == 2


def test_operator_errors():
    s = _shape(1, name="small")
    with pytest.raises(ShapeError, match="small"):
        compute_operators(s, k=s.n_vertices)
    with pytest.raises(ValueError):
        compute_operators(s, k=0)
    with pytest.raises(TypeError):
        compute_operators(s.vertices, k=5)
    # an unreferenced vertex has zero mass: clear error naming the shape
    v = np.vstack([s.vertices, [[5.0, 5.0, 5.0]]])
    bad = Shape(v, s.faces, name="loose", unreferenced="keep")
    with pytest.raises(ShapeError, match="loose"):
        compute_operators(bad, k=5, cache=False)


def test_point_cloud_operators():
    m = trimesh.creation.icosphere(subdivisions=3)
    cloud = Shape(m.vertices, None, name="cloud")
    ops = compute_operators(cloud, k=16, cache=False)
    np.testing.assert_allclose(ops.evals[1:4], 2.0, rtol=0.05)
    assert ops.grad_x.shape == (cloud.n_vertices,) * 2


def test_precompute_operators_order_and_parallel(counted):
    shapes = [_shape(2, scale=s, name=f"s{s}") for s in (1.0, 2.0, 3.0)]
    seq = precompute_operators(shapes, k=8)
    assert [o.n_vertices for o in seq] == [s.n_vertices for s in shapes]
    np.testing.assert_allclose(seq[1].evals[1:], seq[0].evals[1:] / 4, rtol=1e-6)
    clear_operator_cache()
    par = precompute_operators(shapes, k=8, n_jobs=2, gradients=False)
    for a, b in zip(seq, par):
        # the zero eigenvalue is ~1e-15 and differs between processes: absolute tolerance
        np.testing.assert_allclose(a.evals, b.evals, rtol=1e-7, atol=1e-9)
        assert b.grad_x is None
    # the workers' results land in the parent's memory cache
    n = len(counted)
    assert compute_operators(shapes[0], k=8, gradients=False) is par[0]
    assert len(counted) == n


def test_shape_descriptors():
    s = _shape(2)
    h = shape_descriptors(s, "hks", k=20, n=7)
    w = shape_descriptors(s, "wks", k=20, n=9)
    assert h.shape == (s.n_vertices, 7) and w.shape == (s.n_vertices, 9)
    np.testing.assert_array_equal(shape_descriptors(s, "xyz"), s.vertices)
    with pytest.raises(ValueError, match="kind"):
        shape_descriptors(s, "shot")
