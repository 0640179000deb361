"""Energy terms of the functional-map problem and the operators they are built from.

Conventions (see ``DEVELOPERS.md``): ``C_12`` has shape ``(k2, k1)``; spectral
descriptors are ``A = Phi1^+ F`` (k1, d) and ``B = Phi2^+ G`` (k2, d). The energy
minimised by :func:`ncpkit.fmaps.solve_fmap` is a weighted sum of small quadratic terms
(composed as in geomfum's ``functional_map`` factors), each with a factor 1/2:

* :class:`DescriptorPreservation`: ``w/2 ||C A - B||^2``;
* :class:`LaplacianCommutativity`: ``w/2 sum_ij mask_ij C_ij^2`` with a
  :func:`laplacian_mask`;
* :class:`OperatorCommutativity`: ``w/2 sum_p ||C O1_p - O2_p C||^2`` for the
  :func:`descriptor_operators` (descriptor commutativity) or the
  :func:`orientation_operators` (orientation preservation).

Every term gives its value and gradient (:meth:`energy_grad`), adds its Hessian to the
quadratic form (:func:`quadratic_form`) and knows its scale ``tau``
(:func:`energy_normalizers`). numpy only: the torch layer is :mod:`ncpkit.nn.fmap_layer`.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import numpy as np
import scipy.sparse as sp

__all__ = [
    "laplacian_mask",
    "spectral_descriptors",
    "descriptor_operators",
    "orientation_operators",
    "DescriptorPreservation",
    "LaplacianCommutativity",
    "OperatorCommutativity",
    "fmap_energy",
    "energy_normalizers",
    "effective_n_descriptors",
    "quadratic_form",
]

MaskLike = Union[str, np.ndarray, None]
MASK_KINDS = ("squared_difference", "resolvent")


# ---------------------------------------------------------------------- masks
def laplacian_mask(evals1: Any, evals2: Any, kind: str = "squared_difference",
                   gamma: float = 0.5) -> np.ndarray:
    """Laplacian-commutativity mask of shape ``(k2, k1)``.

    Parameters
    ----------
    evals1 : array-like of shape (k1,) or (batch, k1)
        Laplace-Beltrami eigenvalues of shape 1 (ascending, non-negative).
    evals2 : array-like of shape (k2,) or (batch, k2)
        Eigenvalues of shape 2.
    kind : {"squared_difference", "resolvent"}, default="squared_difference"
        ``"squared_difference"``: ``mask_ij = (mu2_i - mu1_j)^2`` (GeomFMaps; the penalty
        ``sum mask_ij C_ij^2`` equals ``||C Delta_1 - Delta_2 C||_F^2``): the NCP paper's
        equation ``fmap_energy``, with ``lam = 1e-3`` on unit-area shapes as in
        DiffusionNet's reference code (which also normalises to unit area). Its scale is
        the square of the eigenvalues', so ``lam`` depends on the shapes' size (area^-2)
        and on ``k``: at unit area and ``k = 30`` (FAUST_r) the entries average about
        2.7e4 (max 1.3e5), so ``lam = 1e-3`` weighs about 27.

        ``"resolvent"``: the mask of Ren et al. 2019 used by DPFM and ULRSSM. Eigenvalues are
        divided by the largest of both spectra and raised to ``gamma``; with
        ``g = mu^gamma`` the entries are
        ``(g2_i/(g2_i^2+1) - g1_j/(g1_j^2+1))^2 + (1/(g2_i^2+1) - 1/(g1_j^2+1))^2``,
        bounded by 2 and scale-free (on FAUST_r at ``k = 30`` they average 0.1, max 0.5),
        so ``lam`` means "weight relative to the descriptor term": ULRSSM and DUO-FM use
        ``lam = 100``; at ``lam = 1e-3`` the regulariser is effectively off. The two
        ``lam`` are not comparable.
    gamma : float, default=0.5
        Resolvent exponent (``"resolvent"`` only).

    Returns
    -------
    mask : ndarray of shape (k2, k1) or (batch, k2, k1)
        numpy only; for torch tensors use :func:`ncpkit.nn.laplacian_mask_torch`.
    """
    check_mask_kind(kind)
    if _is_tensor(evals1) or _is_tensor(evals2):
        raise TypeError("laplacian_mask takes numpy arrays; for torch tensors use "
                        "ncpkit.nn.laplacian_mask_torch")
    e1 = np.clip(np.asarray(evals1, dtype=float), 0, None)
    e2 = np.clip(np.asarray(evals2, dtype=float), 0, None)
    scale = None
    if kind == "resolvent":  # the largest eigenvalue of both shapes (per pair)
        scale = np.maximum(e1.max(-1, keepdims=True), e2.max(-1, keepdims=True))
        scale = np.where(scale > 0, scale, 1.0)
    return mask_entries(e1, e2, kind, gamma, scale)


def check_mask_kind(kind: str) -> None:
    """Raise ``ValueError`` unless ``kind`` is one of :data:`MASK_KINDS`."""
    if kind not in MASK_KINDS:
        raise ValueError(f"mask kind must be one of {MASK_KINDS}, got {kind!r}")


def mask_entries(e1: Any, e2: Any, kind: str, gamma: float, scale: Any = None) -> Any:
    """The mask formula of :func:`laplacian_mask` (the one place it is written).

    Only arithmetic and indexing, so it serves numpy arrays here and torch tensors in
    :func:`ncpkit.nn.laplacian_mask_torch`.

    Parameters
    ----------
    e1, e2 : array of shape (..., k1) and (..., k2)
        Eigenvalues clipped at 0.
    kind : {"squared_difference", "resolvent"}
    gamma : float
        Resolvent exponent.
    scale : array of shape (..., 1), optional
        Resolvent only: the largest eigenvalue of both spectra (1 where it is 0).
    """
    if kind == "squared_difference":
        d = e2[..., :, None] - e1[..., None, :]
        return d * d
    g1 = (e1 / scale) ** gamma
    g2 = (e2 / scale) ** gamma
    g1, g2 = g1[..., None, :], g2[..., :, None]
    re = g2 / (g2 * g2 + 1) - g1 / (g1 * g1 + 1)
    im = 1 / (g2 * g2 + 1) - 1 / (g1 * g1 + 1)
    return re * re + im * im


def _is_tensor(x: Any) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch)."""
    return type(x).__module__.partition(".")[0] == "torch"


def resolve_mask(mask: MaskLike, evals1: Any, evals2: Any, k1: int, k2: int,
                 gamma: float = 0.5, default: str = "squared_difference") -> np.ndarray:
    """The ``(k2, k1)`` mask of a solve: an array as given, or :func:`laplacian_mask` of
    the first ``k1`` / ``k2`` eigenvalues for a named kind (``None``: ``default``)."""
    if isinstance(mask, np.ndarray):
        D = np.asarray(mask, float)
    else:
        if evals1 is None or evals2 is None:
            raise ValueError("evals1 and evals2 are needed for a Laplacian mask")
        D = laplacian_mask(np.asarray(evals1)[:k1], np.asarray(evals2)[:k2],
                           kind=mask or default, gamma=gamma)
    if D.shape != (k2, k1):
        raise ValueError(f"mask must have shape ({k2}, {k1}), got {D.shape}")
    return D


# ---------------------------------------------------------------------- operators
def spectral_descriptors(F: np.ndarray, evecs_trans: np.ndarray, k: Optional[int] = None,
                         normalize: bool = False, mass: Optional[np.ndarray] = None
                         ) -> np.ndarray:
    """Project per-vertex descriptors on the basis: ``A = Phi^+ F`` of shape (k, d).

    Parameters
    ----------
    F : ndarray of shape (n, d)
        Per-vertex descriptors.
    evecs_trans : ndarray of shape (K, n)
        ``Phi^T M`` (``ShapeOperators.evecs_trans``); its first ``k`` rows are used.
    k : int, optional
        Number of basis functions (all rows of ``evecs_trans`` by default).
    normalize : bool, default=False
        Divide each descriptor by its L2 norm on the surface, ``sqrt(f^T M f)`` (pyFM does
        this); needs ``mass``.
    mass : ndarray of shape (n,), optional
        Lumped vertex areas.
    """
    F = np.asarray(F, dtype=float)
    if F.ndim == 1:
        F = F[:, None]
    P = np.asarray(evecs_trans)[: (k or len(evecs_trans))]
    if P.shape[1] != F.shape[0]:
        raise ValueError(f"descriptors have {F.shape[0]} rows but the basis has {P.shape[1]} "
                         "vertices")
    if normalize:
        if mass is None:
            raise ValueError("normalize=True needs the mass")
        norms = np.sqrt(np.einsum("nd,n,nd->d", F, np.asarray(mass, float), F))
        F = F / np.where(norms > 0, norms, 1.0)
    return P @ F


def descriptor_operators(F: np.ndarray, evecs: np.ndarray, evecs_trans: np.ndarray
                         ) -> np.ndarray:
    """Multiplicative operators ``Phi^+ diag(f) Phi`` of each descriptor, shape (d, k, k).

    A map that preserves the descriptors commutes with them: ``C O1 = O2 C`` (Nogneng &
    Ovsjanikov 2017). ``evecs`` (n, k) and ``evecs_trans`` (k, n) fix ``k``.
    """
    F = np.asarray(F, dtype=float)
    if F.ndim == 1:
        F = F[:, None]
    Phi, Pt = np.asarray(evecs), np.asarray(evecs_trans)
    if not (Phi.shape[0] == F.shape[0] == Pt.shape[1]):
        raise ValueError("descriptor_operators: F, evecs and evecs_trans disagree on the "
                         f"number of vertices ({F.shape[0]}, {Phi.shape[0]}, {Pt.shape[1]})")
    n, k = Phi.shape
    if Pt.shape[0] != k:
        raise ValueError(f"descriptor_operators: evecs has {k} columns but evecs_trans has "
                         f"{Pt.shape[0]} rows")
    # O_p[i, j] = sum_v F[v, p] Pt[i, v] Phi[v, j]: one GEMM F^T @ Q with the products
    # Q[v, (i, j)] = Pt[i, v] Phi[v, j], built in blocks of vertices (memory ~32 MB).
    # When Pt = Phi^T M for a diagonal M the operators are symmetric and only i <= j is
    # computed: check that Pt is Phi^T scaled per vertex (least-squares scale, O(n k)).
    den = np.einsum("vi,vi->v", Phi, Phi)
    m_est = np.einsum("iv,vi->v", Pt, Phi) / np.where(den > 0, den, 1.0)
    sym = bool(np.allclose(Pt, Phi.T * m_est, rtol=1e-10, atol=1e-12 * np.abs(Pt).max()))
    iu, ju = np.triu_indices(k) if sym else np.indices((k, k)).reshape(2, -1)
    out = np.zeros((F.shape[1], len(iu)))
    step = max(1, int(4e6 // max(len(iu), 1)))
    for a in range(0, n, step):
        b = min(n, a + step)
        Q = Pt[iu, a:b].T * Phi[a:b, ju]  # (block, pairs)
        out += F[a:b].T @ Q
    ops = np.empty((F.shape[1], k, k))
    ops[:, iu, ju] = out
    if sym:  # Phi^T M diag(f) Phi is symmetric when Phi is M-orthonormal and Pt = Phi^T M
        ops[:, ju, iu] = out
    return ops


def orientation_operators(vertices: np.ndarray, faces: np.ndarray, F: np.ndarray,
                          evecs: np.ndarray, reversing: bool = False) -> np.ndarray:
    """Orientation-preserving operators of Ren et al. 2018, projected, shape (d, k, k).

    For each descriptor ``f`` the vertex operator ``X -> <n x grad f, grad X>`` (face
    quantities averaged to vertices with one third of each face's area) is projected as
    ``Phi^+ M^{-1} W Phi = Phi^T W Phi``. An orientation-preserving map commutes with them;
    ``reversing=True`` negates the operators of shape 2 (pass it for shape 2 only).

    Parameters
    ----------
    vertices : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)
        A triangle mesh (the operator needs faces).
    F : ndarray of shape (n, d)
        Descriptors.
    evecs : ndarray of shape (n, k)
        M-orthonormal eigenvectors.
    reversing : bool, default=False
        Negate the operators (orientation-reversing maps, applied to one shape).
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    F = np.asarray(F, float)
    if F.ndim == 1:
        F = F[:, None]
    n = len(v)
    v0, v1, v2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    nrm = np.cross(v1 - v0, v2 - v0)
    area2 = np.linalg.norm(nrm, axis=1)  # twice the face area
    nrm = nrm / np.where(area2 > 0, area2, 1.0)[:, None]
    # gradient of the hat function of corner c is n x e_c / (2 area), e_c the opposite edge
    e = np.stack([v2 - v1, v0 - v2, v1 - v0], axis=1)  # (m, 3 corners, 3)
    hat_grad = np.cross(nrm[:, None, :], e) / np.where(area2 > 0, area2, 1.0)[:, None, None]
    # per-face gradient of every descriptor: (m, d, 3)
    gradF = np.einsum("mcd,mcx->mdx", F[f], hat_grad)
    rot = np.cross(nrm[:, None, :], gradF)  # n x grad f, (m, d, 3)
    # W[v, u] += (area/3) <rot_f, grad hat_u>, for v, u corners of the face: (m, d, 3 u)
    w_u = (area2 / 6.0)[:, None, None] * np.einsum("mdx,mux->mdu", rot, hat_grad)
    Phi = np.asarray(evecs)
    if Phi.shape[0] != n or F.shape[0] != n:
        raise ValueError(f"orientation_operators: vertices ({n}), evecs ({Phi.shape[0]}) and "
                         f"F ({F.shape[0]}) disagree on the number of vertices")
    # Phi^+ M^-1 W Phi = Phi^T W Phi; W = S_v^T (w_u) S_u per face: assemble W Phi per
    # descriptor without forming W: (W Phi)[v] = sum_faces sum_u w_u Phi[u], v in face
    face_phi = np.einsum("mdu,muk->mdk", w_u, Phi[f])  # (m, d, k)
    d, k = F.shape[1], Phi.shape[1]
    rows = f.ravel()  # the 3 vertices of each face, face-major
    agg = sp.csr_matrix((np.ones(3 * len(f)), (rows, np.repeat(np.arange(len(f)), 3))),
                        shape=(n, len(f)))
    WPhi = (agg @ face_phi.reshape(len(f), d * k)).reshape(n, d, k)
    ops = np.einsum("nk,ndl->dkl", Phi, WPhi)
    return -ops if reversing else ops


# ---------------------------------------------------------------------- terms
class DescriptorPreservation:
    """``w/2 ||C A - B||^2``: the map carries the descriptors of shape 1 to shape 2's.

    Parameters
    ----------
    A : ndarray of shape (k1, d)
        ``Phi1^+ F``.
    B : ndarray of shape (k2, d)
        ``Phi2^+ G``.
    weight : float, default=1.0
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, weight: float = 1.0) -> None:
        self.A, self.B, self.weight = A, B, weight

    def energy_grad(self, C: np.ndarray) -> tuple[float, np.ndarray]:
        """Value and gradient (k2, k1) at ``C``."""
        R = C @ self.A - self.B
        return 0.5 * self.weight * np.sum(R * R), self.weight * R @ self.A.T

    def add_quadratic(self, H: np.ndarray, b: np.ndarray) -> None:
        """Add the Hessian to ``H`` (k2, k1, k2, k1) and the linear term to ``b``."""
        i2 = np.arange(self.B.shape[0])
        H[i2, :, i2, :] += self.weight * (self.A @ self.A.T)  # rows of C are independent
        b += (self.weight * (self.B @ self.A.T)).ravel()

    def scale(self, p_eff: float) -> float:
        """``tau = m / k1 * ||A[1:]||^2 / p_eff`` (constant mode left out)."""
        k1, k2 = self.A.shape[0], self.B.shape[0]
        return _positive(min(k1, k2) * float(np.sum(self.A[1:] ** 2)) / k1 / p_eff)


class LaplacianCommutativity:
    """``w/2 sum_ij mask_ij C_ij^2`` (``||C Delta_1 - Delta_2 C||^2`` for the
    squared-difference mask), diagonal in the entries of ``C``.

    Parameters
    ----------
    mask : ndarray of shape (k2, k1)
        From :func:`laplacian_mask`.
    weight : float, default=1.0
    """

    def __init__(self, mask: np.ndarray, weight: float = 1.0) -> None:
        self.mask, self.weight = mask, weight

    def energy_grad(self, C: np.ndarray) -> tuple[float, np.ndarray]:
        """Value and gradient (k2, k1) at ``C``."""
        return (0.5 * self.weight * np.sum(self.mask * C * C), self.weight * self.mask * C)

    def add_quadratic(self, H: np.ndarray, b: np.ndarray) -> None:
        """Add the (diagonal) Hessian to ``H`` (k2, k1, k2, k1); no linear term."""
        n = self.mask.size
        H.reshape(n, n)[np.arange(n), np.arange(n)] += self.weight * self.mask.ravel()

    def scale(self, p_eff: float) -> float:
        """``tau = m / (k1 k2) * sum_ij mask_ij``."""
        k2, k1 = self.mask.shape
        return _positive(min(k1, k2) * float(np.sum(self.mask)) / (k1 * k2))


class OperatorCommutativity:
    """``w/2 sum_p ||C O1_p - O2_p C||^2``: the map commutes with paired operators.

    Parameters
    ----------
    ops1 : ndarray of shape (p, k1, k1)
    ops2 : ndarray of shape (p, k2, k2)
        :func:`descriptor_operators` (descriptor commutativity) or
        :func:`orientation_operators` (``skew=True``: orientation preservation).
    weight : float, default=1.0
    skew : bool, default=False
        The operators are antisymmetric (orientation): the trace term of ``tau`` vanishes.
    """

    def __init__(self, ops1: np.ndarray, ops2: np.ndarray, weight: float = 1.0,
                 skew: bool = False) -> None:
        self.ops1, self.ops2, self.weight, self.skew = ops1, ops2, weight, skew

    def energy_grad(self, C: np.ndarray) -> tuple[float, np.ndarray]:
        """Value and gradient (k2, k1) at ``C``."""
        o1, o2, lam = self.ops1, self.ops2, self.weight
        Rc = C[None] @ o1 - o2 @ C[None]  # (p, k2, k1)
        return (0.5 * lam * np.sum(Rc * Rc),
                lam * np.sum(Rc @ o1.transpose(0, 2, 1) - o2.transpose(0, 2, 1) @ Rc, axis=0))

    def add_quadratic(self, H: np.ndarray, b: np.ndarray) -> None:
        """Add the Hessian to ``H`` (k2, k1, k2, k1); no linear term.

        With ``vec(X Y Z) = (X kron Z^T) vec(Y)`` for row-major vectorisation the Hessian
        is ``I kron O1 O1^T + O2^T O2 kron I - O2 kron O1 - O2^T kron O1^T``, summed over
        operators with one einsum (never a loop over the ``k2 k1`` unknowns).
        """
        o1, o2, lam = self.ops1, self.ops2, self.weight
        i2, i1 = np.arange(o2.shape[1]), np.arange(o1.shape[1])
        S1 = np.einsum("pij,pkj->ik", o1, o1)  # sum O1 O1^T (k1, k1)
        S2 = np.einsum("pji,pjk->ik", o2, o2)  # sum O2^T O2 (k2, k2)
        # sum_p O2_p kron O1_p as (a, b, c, d): one GEMM over the operator index
        K = np.tensordot(o2, o1, axes=([0], [0])).transpose(0, 2, 1, 3)
        H[i2, :, i2, :] += lam * S1
        H[:, i1, :, i1] += lam * S2  # (k1, k2, k2) block: S2 kron I
        H -= lam * (K + K.transpose(2, 3, 0, 1))

    def scale(self, p_eff: float) -> float:
        """Expected value of the term over random orthogonal-like maps, ``/ p_eff``."""
        o1, o2 = self.ops1, self.ops2
        k1, k2 = o1.shape[1], o2.shape[1]
        positive = k2 * float(np.sum(o1 * o1)) + k1 * float(np.sum(o2 * o2))
        total = positive
        if not self.skew:
            tr1 = np.trace(o1, axis1=1, axis2=2)
            tr2 = np.trace(o2, axis1=1, axis2=2)
            total = max(positive - 2.0 * float(np.sum(tr1 * tr2)), 0.0)
        if total <= 1e-12 * positive:
            return 1.0
        return total * min(k1, k2) / (k1 * k2) / p_eff


Term = Union[DescriptorPreservation, LaplacianCommutativity, OperatorCommutativity]


def _positive(v: float) -> float:
    return float(v) if v > 0 else 1.0


def energy_terms(A: np.ndarray, B: np.ndarray, mask: Optional[np.ndarray] = None,
                 lam_lap: float = 0.0, ops1: Optional[np.ndarray] = None,
                 ops2: Optional[np.ndarray] = None, lam_desc_comm: float = 0.0,
                 orient1: Optional[np.ndarray] = None, orient2: Optional[np.ndarray] = None,
                 lam_orient: float = 0.0, w_descr: float = 1.0) -> list[Term]:
    """The terms with a non-zero weight, in the order descriptors, Laplacian, descriptor
    commutativity, orientation (the descriptor term is always there)."""
    terms: list[Term] = [DescriptorPreservation(A, B, w_descr)]
    if lam_lap and mask is not None:
        terms.append(LaplacianCommutativity(mask, lam_lap))
    if lam_desc_comm and ops1 is not None:
        terms.append(OperatorCommutativity(ops1, ops2, lam_desc_comm))
    if lam_orient and orient1 is not None:
        terms.append(OperatorCommutativity(orient1, orient2, lam_orient, skew=True))
    return terms


def total_energy_grad(terms: Sequence[Term], C: np.ndarray) -> tuple[float, np.ndarray]:
    """Sum of the terms' values and gradients at ``C`` (k2, k1)."""
    E, G = terms[0].energy_grad(C)
    for t in terms[1:]:
        e, g = t.energy_grad(C)
        E += e
        G += g
    return E, G


def quadratic_form(terms: Sequence[Term], k1: int, k2: int) -> tuple[np.ndarray, np.ndarray]:
    """Hessian ``H`` (k2 k1, k2 k1) and linear term ``b`` of a sum of terms, ``C``
    row-major: ``E(c) = c^T H c / 2 - b^T c + const``.

    Diagonal (Laplacian) terms are added last, after the coupled ones.
    """
    H = np.zeros((k2, k1, k2, k1))
    b = np.zeros(k2 * k1)
    for t in sorted(terms, key=lambda t: isinstance(t, LaplacianCommutativity)):
        t.add_quadratic(H, b)
    return H.reshape(k2 * k1, k2 * k1), b


def fmap_energy(C: np.ndarray, A: np.ndarray, B: np.ndarray, mask: Optional[np.ndarray] = None,
                lam_lap: float = 0.0, ops1: Optional[np.ndarray] = None,
                ops2: Optional[np.ndarray] = None, lam_desc_comm: float = 0.0,
                orient1: Optional[np.ndarray] = None, orient2: Optional[np.ndarray] = None,
                lam_orient: float = 0.0, w_descr: float = 1.0) -> float:
    """Value of the energy minimised by :func:`~ncpkit.fmaps.solve_fmap` (each term with a
    factor 1/2).

    The weights are used as given: to evaluate the energy of a ``normalize_weights=True``
    solve, pass the effective weights ``w / tau`` (see :func:`energy_normalizers`).
    """
    terms = energy_terms(A, B, mask, lam_lap, ops1, ops2, lam_desc_comm, orient1, orient2,
                         lam_orient, w_descr)
    return float(total_energy_grad(terms, np.asarray(C, float))[0])


def _energy_grad(C, A, B, mask, lam_lap, ops1, ops2, lam_dc, or1, or2, lam_or, w_descr):
    """Energy and gradient from the positional weights (kept for tests)."""
    return total_energy_grad(energy_terms(A, B, mask, lam_lap, ops1, ops2, lam_dc, or1, or2,
                                          lam_or, w_descr), C)


def _quadratic_form(A, B, D, lam_lap, ops1, ops2, lam_dc, or1, or2, lam_or, w_descr):
    """:func:`quadratic_form` from the positional weights (kept for tests)."""
    terms = energy_terms(A, B, D, lam_lap, ops1, ops2, lam_dc, or1, or2, lam_or, w_descr)
    return quadratic_form(terms, A.shape[0], B.shape[0])


def effective_n_descriptors(*spectral_descr: np.ndarray) -> float:
    """Effective number of independent descriptors, ``(tr G)^2 / ||G||_F^2``.

    ``G = A[1:]^T A[1:]`` is the Gram matrix of the spectral descriptors without the
    constant mode; the value is averaged over the arrays given (one per shape). It is ``p``
    for ``p`` orthogonal descriptors of equal norm and ``1`` for ``p`` copies of one.

    Parameters
    ----------
    *spectral_descr : ndarray of shape (k, p)
        Spectral descriptors (``A`` and ``B`` of :func:`solve_fmap`).
    """
    vals = []
    for F in spectral_descr:
        F = np.asarray(F, float)[1:]
        gram = F.T @ F
        den = float(np.sum(gram * gram))
        vals.append(float(np.trace(gram)) ** 2 / den if den > 0 else 1.0)
    return float(np.mean(vals)) if vals else 1.0


def energy_normalizers(A: np.ndarray, B: np.ndarray, mask: Optional[np.ndarray] = None,
                       descr_ops: Optional[Sequence[np.ndarray]] = None,
                       orient_ops: Optional[Sequence[np.ndarray]] = None
                       ) -> tuple[float, float, float, float]:
    """Per-term scales ``tau`` of the fmap energy (pyFM's "canonical" normalisation).

    With ``normalize_weights=True``, :func:`solve_fmap` divides each weight by the sum of
    the weights and then by its term's ``tau``, so that the weights are relative and do
    not depend on the number of descriptors, the basis size or the descriptors' scale.
    With ``m = min(k1, k2)`` and ``p_eff`` from :func:`effective_n_descriptors` (of ``A``
    and ``B``)::

        tau_descr  = m / k1 * ||A[1:]||_F^2 / p_eff            (constant mode left out)
        tau_lap    = m / (k1 k2) * sum_ij mask_ij
        tau_dcomm  = m / (k1 k2) * sum_p (k2 ||O1_p||^2 + k1 ||O2_p||^2
                                          - 2 tr O1_p tr O2_p) / p_eff
        tau_orient = m / (k1 k2) * sum_p (k2 ||R1_p||^2 + k1 ||R2_p||^2) / p_eff

    ``tau_dcomm`` is the expected value of the commutativity term over random
    orthogonal-like maps (the cross term vanishes for antisymmetric orientation
    operators). A term that is absent or degenerate (zero, or a commutativity sum that
    cancels to ``<= 1e-12`` of its positive part) gets ``tau = 1``. This is the
    normalisation of pyFM >= 1.3 (``pyFM.optimize.weights.canonical_taus``), reimplemented.

    Parameters
    ----------
    A : ndarray of shape (k1, p)
    B : ndarray of shape (k2, p)
    mask : ndarray of shape (k2, k1), optional
        The Laplacian mask as used in the energy.
    descr_ops, orient_ops : pair of ndarrays of shapes (q, k1, k1), (q, k2, k2), optional

    Returns
    -------
    tau_descr, tau_lap, tau_dcomm, tau_orient : float
    """
    A = np.asarray(A, float)
    p_eff = max(effective_n_descriptors(A, B), 1e-12)
    terms: list[Optional[Term]] = [
        DescriptorPreservation(A, np.asarray(B, float)),
        None if mask is None else LaplacianCommutativity(np.asarray(mask, float)),
        None if descr_ops is None else OperatorCommutativity(
            *(np.asarray(o, float) for o in descr_ops)),
        None if orient_ops is None else OperatorCommutativity(
            *(np.asarray(o, float) for o in orient_ops), skew=True),
    ]
    tau = [1.0 if t is None else t.scale(p_eff) for t in terms]
    return tau[0], tau[1], tau[2], tau[3]
