"""PCA feature spaces with an optional per-entry inner-product weight."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@numba.njit(cache=True)
def add_components(target, basis, rows, amounts):
    """target += Σ_k amounts[k] · basis[rows[k]], accumulated in float64 from the float32 basis."""
    for k in range(rows.shape[0]):
        row = basis[rows[k]]
        amount = amounts[k]
        for j in range(target.shape[0]):
            target[j] += amount * row[j]


@numba.njit(cache=True, fastmath={"reassoc", "nsz"})
def dot_rows(basis, vector):
    """basis @ vector, (K,) float64: float32 rows times a float64 vector, accumulated in float64.

    Reassociation lets the sum run in SIMD lanes: measured 4–6× faster than the one running sum
    (which waits on its own previous addition every step), agreeing with it to 1e-14.
    """
    out = np.zeros(basis.shape[0])
    for k in range(basis.shape[0]):
        row = basis[k]
        acc = 0.0
        for j in range(vector.shape[0]):
            acc += row[j] * vector[j]
        out[k] = acc
    return out


@dataclass(frozen=True, eq=False)
class PCASpace:
    """A truncated PCA space.

    The basis is orthonormal in the weighted inner product ⟨a, b⟩ = Σ_d w_d a_d b_d, so a
    projection is ``V = basis @ (w · (x − μ))`` and a reconstruction ``x = μ + basisᵀ V``. A basis
    rounded for storage (:func:`rounded`) is orthonormal only to its rounding; its Gram matrix G
    then makes the projection the exact least-squares one, ``V = G⁻¹ basis @ (w · (x − μ))``, so
    that projecting a reconstruction gives back its coefficients.

    Attributes
    ----------
    mean : (D,) float64
    basis : (K, D) float32
        One component per row (contiguous, so an update can add single components cheaply).
    eigenvalues : (K,) float64
        Variance of the dataset along each component, descending.
    weights : (D,) float64
        Inner-product weight of each entry (all ones for plain PCA).
    gram : (K, K) float64 or None
        ⟨φ_i, φ_j⟩ of a rounded basis; None for an orthonormal one.
    """

    mean: np.ndarray
    basis: np.ndarray
    eigenvalues: np.ndarray
    weights: np.ndarray
    gram: np.ndarray | None = None

    @property
    def dimension(self) -> int:
        return self.mean.shape[0]

    @property
    def n_components(self) -> int:
        return self.basis.shape[0]

    def project(self, features: np.ndarray) -> np.ndarray:
        """Coefficients (K,) float64 of a feature vector (D,)."""
        centred = (np.asarray(features, np.float64) - self.mean) * self.weights
        coefficients = dot_rows(self.basis, centred)
        return coefficients if self.gram is None else np.linalg.solve(self.gram, coefficients)

    def reconstruct(self, coefficients: np.ndarray) -> np.ndarray:
        """Feature vector (D,) float64 of coefficients (K,)."""
        out = self.mean.copy()
        add_components(out, self.basis, np.arange(self.n_components), np.asarray(coefficients, np.float64))
        return out

    def residual(self, features: np.ndarray) -> np.ndarray:
        """The part (D,) of a feature vector outside the space."""
        return np.asarray(features, np.float64) - self.reconstruct(self.project(features))

    def norm(self, vector: np.ndarray) -> float:
        """Length of a feature-space vector in this space's inner product."""
        return float(np.sqrt(np.sum(self.weights * np.asarray(vector) ** 2)))


def fit_pca(samples: np.ndarray, n_components: int, weights: np.ndarray | None = None) -> PCASpace:
    """Fit a PCA space to samples, through the N×N Gram matrix (N ≪ D).

    Parameters
    ----------
    samples : (N, D) float64 or float32
        float32 samples stay float32 for the Gram matrix (half the memory and time).
    n_components : int
        At most N − 1.
    weights : (D,) float64, optional
        Inner-product weights (positive); plain PCA when omitted.

    Returns
    -------
    PCASpace
    """
    samples = np.asarray(samples)
    if samples.dtype != np.float32:
        samples = samples.astype(np.float64)
    count, dimension = samples.shape
    if not 1 <= n_components <= count - 1:
        raise ValueError(f"n_components must be in [1, {count - 1}] for {count} samples")
    weights = np.ones(dimension) if weights is None else np.asarray(weights, np.float64)
    mean = samples.mean(axis=0, dtype=np.float64)
    scaled = (samples - mean.astype(samples.dtype)) * np.sqrt(weights).astype(samples.dtype)
    gram = (scaled @ scaled.T).astype(np.float64)
    values, vectors = np.linalg.eigh(gram)
    order = np.argsort(values)[::-1][:n_components]
    values, vectors = np.maximum(values[order], 0.0), vectors[:, order]
    singular = np.sqrt(values)
    safe = np.where(singular > 1e-12 * max(singular[0], 1e-300), singular, np.inf)
    directions = (vectors.T.astype(scaled.dtype) @ scaled) / safe[:, None]
    basis = directions / np.sqrt(weights)
    return PCASpace(
        mean=mean,
        basis=np.ascontiguousarray(basis, np.float32),
        eigenvalues=values / (count - 1),
        weights=weights,
    )


def rounded(space: PCASpace, basis_dtype, mean_dtype) -> PCASpace:
    """The space with its basis and mean rounded to the given dtypes (held in their own), and the
    Gram matrix of the rounded basis (accumulated in float64, a few thousand columns at a time)."""
    basis = space.basis.astype(basis_dtype).astype(space.basis.dtype)
    gram = np.zeros((space.n_components, space.n_components))
    for start in range(0, space.dimension, 8192):
        block = basis[:, start : start + 8192].astype(np.float64)
        gram += (block * space.weights[start : start + 8192]) @ block.T
    return PCASpace(
        mean=space.mean.astype(mean_dtype).astype(space.mean.dtype),
        basis=basis,
        eigenvalues=space.eigenvalues,
        weights=space.weights,
        gram=gram,
    )
