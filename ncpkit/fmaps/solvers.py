"""Functional-map solvers: the regularised least-squares energy of the NCP supplement.

Conventions (see ``DEVELOPERS.md``): ``C_12`` has shape ``(k2, k1)`` and maps spectral
coefficients of shape 1 to shape 2, ``a2 = C_12 @ a1``. Spectral descriptors are
``A = Phi1^+ F`` of shape ``(k1, d)`` and ``B = Phi2^+ G`` of shape ``(k2, d)``.

The energy (supplement, eq. ``fmap_energy``) is::

    E(C) = ||C A - B||^2 + lam * sum_ij mask_ij C_ij^2

where ``mask_ij`` is a Laplacian-commutativity mask. With the squared-difference mask
``(mu2_i - mu1_j)^2`` the penalty equals ``||C Delta_1 - Delta_2 C||^2`` exactly; the
resolvent mask (DPFM / ULRSSM) is a bounded, scale-free version of it. Both are diagonal
in the entries of ``C``, so the energy separates over the rows of ``C``: row ``i`` solves
the ``k1 x k1`` system ``(A A^T + lam diag(mask_i)) c_i = A b_i``.

:func:`solve_fmap_torch` solves all rows (and a leading batch of pairs) at once with a
batched Cholesky factorisation and is differentiable (used inside networks).
:func:`solve_fmap` is the numpy path with the classical extra terms (descriptor
commutativity, orientation preservation, as in pyFM), solved in closed form when only the
Laplacian term is used and with L-BFGS otherwise.
"""

from __future__ import annotations

from typing import Optional, Sequence, Union

import numpy as np
import scipy.sparse as sp

__all__ = [
    "laplacian_mask",
    "solve_fmap_torch",
    "solve_fmap",
    "fmap_energy",
    "energy_normalizers",
    "effective_n_descriptors",
    "constant_coefficient",
    "descriptor_operators",
    "orientation_operators",
    "spectral_descriptors",
]

MaskLike = Union[str, np.ndarray, None]
# L-BFGS evaluates the energy from its dense Hessian up to this many unknowns (k1 k2):
# 4096 unknowns = 134 MB; beyond, from the operators directly
_MAX_HESSIAN_UNKNOWNS = 4096
_MASK_KINDS = ("squared_difference", "resolvent")


# ---------------------------------------------------------------------- masks
def laplacian_mask(evals1, evals2, kind: str = "squared_difference", gamma: float = 0.5):
    """Laplacian-commutativity mask of shape ``(k2, k1)``.

    Parameters
    ----------
    evals1 : array-like or torch.Tensor of shape (k1,) or (batch, k1)
        Laplace-Beltrami eigenvalues of shape 1 (ascending, non-negative).
    evals2 : array-like or torch.Tensor of shape (k2,) or (batch, k2)
        Eigenvalues of shape 2.
    kind : {"squared_difference", "resolvent"}, default="squared_difference"
        ``"squared_difference"``: ``mask_ij = (mu2_i - mu1_j)^2`` (GeomFMaps; the penalty
        ``sum mask_ij C_ij^2`` equals ``||C Delta_1 - Delta_2 C||_F^2``). Its scale is the
        square of the eigenvalues', so ``lam`` depends on the shapes' size and on ``k``.

        ``"resolvent"``: the mask of Ren et al. 2019 used by DPFM and ULRSSM. Eigenvalues are
        divided by the largest of both spectra and raised to ``gamma``; with
        ``g = mu^gamma`` the entries are
        ``(g2_i/(g2_i^2+1) - g1_j/(g1_j^2+1))^2 + (1/(g2_i^2+1) - 1/(g1_j^2+1))^2``,
        bounded by 2 and scale-free, so ``lam`` means "weight relative to the descriptor
        term" (``1e-3`` in the NCP paper for SMAL). The two ``lam`` are not comparable.
    gamma : float, default=0.5
        Resolvent exponent (``"resolvent"`` only).

    Returns
    -------
    mask : ndarray or torch.Tensor of shape (k2, k1) or (batch, k2, k1)
        Same library (numpy / torch) as ``evals1``.
    """
    if kind not in _MASK_KINDS:
        raise ValueError(f"mask kind must be one of {_MASK_KINDS}, got {kind!r}")
    is_torch = _is_tensor(evals1) or _is_tensor(evals2)
    if is_torch:
        import torch

        e1 = torch.as_tensor(evals1)
        e2 = torch.as_tensor(evals2, dtype=e1.dtype, device=e1.device)
        e1, e2 = e1.clamp_min(0), e2.clamp_min(0)
    else:
        e1 = np.clip(np.asarray(evals1, dtype=float), 0, None)
        e2 = np.clip(np.asarray(evals2, dtype=float), 0, None)
    if kind == "squared_difference":
        d = e2[..., :, None] - e1[..., None, :]
        return d * d
    # resolvent: scale by the largest eigenvalue of both shapes (per pair)
    if is_torch:
        scale = torch.maximum(e1.amax(-1, keepdim=True), e2.amax(-1, keepdim=True))
        scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    else:
        scale = np.maximum(e1.max(-1, keepdims=True), e2.max(-1, keepdims=True))
        scale = np.where(scale > 0, scale, 1.0)
    g1 = (e1 / scale) ** gamma
    g2 = (e2 / scale) ** gamma
    g1, g2 = g1[..., None, :], g2[..., :, None]
    re = g2 / (g2 * g2 + 1) - g1 / (g1 * g1 + 1)
    im = 1 / (g2 * g2 + 1) - 1 / (g1 * g1 + 1)
    return re * re + im * im


def _is_tensor(x) -> bool:
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return False
    return isinstance(x, torch.Tensor)


# ---------------------------------------------------------------------- torch
def solve_fmap_torch(A, B, evals1=None, evals2=None, lam: float = 1e-3,
                     mask: MaskLike = "resolvent", *, gamma: float = 0.5,
                     ridge: Optional[float] = None):
    """Differentiable, batched closed-form functional map ``C_12``.

    Minimises ``||C A - B||^2 + lam * sum_ij mask_ij C_ij^2`` row by row: row ``i`` of
    ``C`` solves ``(A A^T + lam diag(mask_i)) c_i = A B_i^T``. All rows of all pairs are
    factorised in one batched Cholesky call (``torch.linalg.cholesky_ex`` +
    ``cholesky_solve``), never with LU: batched LU in torch 2.13 CPU fails or hangs for
    batch >= 2, k >= ~150 with 2 threads.

    Parameters
    ----------
    A : torch.Tensor of shape (k1, d) or (batch, k1, d)
        Spectral descriptors of shape 1, ``Phi1^+ F``.
    B : torch.Tensor of shape (k2, d) or (batch, k2, d)
        Spectral descriptors of shape 2, ``Phi2^+ G``.
    evals1, evals2 : torch.Tensor of shape (k1,) / (k2,) or batched, optional
        Eigenvalues; needed unless ``lam == 0`` or ``mask`` is a tensor. Treated as
        constants (no gradient flows into them).
    lam : float, default=1e-3
        Weight of the Laplacian term; ``0`` gives the plain least-squares map
        ``C = B A^+``.
    mask : {"resolvent", "squared_difference"} or torch.Tensor of shape (k2, k1), default="resolvent"
        See :func:`laplacian_mask`.
    gamma : float, default=0.5
        Resolvent exponent.
    ridge : float, optional
        Relative Tikhonov term ``ridge * mean(diag(A A^T))`` added to every system. By
        default none is added unless a factorisation fails (``A A^T`` singular, e.g.
        ``lam=0`` with fewer descriptors than eigenvectors, or a mask entry of zero on a
        rank-deficient row): then ``1e-10`` is tried, then ``1e-8``, ... up to ``1e-2``.
        A tiny ridge picks the minimum-norm-like solution among the exact minimisers.

    Returns
    -------
    C : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
        Same dtype and device as ``A``.

    Notes
    -----
    Memory is ``batch * k2 * k1^2`` numbers for the stacked systems (64 MB per pair at
    ``k=200`` in float64).
    """
    import torch

    if not (torch.is_tensor(A) and torch.is_tensor(B)):
        raise TypeError("solve_fmap_torch expects torch tensors A and B; use solve_fmap for "
                        "numpy arrays")
    unbatched = A.dim() == 2
    if A.dim() not in (2, 3) or B.dim() != A.dim():
        raise ValueError(f"A and B must both be (k, d) or (batch, k, d), got {tuple(A.shape)} "
                         f"and {tuple(B.shape)}")
    if unbatched:
        A, B = A[None], B[None]
    if A.shape[-1] != B.shape[-1] or A.shape[0] != B.shape[0]:
        raise ValueError("A (k1, d) and B (k2, d) must have the same number of descriptors d "
                         f"and batch size, got {tuple(A.shape)} and {tuple(B.shape)}")
    bsz, k1, _ = A.shape
    k2 = B.shape[1]
    if lam < 0:
        raise ValueError(f"lam must be >= 0, got {lam}")

    AAt = A @ A.transpose(1, 2)  # (b, k1, k1)
    BAt = B @ A.transpose(1, 2)  # (b, k2, k1): row i is the right-hand side of row i
    if lam > 0:
        D = _torch_mask(mask, evals1, evals2, gamma, A, k1, k2)  # (b or 1, k2, k1)
        D = D.expand(bsz, k2, k1)
        systems = AAt[:, None] + lam * torch.diag_embed(D)  # (b, k2, k1, k1)
    else:
        systems = AAt[:, None].expand(bsz, k2, k1, k1)
    rhs = BAt[..., None]  # (b, k2, k1, 1)

    scale = AAt.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(torch.finfo(A.dtype).tiny)
    scale = scale[:, None, None, None]
    eye = torch.eye(k1, dtype=A.dtype, device=A.device)
    tries = [ridge] if ridge is not None else [0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2]
    for r in tries:
        S = systems + (r * scale) * eye if r else systems
        L, info = torch.linalg.cholesky_ex(S)
        if not bool((info > 0).any()):
            break
    else:
        raise np.linalg.LinAlgError(
            "solve_fmap_torch: the normal equations are not positive definite even with a "
            f"ridge of {tries[-1]:g}; check A for NaNs or all-zero descriptors")
    C = torch.cholesky_solve(rhs, L)[..., 0]  # (b, k2, k1)
    return C[0] if unbatched else C


def _torch_mask(mask, evals1, evals2, gamma, ref, k1, k2):
    import torch

    if torch.is_tensor(mask) or isinstance(mask, np.ndarray):
        D = torch.as_tensor(mask, dtype=ref.dtype, device=ref.device)
    else:
        if evals1 is None or evals2 is None:
            raise ValueError("evals1 and evals2 are needed for a Laplacian mask (lam > 0)")
        e1 = torch.as_tensor(evals1, dtype=ref.dtype, device=ref.device).detach()
        e2 = torch.as_tensor(evals2, dtype=ref.dtype, device=ref.device).detach()
        if e1.shape[-1] < k1 or e2.shape[-1] < k2:
            raise ValueError(f"need {k1} eigenvalues for shape 1 and {k2} for shape 2, got "
                             f"{e1.shape[-1]} and {e2.shape[-1]}")
        D = laplacian_mask(e1[..., :k1], e2[..., :k2], kind=mask or "resolvent", gamma=gamma)
    if D.shape[-2:] != (k2, k1):
        raise ValueError(f"mask must have shape (k2, k1) = ({k2}, {k1}), got {tuple(D.shape)}")
    return D if D.dim() == 3 else D[None]


# ---------------------------------------------------------------------- numpy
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


def fmap_energy(C: np.ndarray, A: np.ndarray, B: np.ndarray, mask: Optional[np.ndarray] = None,
                lam_lap: float = 0.0, ops1: Optional[np.ndarray] = None,
                ops2: Optional[np.ndarray] = None, lam_desc_comm: float = 0.0,
                orient1: Optional[np.ndarray] = None, orient2: Optional[np.ndarray] = None,
                lam_orient: float = 0.0, w_descr: float = 1.0) -> float:
    """Value of the energy minimised by :func:`solve_fmap` (each term with a factor 1/2).

    The weights are used as given: to evaluate the energy of a ``normalize_weights=True``
    solve, pass the effective weights ``w / tau`` (see :func:`energy_normalizers`).
    """
    return float(_energy_grad(np.asarray(C, float), A, B, mask, lam_lap, ops1, ops2,
                              lam_desc_comm, orient1, orient2, lam_orient, w_descr)[0])


def _energy_grad(C, A, B, mask, lam_lap, ops1, ops2, lam_dc, or1, or2, lam_or, w_descr):
    R = C @ A - B
    E = 0.5 * w_descr * np.sum(R * R)
    G = w_descr * R @ A.T
    if lam_lap and mask is not None:
        E += 0.5 * lam_lap * np.sum(mask * C * C)
        G += lam_lap * mask * C
    for lam, o1, o2 in ((lam_dc, ops1, ops2), (lam_or, or1, or2)):
        if lam and o1 is not None:
            Rc = C[None] @ o1 - o2 @ C[None]  # (p, k2, k1)
            E += 0.5 * lam * np.sum(Rc * Rc)
            G += lam * np.sum(Rc @ o1.transpose(0, 2, 1) - o2.transpose(0, 2, 1) @ Rc, axis=0)
    return E, G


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
    k1, k2 = A.shape[0], np.asarray(B).shape[0]
    m = min(k1, k2)
    p_eff = max(effective_n_descriptors(A, B), 1e-12)

    def pos(v):
        return float(v) if v > 0 else 1.0

    def ops_tau(ops, skew):
        if ops is None:
            return 1.0
        o1, o2 = (np.asarray(o, float) for o in ops)
        positive = k2 * float(np.sum(o1 * o1)) + k1 * float(np.sum(o2 * o2))
        total = positive
        if not skew:
            tr1 = np.trace(o1, axis1=1, axis2=2)
            tr2 = np.trace(o2, axis1=1, axis2=2)
            total = max(positive - 2.0 * float(np.sum(tr1 * tr2)), 0.0)
        if total <= 1e-12 * positive:
            return 1.0
        return total * m / (k1 * k2) / p_eff

    tau_descr = pos(m * float(np.sum(A[1:] ** 2)) / k1 / p_eff)
    tau_lap = pos(m * float(np.sum(mask)) / (k1 * k2)) if mask is not None else 1.0
    return tau_descr, tau_lap, ops_tau(descr_ops, False), ops_tau(orient_ops, True)


def constant_coefficient(evecs1: np.ndarray, evecs2: np.ndarray, area1: float,
                         area2: float) -> float:
    """``C_12[0, 0]`` of any area-preserving map: ``sign * sqrt(area2 / area1)``.

    The constant function 1 has coefficient ``<1, phi_0>_M = +-sqrt(area)`` on each shape
    (the sign is that of the computed first eigenvector), and every point-to-point map sends
    it to the constant 1; pass the value as ``constant_coef`` of :func:`solve_fmap`.
    """
    s = np.sign(float(np.asarray(evecs1)[0, 0]) * float(np.asarray(evecs2)[0, 0])) or 1.0
    return float(s * np.sqrt(float(area2) / float(area1)))


def _quadratic_form(A, B, D, lam_lap, ops1, ops2, lam_dc, or1, or2, lam_or, w_descr):
    """Hessian ``H`` (k2 k1, k2 k1) and linear term ``b`` of the energy, ``C`` row-major.

    ``E(c) = c^T H c / 2 - b^T c + const``. With ``vec(X Y Z) = (X kron Z^T) vec(Y)`` for
    row-major vectorisation, ``||C O1 - O2 C||^2`` has Hessian
    ``I kron O1 O1^T + O2^T O2 kron I - O2 kron O1 - O2^T kron O1^T``, summed over operators
    with one einsum (never a loop over the ``k2 k1`` unknowns).
    """
    k1, k2 = A.shape[0], B.shape[0]
    n = k1 * k2
    H = np.zeros((k2, k1, k2, k1))
    i2, i1 = np.arange(k2), np.arange(k1)
    # descriptor term: rows of C are independent, each with Hessian w A A^T
    H[i2, :, i2, :] += w_descr * (A @ A.T)
    b = (w_descr * (B @ A.T)).ravel()
    for lam, o1, o2 in ((lam_dc, ops1, ops2), (lam_or, or1, or2)):
        if not lam or o1 is None:
            continue
        S1 = np.einsum("pij,pkj->ik", o1, o1)  # sum O1 O1^T (k1, k1)
        S2 = np.einsum("pji,pjk->ik", o2, o2)  # sum O2^T O2 (k2, k2)
        # sum_p O2_p kron O1_p as (a, b, c, d): one GEMM over the operator index
        K = np.tensordot(o2, o1, axes=([0], [0])).transpose(0, 2, 1, 3)
        H[i2, :, i2, :] += lam * S1
        H[:, i1, :, i1] += lam * S2  # (k1, k2, k2) block: S2 kron I
        H -= lam * (K + K.transpose(2, 3, 0, 1))
    H = H.reshape(n, n)
    if lam_lap and D is not None:
        H[np.arange(n), np.arange(n)] += lam_lap * D.ravel()
    return H, b


def solve_fmap(A: np.ndarray, B: np.ndarray, evals1: Optional[np.ndarray] = None,
               evals2: Optional[np.ndarray] = None, *, lam_lap: float = 1e-3,
               mask: MaskLike = "squared_difference", gamma: float = 0.5,
               w_descr: float = 1.0,
               lam_desc_comm: float = 0.0, descr_ops: Optional[Sequence[np.ndarray]] = None,
               lam_orient: float = 0.0, orient_ops: Optional[Sequence[np.ndarray]] = None,
               normalize_weights: bool = False, constant_coef: Optional[float] = None,
               optimizer: str = "lbfgs", init: str = "closed_form",
               C0: Optional[np.ndarray] = None, maxiter: int = 15000,
               factr: float = 1e7, pgtol: Optional[float] = None,
               ridge: Optional[float] = None) -> np.ndarray:
    """Functional map ``C_12`` (k2, k1) from spectral descriptors (numpy, pyFM-style).

    Minimises ``w_descr/2 ||C A - B||^2 + lam_lap/2 sum mask * C^2
    + lam_desc_comm/2 sum_p ||C O1_p - O2_p C||^2 + lam_orient/2 sum_p ||C R1_p - R2_p C||^2``.
    With only the first two terms the solution is exact and row-separable (one batched
    ``k1 x k1`` Cholesky solve per row). With commutativity terms (or a fixed first
    column) the energy is still quadratic but couples all entries; it is minimised with
    ``scipy.optimize.fmin_l_bfgs_b`` and the analytic gradient (``optimizer="lbfgs"``,
    as pyFM) or exactly by one ``k1 k2`` Cholesky solve of the normal equations
    (``optimizer="exact"``, for small maps: the Hessian has ``(k1 k2)^2`` entries).

    To reproduce pyFM's ``FunctionalMapping.fit`` (pyFM >= 1.3): ``normalize_weights=True``,
    ``mask="resolvent"``, the weights of pyFM as ``w_descr, lam_lap, lam_desc_comm,
    lam_orient``, ``constant_coef=constant_coefficient(...)``, ``init="zeros"`` and the
    default ``factr=1e7`` / ``pgtol=1e-5``; ``A``, ``B`` and the operators built from
    descriptors L2-normalised on the surface.

    Parameters
    ----------
    A : ndarray of shape (k1, d)
        ``Phi1^+ F``.
    B : ndarray of shape (k2, d)
        ``Phi2^+ G``.
    evals1, evals2 : ndarray of shape (>= k1,) and (>= k2,), optional
        Eigenvalues; needed for a named ``mask`` with ``lam_lap > 0``.
    lam_lap : float, default=1e-3
        Laplacian-commutativity weight (its meaning depends on ``mask``).
    mask : {"squared_difference", "resolvent"} or ndarray of shape (k2, k1)
        See :func:`laplacian_mask`.
    gamma : float, default=0.5
        Resolvent exponent.
    w_descr : float, default=1.0
        Weight of the descriptor-preservation term.
    lam_desc_comm : float, default=0.0
        Weight of descriptor commutativity; needs ``descr_ops = (O1, O2)``, arrays of shape
        (p, k1, k1) and (p, k2, k2) from :func:`descriptor_operators`.
    lam_orient : float, default=0.0
        Weight of the orientation term; needs ``orient_ops = (R1, R2)`` from
        :func:`orientation_operators`.
    normalize_weights : bool, default=False
        Make the weights relative: divide each by the sum of the four weights and by its
        term's scale ``tau`` (:func:`energy_normalizers`). Only the ratios of the weights
        then matter, and they keep their meaning across basis sizes, descriptor counts
        and shapes. ``False`` uses the weights as absolute factors.
    constant_coef : float, optional
        Fix the first column of ``C`` to ``(constant_coef, 0, ..., 0)``: the constant
        function is mapped to the constant function (see :func:`constant_coefficient`).
        pyFM does this. The closed form is then not used.
    optimizer : {"lbfgs", "exact"}, default="lbfgs"
        How the coupled quadratic energy is minimised. ``"lbfgs"`` stops on ``factr`` /
        ``pgtol`` like pyFM (an early-stopped minimiser); ``"exact"`` is the true
        minimiser (needs ``(k1 k2)^2`` floats: 6.5 MB at ``k = 30``).
    init : {"closed_form", "zeros"}, default="closed_form"
        L-BFGS start when ``C0`` is not given: the closed-form map of the first two terms,
        or zeros (pyFM's ``optinit="zeros"``); either way with the fixed column applied.
    C0 : ndarray of shape (k2, k1), optional
        L-BFGS initialisation (overrides ``init``).
    maxiter : int, default=15000
        L-BFGS iteration cap.
    factr : float, default=1e7
        L-BFGS relative tolerance on the energy decrease (scipy's and pyFM's default).
    pgtol : float, optional
        L-BFGS tolerance on the largest gradient entry; default ``1e-5`` (pyFM's) with
        ``normalize_weights=True``, else ``1e-14`` (an absolute gradient test would depend
        on the descriptors' scale: scipy's default often stops at ``x0``).
    ridge : float, optional
        Relative ridge for singular closed-form systems (see :func:`solve_fmap_torch`).

    Returns
    -------
    C_12 : ndarray of shape (k2, k1)
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim != 2 or B.ndim != 2 or A.shape[1] != B.shape[1]:
        raise ValueError(f"A must be (k1, d) and B (k2, d) with the same d, got {A.shape} and "
                         f"{B.shape}")
    if optimizer not in ("lbfgs", "exact"):
        raise ValueError(f"optimizer must be 'lbfgs' or 'exact', got {optimizer!r}")
    if init not in ("closed_form", "zeros"):
        raise ValueError(f"init must be 'closed_form' or 'zeros', got {init!r}")
    if min(w_descr, lam_lap, lam_desc_comm, lam_orient) < 0:
        raise ValueError("solve_fmap: weights must be >= 0")
    k1, k2 = A.shape[0], B.shape[0]
    D = None
    if lam_lap:
        if isinstance(mask, np.ndarray):
            D = np.asarray(mask, float)
        else:
            if evals1 is None or evals2 is None:
                raise ValueError("evals1 and evals2 are needed for a Laplacian mask")
            D = laplacian_mask(np.asarray(evals1)[:k1], np.asarray(evals2)[:k2],
                               kind=mask or "squared_difference", gamma=gamma)
        if D.shape != (k2, k1):
            raise ValueError(f"mask must have shape ({k2}, {k1}), got {D.shape}")
    use_dc = lam_desc_comm > 0
    use_or = lam_orient > 0
    ops1 = ops2 = or1 = or2 = None
    if use_dc:
        if descr_ops is None:
            raise ValueError("lam_desc_comm > 0 needs descr_ops=(O1, O2)")
        ops1, ops2 = (np.asarray(o, float) for o in descr_ops)
        _check_ops(ops1, ops2, k1, k2, "descr_ops")
    if use_or:
        if orient_ops is None:
            raise ValueError("lam_orient > 0 needs orient_ops=(R1, R2)")
        or1, or2 = (np.asarray(o, float) for o in orient_ops)
        _check_ops(or1, or2, k1, k2, "orient_ops")
    w_d, w_l, w_dc, w_or = float(w_descr), float(lam_lap), float(lam_desc_comm), float(lam_orient)
    if normalize_weights:
        total = w_d + w_l + w_dc + w_or
        if total <= 0:
            raise ValueError("normalize_weights=True needs at least one positive weight")
        taus = energy_normalizers(A, B, D, (ops1, ops2) if use_dc else None,
                                  (or1, or2) if use_or else None)
        w_d, w_l, w_dc, w_or = (w / total / t for w, t in zip((w_d, w_l, w_dc, w_or), taus))
        if pgtol is None:
            pgtol = 1e-5
    if pgtol is None:
        pgtol = 1e-14
    coupled = use_dc or use_or or constant_coef is not None
    C = None
    if not coupled or (init == "closed_form" and C0 is None and optimizer == "lbfgs"):
        # closed form: (w A A^T + lam diag(D_i)) c_i = w A B_i
        AAt = w_d * (A @ A.T)
        systems = np.broadcast_to(AAt, (k2, k1, k1)).copy()
        if D is not None:
            idx = np.arange(k1)
            systems[:, idx, idx] += w_l * D
        C = _batched_spd_solve(systems, w_d * (B @ A.T), ridge)
        if not coupled:
            return C
    args = (A, B, D, w_l, ops1, ops2, w_dc, or1, or2, w_or, w_d)
    fixed = np.zeros(k2 * k1, dtype=bool)
    fixed_val = np.zeros(0)
    if constant_coef is not None:
        fixed.reshape(k2, k1)[:, 0] = True
        fixed_val = np.zeros(k2)  # row-major order of the fixed entries: C[0, 0], C[1, 0], ...
        fixed_val[0] = float(constant_coef)
    if optimizer == "exact":
        H, b = _quadratic_form(*args)
        x = np.zeros(k2 * k1)
        x[fixed] = fixed_val
        free = ~fixed
        rhs = b[free] - H[np.ix_(free, fixed)] @ x[fixed]
        x[free] = _batched_spd_solve(H[np.ix_(free, free)][None], rhs[None], ridge)[0]
        return x.reshape(k2, k1)

    from scipy.optimize import fmin_l_bfgs_b

    if C0 is not None:
        x0 = np.array(C0, dtype=float)
        if x0.shape != (k2, k1):
            raise ValueError(f"C0 must have shape ({k2}, {k1}), got {x0.shape}")
    elif init == "zeros":
        x0 = np.zeros((k2, k1))
    else:
        x0 = np.array(C)
    x0 = x0.ravel()
    x0[fixed] = fixed_val

    if k1 * k2 <= _MAX_HESSIAN_UNKNOWNS:
        # the energy is quadratic: evaluate it from its Hessian (one (k1 k2)^2 mat-vec per
        # call instead of 4 p matrix products); same values up to rounding
        H, b = _quadratic_form(*args)
        E0 = float(_energy_grad(np.zeros((k2, k1)), *args)[0])

        def fun(x):
            Hx = H @ x
            G = Hx - b
            E = 0.5 * float(x @ Hx) - float(b @ x) + E0
            G[fixed] = 0.0  # fixed entries never move (pyFM zeroes the same gradient column)
            return E, G
    else:
        def fun(x):
            E, G = _energy_grad(x.reshape(k2, k1), *args)
            G = G.ravel()
            G[fixed] = 0.0
            return E, G

    x, _, _ = fmin_l_bfgs_b(fun, x0, maxiter=maxiter, factr=factr, pgtol=pgtol)
    return x.reshape(k2, k1)


def _check_ops(o1, o2, k1, k2, name):
    if o1.ndim == 2:
        raise ValueError(f"{name} must be stacks of operators (p, k, k)")
    if o1.shape[1:] != (k1, k1) or o2.shape[1:] != (k2, k2) or len(o1) != len(o2):
        raise ValueError(f"{name}: expected shapes (p, {k1}, {k1}) and (p, {k2}, {k2}), got "
                         f"{o1.shape} and {o2.shape}")


def _batched_spd_solve(systems: np.ndarray, rhs: np.ndarray, ridge: Optional[float]):
    """Solve ``systems[i] x_i = rhs[i]`` for SPD systems, adding a ridge when singular."""
    from scipy.linalg import cho_solve

    k1 = systems.shape[-1]
    scale = max(float(np.trace(systems[0])) / k1, np.finfo(float).tiny)
    tries = [ridge] if ridge is not None else [0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2]
    for r in tries:
        S = systems + (r * scale) * np.eye(k1) if r else systems
        try:
            Lc = np.linalg.cholesky(S)  # batched; raises on any non-PD system
        except np.linalg.LinAlgError:
            continue
        out = np.empty_like(rhs)
        for i in range(len(S)):  # k2 triangular solves of size k1 (not a per-vertex loop)
            out[i] = cho_solve((Lc[i], True), rhs[i])
        return out
    raise np.linalg.LinAlgError("solve_fmap: normal equations are not positive definite even "
                                f"with a ridge of {tries[-1]:g}; check the descriptors")
