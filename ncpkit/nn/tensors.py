"""Torch copies of a shape's operators, ready for :class:`ncpkit.nn.DiffusionNet`.

:class:`ShapeTensors` holds, for one shape, the float32 (by default) torch tensors a
DiffusionNet block needs: the lumped mass, the first ``k`` Laplace-Beltrami eigenpairs,
the projection ``Phi^T M`` and the two tangent-gradient operators as sparse CSR
matrices. :class:`ShapeBatch` concatenates several of them so that the per-vertex layers
of a network run once for a whole batch of shapes of different vertex counts.

The sparse products go through :func:`sparse_mm`, a small autograd function that keeps
the transposed CSR matrix next to the matrix: the backward pass is then a CSR product too
(instead of the transpose torch builds at every call).
"""

from __future__ import annotations

import threading
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from typing import Any, Iterator, Optional, Sequence

import numpy as np
import scipy.sparse as sp
import torch

from ..geometry import compute_operators
from ..shape import Shape

__all__ = ["ShapeTensors", "ShapeBatch", "SparseOperator", "sparse_mm", "take_rows", "as_seed",
           "torch_generator", "seeded_global_rng"]


# ---------------------------------------------------------------------- seeds
def as_seed(random_state: Any) -> Optional[int]:
    """Turn a scikit-learn style ``random_state`` into an integer seed (or ``None``).

    Parameters
    ----------
    random_state : None, int, numpy Generator / RandomState or torch.Generator
        ``None`` means "not reproducible" and returns ``None``; anything else is turned
        into a 63-bit integer drawn from it (so that passing the same generator twice
        gives two different seeds, as scikit-learn does).

    Returns
    -------
    int or None
    """
    if random_state is None:
        return None
    if isinstance(random_state, (bool, np.bool_)):
        raise ValueError(f"random_state must be None, an int or a generator, got {random_state!r}")
    if isinstance(random_state, (int, np.integer)):
        if int(random_state) < 0:
            raise ValueError(f"random_state must be non-negative, got {random_state}")
        return int(random_state)
    if isinstance(random_state, np.random.Generator):
        return int(random_state.integers(0, 2**63 - 1))
    if isinstance(random_state, np.random.RandomState):
        return int(random_state.randint(0, 2**31 - 1))
    if isinstance(random_state, torch.Generator):
        return int(torch.randint(0, 2**62, (1,), generator=random_state).item())
    raise ValueError(f"random_state must be None, an int, a numpy or a torch generator, "
                     f"got {type(random_state).__name__}")


def torch_generator(random_state: Any, device: "str | torch.device" = "cpu"
                    ) -> Optional[torch.Generator]:
    """A :class:`torch.Generator` seeded from ``random_state`` (``None`` stays ``None``).

    A ``torch.Generator`` passed in is returned unchanged.
    """
    if isinstance(random_state, torch.Generator):
        return random_state
    seed = as_seed(random_state)
    if seed is None:
        return None
    g = torch.Generator(device=device)
    g.manual_seed(seed)
    return g


# torch's layer constructors draw from the one global generator of the process; threads of
# joblib's threading backend that seed and build at once would draw from each other's seeds.
_GLOBAL_RNG_LOCK = threading.Lock()


@contextmanager
def seeded_global_rng(seed: Optional[int]) -> Iterator[None]:
    """Run a block (a network's construction) on torch's global generator seeded with
    ``seed``, then give the generator its state back; ``None``: leave it alone.

    Blocks run one at a time across threads, so networks built at once in several threads
    get the weights their seeds give. (Code outside such a block that draws from the global
    generator meanwhile, such as a dropout layer training in another thread, still shares it.)

    Examples
    --------
    >>> import torch
    >>> with seeded_global_rng(0):
    ...     a = torch.nn.Linear(3, 2).weight
    >>> with seeded_global_rng(0):
    ...     b = torch.nn.Linear(3, 2).weight
    >>> bool(torch.equal(a, b))
    True
    """
    if seed is None:
        yield
        return
    with _GLOBAL_RNG_LOCK, torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


# ---------------------------------------------------------------------- gathers
def take_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[index]`` along the first axis, with a backward pass that is reproducible.

    On the CPU the backward pass of ``x[index]`` adds the gradients of repeated indices
    with atomic additions from several threads, in an order that changes from run to run
    (a noisy map sends many vertices to one, a k-NN table names a point many times), so
    two fits with the same seed ended apart. :meth:`torch.Tensor.index_select` adds them
    in index order: the same result at every call, at about the same cost.

    Parameters
    ----------
    x : torch.Tensor of shape (n, ...)
    index : torch.Tensor of int64, any shape
        Rows of ``x``; repeated entries allowed.

    Returns
    -------
    torch.Tensor of shape ``index.shape + x.shape[1:]``

    Examples
    --------
    >>> import torch
    >>> take_rows(torch.arange(6.0).reshape(3, 2), torch.tensor([[2, 0], [2, 2]])).shape
    torch.Size([2, 2, 2])
    """
    return x.index_select(0, index.reshape(-1)).reshape(*index.shape, *x.shape[1:])


# ---------------------------------------------------------------------- sparse
def _to_csr_tensor(a: Any, dtype: torch.dtype, device: "str | torch.device",
                   name: str, field_name: str) -> torch.Tensor:
    """scipy sparse / dense / torch sparse -> torch sparse CSR of ``dtype`` on ``device``."""
    if isinstance(a, torch.Tensor):
        if a.layout == torch.sparse_csr:
            return a.to(device=device, dtype=dtype)
        if a.layout == torch.sparse_coo:
            return a.coalesce().to_sparse_csr().to(device=device, dtype=dtype)
        a = a.detach().cpu().numpy()
    if not sp.issparse(a):
        arr = np.asarray(a)
        if arr.ndim != 2:
            raise ValueError(f"shape {name!r}: {field_name} must be a 2-d matrix, "
                             f"got shape {arr.shape}")
        a = sp.csr_matrix(arr)
    a = sp.csr_matrix(a)
    a.sum_duplicates()
    if not np.all(np.isfinite(a.data)):
        raise ValueError(f"shape {name!r}: {field_name} has NaN or infinite entries")
    with warnings.catch_warnings():  # "sparse CSR support is in beta" warnings
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(
            torch.from_numpy(a.indptr.astype(np.int64)),
            torch.from_numpy(a.indices.astype(np.int64)),
            torch.from_numpy(a.data.astype(np.float64)).to(dtype),
            size=a.shape, device=device)


def _csr_transpose(a: torch.Tensor) -> torch.Tensor:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return a.t().to_sparse_csr()


@dataclass
class SparseOperator:
    """A sparse CSR matrix with its transpose kept beside it, for fast backward passes.

    Attributes
    ----------
    matrix : torch.Tensor
        Sparse CSR tensor of shape ``(r, c)``.
    matrix_t : torch.Tensor
        Its transpose, sparse CSR ``(c, r)``.
    """

    matrix: torch.Tensor
    matrix_t: torch.Tensor

    @classmethod
    def from_csr(cls, a: torch.Tensor) -> "SparseOperator":
        return cls(a, _csr_transpose(a))

    @property
    def shape(self) -> tuple:
        return tuple(self.matrix.shape)

    def to(self, device=None, dtype=None) -> "SparseOperator":
        return SparseOperator(self.matrix.to(device=device, dtype=dtype),
                              self.matrix_t.to(device=device, dtype=dtype))

    def __matmul__(self, x: torch.Tensor) -> torch.Tensor:
        return sparse_mm(self, x)


class _SparseMM(torch.autograd.Function):
    """y = A x with A sparse (no gradient) and x dense; backward uses the stored A^T."""

    @staticmethod
    def forward(ctx, x, a, a_t):  # type: ignore[override]
        ctx.a_t = a_t
        return torch.sparse.mm(a, x) if a.layout == torch.sparse_coo else a @ x

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        return ctx.a_t @ grad, None, None


def sparse_mm(op: "SparseOperator | torch.Tensor", x: torch.Tensor) -> torch.Tensor:
    """Product of a sparse operator with a dense ``(n, c)`` tensor, differentiable in ``x``.

    Parameters
    ----------
    op : SparseOperator or torch sparse tensor
        A :class:`SparseOperator` uses its stored transpose in the backward pass; a plain
        torch sparse tensor falls back to torch's own sparse product.
    x : torch.Tensor of shape (n, c)

    Returns
    -------
    torch.Tensor of shape (r, c)
    """
    if isinstance(op, SparseOperator):
        if x.requires_grad and torch.is_grad_enabled():
            return _SparseMM.apply(x, op.matrix, op.matrix_t)
        return op.matrix @ x
    return op @ x


# ---------------------------------------------------------------------- one shape
def _as_tensor(a: Any, dtype, device, name: str, field_name: str, shape: tuple) -> torch.Tensor:
    t = a if isinstance(a, torch.Tensor) else torch.as_tensor(np.array(a, dtype=np.float64))
    t = t.to(device=device, dtype=dtype)
    if t.dim() != len(shape) or any(s is not None and t.shape[i] != s for i, s in enumerate(shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"shape {name!r}: {field_name} must have shape {want}, "
                         f"got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"shape {name!r}: {field_name} has NaN or infinite entries")
    return t


@dataclass
class ShapeTensors:
    """Torch tensors describing one shape, as consumed by DiffusionNet.

    Attributes
    ----------
    mass : torch.Tensor of shape (n,)
        Lumped (diagonal) mass.
    evals : torch.Tensor of shape (k,)
        Laplace-Beltrami eigenvalues, ascending.
    evecs : torch.Tensor of shape (n, k)
        M-orthonormal eigenvectors ``Phi``.
    evecs_trans : torch.Tensor of shape (k, n)
        ``Phi^T M``, the projection onto the spectral basis.
    grad_x, grad_y : SparseOperator or None
        Gradient of a scalar field, per vertex, along the two axes of the vertex's tangent
        frame (sparse CSR ``(n, n)``). ``None`` when the operators were built without
        gradients (then DiffusionNet must be built with ``with_gradient_features=False``).
    xyz : torch.Tensor of shape (n, 3)
        Vertex positions (the default network input).
    name : str
        The shape's name, for error messages.
    """

    mass: torch.Tensor
    evals: torch.Tensor
    evecs: torch.Tensor
    evecs_trans: torch.Tensor
    grad_x: Optional[SparseOperator]
    grad_y: Optional[SparseOperator]
    xyz: torch.Tensor
    name: str = "shape"
    _grad_xy: Optional[SparseOperator] = field(default=None, repr=False, compare=False)

    # -------------------------------------------------------------- construction
    @classmethod
    def from_operators(cls, ops: Any, vertices: Any, device: "str | torch.device | None" = None,
                       dtype: torch.dtype = torch.float32, k: Optional[int] = None,
                       name: Optional[str] = None) -> "ShapeTensors":
        """Build the tensors of one shape from its (numpy/scipy) operators.

        Parameters
        ----------
        ops : ShapeOperators or any object with the same fields
            Needs ``mass`` (n,), ``evals`` (k,), ``evecs`` (n, k); ``evecs_trans``
            (k, n) is recomputed as ``evecs.T * mass`` when absent; ``grad_x`` and
            ``grad_y`` (sparse (n, n)) may be absent or ``None``.
        vertices : Shape or array-like of shape (n, 3)
            The vertex positions (``Shape.vertices`` when a :class:`~ncpkit.Shape`).
        device : str or torch.device, optional
            Where the tensors live (default: CPU).
        dtype : torch.dtype, default=torch.float32
        k : int, optional
            Keep only the first ``k`` eigenpairs (default: all of ``ops``).
        name : str, optional
            Name used in error messages (default: the shape's name, else ``"shape"``).

        Returns
        -------
        ShapeTensors
        """
        if isinstance(vertices, Shape):
            name = name or vertices.name
            vertices = vertices.vertices
        name = name or getattr(ops, "name", None) or "shape"
        device = torch.device("cpu") if device is None else torch.device(device)
        xyz = _as_tensor(vertices, dtype, device, name, "vertices", (None, 3))
        n = xyz.shape[0]
        for attr in ("mass", "evals", "evecs"):
            if getattr(ops, attr, None) is None:
                raise ValueError(f"shape {name!r}: operators lack the field {attr!r}")
        mass_np = np.asarray(ops.mass.diagonal() if sp.issparse(ops.mass) else ops.mass,
                             dtype=np.float64).ravel()
        mass = _as_tensor(mass_np, dtype, device, name, "mass", (n,))
        if (mass <= 0).any():
            raise ValueError(f"shape {name!r}: mass must be positive everywhere")
        evals = np.asarray(ops.evals, dtype=np.float64).ravel()
        evecs = np.asarray(ops.evecs, dtype=np.float64)
        if evecs.ndim != 2 or evecs.shape[0] != n:
            raise ValueError(f"shape {name!r}: evecs must have shape ({n}, k), "
                             f"got {evecs.shape}")
        if evals.shape[0] != evecs.shape[1]:
            raise ValueError(f"shape {name!r}: evals has {evals.shape[0]} values but evecs "
                             f"has {evecs.shape[1]} columns")
        k_all = evals.shape[0]
        if k is not None:
            if not 1 <= int(k) <= k_all:
                raise ValueError(f"shape {name!r}: k must lie in [1, {k_all}], got {k}")
            k_all = int(k)
        evt = getattr(ops, "evecs_trans", None)
        evt = (evecs * mass_np[:, None]).T if evt is None else np.asarray(evt, dtype=np.float64)
        if evt.shape != (evecs.shape[1], n):
            raise ValueError(f"shape {name!r}: evecs_trans must have shape "
                             f"({evecs.shape[1]}, {n}), got {evt.shape}")
        grads = []
        for attr in ("grad_x", "grad_y"):
            g = getattr(ops, attr, None)
            if g is None:
                grads.append(None)
                continue
            t = _to_csr_tensor(g, dtype, device, name, attr)
            if tuple(t.shape) != (n, n):
                raise ValueError(f"shape {name!r}: {attr} must have shape ({n}, {n}), "
                                 f"got {tuple(t.shape)}")
            grads.append(SparseOperator.from_csr(t))
        if (grads[0] is None) != (grads[1] is None):
            raise ValueError(f"shape {name!r}: give both grad_x and grad_y or neither")
        return cls(
            mass=mass,
            evals=_as_tensor(evals[:k_all], dtype, device, name, "evals", (k_all,)),
            evecs=_as_tensor(evecs[:, :k_all], dtype, device, name, "evecs", (n, k_all)),
            evecs_trans=_as_tensor(evt[:k_all], dtype, device, name, "evecs_trans", (k_all, n)),
            grad_x=grads[0], grad_y=grads[1], xyz=xyz, name=name)

    @classmethod
    def from_shape(cls, shape: Any, k: int = 128, device=None, dtype=torch.float32,
                   gradients: bool = True) -> "ShapeTensors":
        """Compute (cached) operators with :func:`ncpkit.geometry.compute_operators` and
        convert them; see :meth:`from_operators`."""
        ops = compute_operators(shape, k=k, gradients=gradients)
        return cls.from_operators(ops, shape, device=device, dtype=dtype)

    # -------------------------------------------------------------- facts
    @property
    def n_vertices(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def k(self) -> int:
        return int(self.evals.shape[0])

    @property
    def device(self) -> torch.device:
        return self.xyz.device

    @property
    def dtype(self) -> torch.dtype:
        return self.xyz.dtype

    @property
    def has_gradients(self) -> bool:
        return self.grad_x is not None

    @property
    def grad_xy(self) -> SparseOperator:
        """``[grad_x; grad_y]`` stacked into one ``(2n, n)`` operator (built once):
        one sparse product gives both gradient components."""
        if self.grad_x is None:
            raise ValueError(f"shape {self.name!r}: no gradient operators (grad_x, grad_y)")
        if self._grad_xy is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                gx = self.grad_x.matrix.to_sparse_coo()
                gy = self.grad_y.matrix.to_sparse_coo()
                n = self.n_vertices
                idx = torch.cat([gx.indices(), gy.indices() + torch.tensor([[n], [0]],
                                                                           device=gy.device)], 1)
                val = torch.cat([gx.values(), gy.values()])
                stacked = torch.sparse_coo_tensor(idx, val, (2 * n, n)).coalesce().to_sparse_csr()
            self._grad_xy = SparseOperator.from_csr(stacked)
        return self._grad_xy

    # -------------------------------------------------------------- moves
    def to(self, device: "str | torch.device | None" = None,
           dtype: Optional[torch.dtype] = None) -> "ShapeTensors":
        """A copy on ``device`` (and ``dtype`` when given); ``self`` when nothing changes."""
        device = self.device if device is None else torch.device(device)
        dtype = self.dtype if dtype is None else dtype
        if device == self.device and dtype == self.dtype:
            return self
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (torch.Tensor, SparseOperator)):
                v = v.to(device=device, dtype=dtype)
            kw[f.name] = v
        return ShapeTensors(**kw)

    def with_xyz(self, xyz: torch.Tensor) -> "ShapeTensors":
        """Same operators, new vertex positions (e.g. augmented ones)."""
        xyz = torch.as_tensor(xyz, device=self.device, dtype=self.dtype)
        if tuple(xyz.shape) != (self.n_vertices, 3):
            raise ValueError(f"shape {self.name!r}: xyz must have shape "
                             f"({self.n_vertices}, 3), got {tuple(xyz.shape)}")
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        kw["xyz"] = xyz
        return ShapeTensors(**kw)

    # -------------------------------------------------------------- operators
    def to_spectral(self, x: torch.Tensor) -> torch.Tensor:
        """Spectral coefficients ``Phi^T M x`` of a ``(n, c)`` signal: ``(k, c)``."""
        return self.evecs_trans @ x

    def from_spectral(self, a: torch.Tensor) -> torch.Tensor:
        """Signal ``Phi a`` of ``(k, c)`` coefficients: ``(n, c)``."""
        return self.evecs @ a


# ---------------------------------------------------------------------- batches
class ShapeBatch:
    """Several :class:`ShapeTensors` stacked along the vertex axis.

    Per-vertex layers run once on the concatenated ``(sum n_i, c)`` features; the
    spectral diffusion runs per shape (each has its own basis) and the gradient is a
    single block-diagonal sparse product.

    Parameters
    ----------
    shapes : sequence of ShapeTensors
        Same device, dtype and spectrum size ``k``.
    """

    def __init__(self, shapes: Sequence[ShapeTensors]) -> None:
        shapes = list(shapes)
        if not shapes:
            raise ValueError("ShapeBatch needs at least one shape")
        dev, dt = shapes[0].device, shapes[0].dtype
        for s in shapes:
            if s.device != dev or s.dtype != dt:
                raise ValueError(f"shape {s.name!r}: all shapes of a batch must share device "
                                 f"and dtype ({dev}, {dt}), got ({s.device}, {s.dtype})")
        self.shapes = shapes
        self.sizes = [s.n_vertices for s in shapes]
        self._grad_xy: Optional[SparseOperator] = None

    def __len__(self) -> int:
        return len(self.shapes)

    @property
    def has_gradients(self) -> bool:
        return all(s.has_gradients for s in self.shapes)

    @property
    def mass(self) -> torch.Tensor:
        return torch.cat([s.mass for s in self.shapes])

    def split(self, x: torch.Tensor) -> list:
        """Split a ``(sum n_i, ...)`` tensor into the per-shape pieces."""
        return list(torch.split(x, self.sizes, dim=0))

    @property
    def grad_xy(self) -> SparseOperator:
        """Block-diagonal ``(2N, N)`` operator: rows ``[0, N)`` are ``grad_x``, rows
        ``[N, 2N)`` are ``grad_y`` of the concatenated shapes."""
        if self._grad_xy is None:
            N = sum(self.sizes)
            rows, cols, vals = [], [], []
            off = 0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                for s in self.shapes:
                    for comp, g in enumerate((s.grad_x, s.grad_y)):
                        if g is None:
                            raise ValueError(f"shape {s.name!r}: no gradient operators")
                        c = g.matrix.to_sparse_coo().coalesce()
                        rows.append(c.indices()[0] + off + comp * N)
                        cols.append(c.indices()[1] + off)
                        vals.append(c.values())
                    off += s.n_vertices
                idx = torch.stack([torch.cat(rows), torch.cat(cols)])
                m = torch.sparse_coo_tensor(idx, torch.cat(vals), (2 * N, N)).coalesce()
                self._grad_xy = SparseOperator.from_csr(m.to_sparse_csr())
        return self._grad_xy
