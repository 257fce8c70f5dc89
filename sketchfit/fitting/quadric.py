"""Maximum a-posteriori quadric fitting with a sphere prior (paper, "Fitting a Quadric").

A quadric is the zero set of ``z^T A z + b^T z + c`` with ``A`` symmetric.
The paper (after Beale et al. 2016, "Fitting quadrics with a Bayesian prior")
stacks the ten coefficients as

    psi = [a11, a22, a33, a12, a13, a23, b1, b2, b3, c]

with monomials ``x = [z1^2, z2^2, z3^2, 2 z1 z2, 2 z1 z3, 2 z2 z3, z1, z2, z3, 1]``
(so ``x . psi`` is exactly the quadric's value), and takes the MAP estimate

    psi = (sigma^2 X^T X + [[J, 0], [0, 0]])^-1 [J vec(A0); 0].

Decisions on the paper's text:

- The paper prints the right-hand side as ``[1; 0]``.  Beale et al.'s
  reference implementation uses ``pinv(sigma^2 S + E) [vec(Mu); 0]`` with
  ``Mu = I``: the prior mean of ``A`` is the identity (a sphere), whose
  6-vector in the order above is ``(1, 1, 1, 0, 0, 0)``, and the prior enters
  the right-hand side through its precision ``J``.  We use that; the printed
  all-ones vector would put a prior mean of 1 on the off-diagonal terms, which
  is not a sphere.  (With ``J = I`` the two coincide on the diagonal.)
- This is the minimiser of ``sigma^2 |X psi|^2 + (a - a0)^T J (a - a0)``:
  ridge regression of the algebraic residual that pulls ``A`` towards the
  identity, with ``b`` and ``c`` free.  The prior also fixes the otherwise
  arbitrary scale of ``psi``.
- Units: ``|X psi|^2`` depends on the units and on the number of points, the
  prior does not.  :func:`fit_quadric_map` therefore (by default) centres the
  points, divides by their RMS radius and uses the *mean* ``X^T X / n``, so
  that one value of ``sigma`` means the same for a sparse or a dense cloud in
  any units; A, b, c are mapped back to the world.  With ``normalise=False``
  it is the paper's formula literally (``sigma`` applied to the raw sum), which
  :func:`fit_quadric_map_direct` also computes, as the exactness reference.

The default ``sigma`` (:data:`DEFAULT_SIGMA` = 30) was chosen by an experiment
(``python3 benchmarks/bench_fitting.py --sigma-sweep``; 2000 points, 10
seeds, noise 0.5/1/2 % of the mean radius, sigma in 1..100 normalised units,
plain algebraic least squares for comparison).  Median max-radius error:

- a quarter of an ellipsoid with radii (1, 0.9, 0.8) (a 90 degree lune, pole
  to pole): sigma 3: 13 %, 10: 4 %, 30: 1.0 / 2.4 / 7.6 %, 100: 0.5 / 1.9 / 7.6 %;
- a 45 degree cap of a sphere: sigma 3: 1 / 4 / 13 %, 30: 25 / 53 / 75 %;
- caps of 10-20 degrees: every MAP fit (any sigma) is an ellipsoid, while
  plain least squares gives a hyperboloid in 10-90 % of the seeds.

So the prior always does what the paper wants it for (no two-sheeted or
open quadrics from a small patch), but the sphere bias is a real trade-off:
small sigma is right for sphere-like caps, large sigma for elongated
ellipsoids seen over a large part.  30 is the smallest value that keeps
quarter surfaces of mildly elongated ellipsoids within ~3 % at 1 % noise;
for a small, sphere-like cap pass a smaller ``sigma`` (3-5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Default prior parameter of :func:`fit_quadric_map` (normalised units: points
#: centred, unit RMS radius, mean monomial scatter).  See the module docstring.
DEFAULT_SIGMA = 30.0

#: ``vec(I)`` in the paper's coefficient order (a11, a22, a33, a12, a13, a23).
SPHERE_PRIOR_MEAN = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def quadric_monomials(points) -> np.ndarray:
    """The paper's monomial vectors ``x_i``, one row per point.

    Parameters
    ----------
    points : (n, 3) float
        Points ``z_i``.

    Returns
    -------
    X : (n, 10) float
        Rows ``[z1^2, z2^2, z3^2, 2 z1 z2, 2 z1 z3, 2 z2 z3, z1, z2, z3, 1]``,
        so that ``X @ psi`` is the quadric evaluated at the points.
    """
    z = np.asarray(points, dtype=float).reshape(-1, 3)
    x, y, w = z[:, 0], z[:, 1], z[:, 2]
    out = np.empty((len(z), 10))
    out[:, 0] = x * x
    out[:, 1] = y * y
    out[:, 2] = w * w
    out[:, 3] = 2 * x * y
    out[:, 4] = 2 * x * w
    out[:, 5] = 2 * y * w
    out[:, 6:9] = z
    out[:, 9] = 1.0
    return out


def _psi_to_abc(psi):
    psi = np.asarray(psi, dtype=float)
    a11, a22, a33, a12, a13, a23 = psi[:6]
    A = np.array([[a11, a12, a13], [a12, a22, a23], [a13, a23, a33]])
    return A, psi[6:9].copy(), float(psi[9])


@dataclass
class Quadric:
    """The quadric ``z^T A z + b^T z + c = 0`` in world coordinates.

    Attributes
    ----------
    A : (3, 3) float
        Symmetric.
    b : (3,) float
    c : float
    """

    A: np.ndarray
    b: np.ndarray
    c: float

    @classmethod
    def from_psi(cls, psi) -> Quadric:
        """From the paper's 10-vector ``[a11, a22, a33, a12, a13, a23, b1, b2, b3, c]``."""
        A, b, c = _psi_to_abc(psi)
        return cls(A, b, c)

    @property
    def psi(self) -> np.ndarray:
        """(10,) float: ``[a11, a22, a33, a12, a13, a23, b1, b2, b3, c]``."""
        A = self.A
        return np.array([A[0, 0], A[1, 1], A[2, 2], A[0, 1], A[0, 2], A[1, 2], *self.b, self.c])

    def evaluate(self, points) -> np.ndarray:
        """Algebraic value ``z^T A z + b^T z + c`` at each point, (n,) float."""
        z = np.asarray(points, dtype=float).reshape(-1, 3)
        return np.einsum("ij,jk,ik->i", z, self.A, z) + z @ self.b + self.c

    def gradient(self, points) -> np.ndarray:
        """Gradient ``2 A z + b`` at each point, (n, 3) float."""
        z = np.asarray(points, dtype=float).reshape(-1, 3)
        return 2 * z @ self.A + self.b

    def sampson_distance(self, points) -> np.ndarray:
        """First-order orthogonal distance ``|f| / |grad f|`` (scene units), (n,) float."""
        g = np.linalg.norm(self.gradient(points), axis=1)
        return np.abs(self.evaluate(points)) / np.maximum(g, np.finfo(float).tiny)

    def principal_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigen-decomposition of ``A``.

        Returns
        -------
        eigenvalues : (3,) float
            Ascending.
        axes : (3, 3) float
            Unit eigenvectors as rows, ``axes[k]`` for ``eigenvalues[k]``.
        """
        w, v = np.linalg.eigh(0.5 * (self.A + self.A.T))
        return w, v.T

    @property
    def center(self) -> np.ndarray | None:
        """``mu = -A^-1 b / 2`` (the paper's ``b = -2 A mu``), or None if ``A`` is singular."""
        w = np.linalg.eigvalsh(self.A)
        if not np.all(np.isfinite(w)) or np.min(np.abs(w)) <= 1e-12 * np.max(np.abs(w), initial=0.0):
            return None
        return -0.5 * np.linalg.solve(self.A, self.b)

    def ellipsoid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
        """Centre, axes and radii if this quadric is a real ellipsoid, else a reason.

        Writes the quadric as ``(z - mu)^T (A / tau) (z - mu) = 1`` with
        ``tau = mu^T A mu - c``; it is a real ellipsoid when ``A / tau`` is
        positive definite.

        Returns
        -------
        (center (3,), axes (3, 3) rows, radii (3,)) or str
            Axes sorted by decreasing radius; a str says why it is not an ellipsoid.
        """
        if not (np.all(np.isfinite(self.A)) and np.all(np.isfinite(self.b)) and np.isfinite(self.c)):
            return "the quadric's coefficients are not finite"
        mu = self.center
        if mu is None:
            return "A is singular: the quadric has no centre (a cylinder, paraboloid or plane, not an ellipsoid)"
        tau = float(mu @ self.A @ mu - self.c)
        w, axes = self.principal_axes()
        if tau == 0.0:
            return "the quadric is degenerate (a cone or a point): (z - mu)^T A (z - mu) = 0"
        w = w / tau
        if np.any(w <= 0):
            signs = "".join("+" if x > 0 else "-" for x in w)
            return (
                f"not an ellipsoid: the normalised A has eigenvalues of signs {signs} "
                "(a hyperboloid or an empty quadric)"
            )
        radii = 1.0 / np.sqrt(w)
        if not np.all(np.isfinite(radii)):
            return "not an ellipsoid: the radii are not finite"
        order = np.argsort(-radii)
        axes = axes[order]
        # A right-handed frame, so meshes built in it keep their winding.
        if np.linalg.det(axes) < 0:
            axes[2] = -axes[2]
        return mu, axes, radii[order]

    @property
    def is_ellipsoid(self) -> bool:
        """True when the zero set is a real, non-degenerate ellipsoid."""
        return not isinstance(self.ellipsoid(), str)


def monomial_scatter(points, center=None, scale: float = 1.0, chunk: int = 16384) -> np.ndarray:
    """``X^T X`` of the monomials of ``(points - center) / scale``, without forming ``X``.

    Works through the points in blocks so that the (n, 10) monomial matrix
    never exists in full (for 1e5 points that allocation alone costs more
    than the product here).

    Parameters
    ----------
    points : (n, 3) float
    center : (3,) float, optional
        Subtracted first (default: nothing).
    scale : float
        Divided by after centring.
    chunk : int
        Rows per block.

    Returns
    -------
    S : (10, 10) float
    """
    z = np.asarray(points, dtype=float).reshape(-1, 3)
    S = np.zeros((10, 10))
    for i in range(0, len(z), chunk):
        block = z[i : i + chunk]
        if center is not None:
            block = block - center
        if scale != 1.0:
            block = block / scale
        X = quadric_monomials(block)
        S += X.T @ X
    return S


def _prior_matrix(prior_precision) -> np.ndarray:
    if prior_precision is None:
        return np.eye(6)
    J = np.asarray(prior_precision, dtype=float)
    if J.ndim == 0:
        return float(J) * np.eye(6)
    if J.shape == (6,):
        return np.diag(J)
    if J.shape == (6, 6):
        return 0.5 * (J + J.T)
    raise ValueError(f"prior_precision must be a scalar, a (6,) diagonal or a (6, 6) matrix, not shape {J.shape}")


def _solve_psd(M: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Minimum-norm solution of ``M psi = rhs`` for a symmetric PSD 10x10 ``M``.

    The reference implementation uses ``pinv``: the system is singular when
    the points are coplanar (any multiple of the plane's equation can be added
    to b, c at no cost).  A Cholesky solve is tried first (fast, exact on
    well-posed data), the eigen pseudo-inverse when it fails.
    """
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    try:
        factor = cho_factor(M, lower=True, check_finite=False)
        d = np.abs(np.diag(factor[0]))
        if d.min() > 1e-7 * d.max():
            return cho_solve(factor, rhs, check_finite=False)
    except LinAlgError:
        pass
    w, v = np.linalg.eigh(M)
    keep = w > 1e-13 * w.max()
    return v[:, keep] @ ((v[:, keep].T @ rhs) / w[keep])


def fit_quadric_map_direct(points, sigma: float, prior_precision=None) -> np.ndarray:
    """The paper's MAP formula, literally: no centring, no scaling, ``np.linalg.inv``.

    ``psi = inv(sigma^2 X^T X + [[J, 0], [0, 0]]) [J vec(I); 0]``

    Reference for exactness tests and the speed benchmark only; use
    :func:`fit_quadric_map` for real data.

    Parameters
    ----------
    points : (n, 3) float
    sigma : float
        The paper's prior parameter (applied to the raw sum ``X^T X``).
    prior_precision : None, float, (6,) or (6, 6) float
        ``J``; None is the identity.

    Returns
    -------
    psi : (10,) float
    """
    X = quadric_monomials(points)
    J = _prior_matrix(prior_precision)
    E = np.zeros((10, 10))
    E[:6, :6] = J
    rhs = np.zeros(10)
    rhs[:6] = J @ SPHERE_PRIOR_MEAN
    return np.linalg.inv(sigma**2 * (X.T @ X) + E) @ rhs


def fit_quadric_map(points, sigma: float = DEFAULT_SIGMA, prior_precision=None, normalise: bool = True) -> Quadric:
    """MAP quadric with a sphere prior (paper, Beale et al. 2016).

    Parameters
    ----------
    points : (n, 3) float
        World coordinates, any units.
    sigma : float
        Data weight against the sphere prior: smaller is rounder.  With
        ``normalise=True`` it is in normalised units (see below) and the
        default :data:`DEFAULT_SIGMA` was chosen by experiment (module
        docstring).  ``sigma -> inf`` tends to ``M^-1 [vec(I); 0]``, i.e.
        algebraic least squares under the trace constraint
        ``a11 + a22 + a33 = 1``: close to, but not exactly, the plain
        smallest singular vector of ``X`` (:func:`fit_quadric_lstsq`).
    prior_precision : None, float, (6,) or (6, 6) float
        ``J``, the precision of the prior on ``(a11, a22, a33, a12, a13, a23)``
        around the identity; None is the identity.
    normalise : bool
        True (default): centre the points on their mean, divide by their RMS
        radius ``s`` and use the mean scatter ``X^T X / n``; i.e. solve the
        paper's formula for the normalised points with ``sigma / sqrt(n)``,
        then map A, b, c back to the world (``A_w = A / s^2``,
        ``b_w = b / s - 2 A m / s^2``, ``c_w = c - b.m / s + m^T A m / s^2``).
        False: the paper's formula on the raw points (equal to
        :func:`fit_quadric_map_direct` up to rounding).

    Returns
    -------
    Quadric
        In world coordinates.  Degenerate input (coplanar points) still gives
        a finite quadric (minimum-norm solution); callers check
        :meth:`Quadric.ellipsoid`.

    Raises
    ------
    ValueError
        If ``points`` is not (n, 3) finite with ``n >= 1``, or ``sigma`` is not positive.
    """
    z = np.asarray(points, dtype=float)
    if z.ndim != 2 or z.shape[1] != 3 or len(z) == 0:
        raise ValueError(f"points must have shape (n, 3) with n >= 1, not {z.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError("points must be finite")
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be a positive finite number, not {sigma!r}")
    J = _prior_matrix(prior_precision)
    E = np.zeros((10, 10))
    E[:6, :6] = J
    rhs = np.zeros(10)
    rhs[:6] = J @ SPHERE_PRIOR_MEAN
    if not normalise:
        return Quadric.from_psi(_solve_psd(sigma**2 * monomial_scatter(z) + E, rhs))
    n = len(z)
    m = (np.ones(n) @ z) / n  # BLAS; z.mean(axis=0) is several times slower on (n, 3)
    # One pass over the centred points; the scale comes from the (z, z) block
    # (its trace is the sum of squared radii) and is applied afterwards:
    # entry (i, j) of the scatter scales as s^-(deg_i + deg_j).
    S = monomial_scatter(z, m, 1.0)
    s = float(np.sqrt(np.trace(S[6:9, 6:9]) / n))
    if s <= 1e-12 * max(float(np.abs(m).max()), 1e-300):
        s = 1.0  # all points identical: nothing to scale; the prior decides
    deg = np.array([2, 2, 2, 2, 2, 2, 1, 1, 1, 0])
    M = S * s ** -(deg[:, None] + deg[None, :]).astype(float) / n
    A, b, c = _psi_to_abc(_solve_psd(sigma**2 * M + E, rhs))
    Aw = A / s**2
    bw = b / s - 2.0 * Aw @ m
    cw = c - float(b @ m) / s + float(m @ Aw @ m)
    return Quadric(Aw, bw, cw)


def fit_quadric_lstsq(points) -> Quadric:
    """Plain algebraic least squares: the smallest right singular vector of ``X``.

    No prior and no constraint but ``|psi| = 1`` (the MAP fit's ``sigma -> inf``
    limit is the trace-constrained variant, close to this one); computed on
    centred, scaled points and mapped back.  For comparison only.

    Parameters
    ----------
    points : (n, 3) float

    Returns
    -------
    Quadric
    """
    z = np.asarray(points, dtype=float)
    m = z.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((z - m) ** 2, axis=1)))) or 1.0
    X = quadric_monomials((z - m) / s)
    # The smallest eigenvector of X^T X (= the smallest right singular vector
    # of X; on normalised data squaring the condition number is harmless, and
    # LAPACK's SVD of a tall matrix is needlessly slow with some OpenBLAS builds).
    _, v = np.linalg.eigh(X.T @ X)
    A, b, c = _psi_to_abc(v[:, 0])
    Aw = A / s**2
    return Quadric(Aw, b / s - 2.0 * Aw @ m, c - float(b @ m) / s + float(m @ Aw @ m))
