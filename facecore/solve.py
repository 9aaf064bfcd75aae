"""Geometry reconstruction: the prefactored Poisson (deformation-transfer) solve.

Vertex positions x minimise Σ_t area_t ‖∇_t x − F_t‖² over the rest (average) face, so the normal
matrix Gᵀ A G — the cotangent Laplacian — depends only on the rest face. It is factored once
(sparse Cholesky); an update builds the right-hand side Gᵀ A F and back-substitutes x, y and z
together. Translation is the system's null space: vertex 0 is pinned while solving and the
result is then moved to the requested centroid.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .gradients import gradient_operator, hat_gradients


@numba.njit(cache=True, fastmath=True)
def _scatter_rhs(gradients, weighted_hat, faces, rhs):
    """rhs[v] = Σ over triangles t at v of F_t · (area_t ∇φ_v on t), i.e. Gᵀ A F."""
    rhs[:] = 0.0
    for t in range(faces.shape[0]):
        f00, f01, f02 = gradients[t, 0, 0], gradients[t, 0, 1], gradients[t, 0, 2]
        f10, f11, f12 = gradients[t, 1, 0], gradients[t, 1, 1], gradients[t, 1, 2]
        f20, f21, f22 = gradients[t, 2, 0], gradients[t, 2, 1], gradients[t, 2, 2]
        for k in range(3):
            v = faces[t, k]
            g0, g1, g2 = weighted_hat[t, 0, k], weighted_hat[t, 1, k], weighted_hat[t, 2, k]
            rhs[v, 0] += f00 * g0 + f01 * g1 + f02 * g2
            rhs[v, 1] += f10 * g0 + f11 * g1 + f12 * g2
            rhs[v, 2] += f20 * g0 + f21 * g1 + f22 * g2
    return rhs


@numba.njit(cache=True)
def _move_centroid(positions, centroid):
    """Translate positions (n, 3) in place so their mean is ``centroid``."""
    n = positions.shape[0]
    mean = np.zeros(3)
    for i in range(n):
        for c in range(3):
            mean[c] += positions[i, c]
    for c in range(3):
        mean[c] = centroid[c] - mean[c] / n
    for i in range(n):
        for c in range(3):
            positions[i, c] += mean[c]


class CholeskyFactor:
    """A sparse SPD matrix factored once, for repeated multi-column solves.

    Uses cholespy (CHOLMOD, bundled in its wheel); ``backend="superlu"`` gives SciPy's SuperLU,
    the plain reference path of ``embody bench``.
    """

    def __init__(self, matrix: sp.spmatrix, backend: str = "cholespy"):
        matrix = sp.coo_matrix(matrix)
        self.size = matrix.shape[0]
        self.backend = backend
        if backend == "cholespy":
            from cholespy import CholeskySolverD, MatrixType

            self._solver = CholeskySolverD(
                self.size,
                matrix.row.astype(np.int32),
                matrix.col.astype(np.int32),
                matrix.data.astype(np.float64),
                MatrixType.COO,
            )
        elif backend == "superlu":
            self._solver = spla.splu(sp.csc_matrix(matrix))
        else:
            raise ValueError(f"unknown factorisation backend {backend!r}")

    def solve(self, rhs: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Solve A X = B for a (size, k) float64 B."""
        if out is None:
            out = np.empty_like(rhs)
        if self.backend == "superlu":
            out[:] = self._solver.solve(rhs)
        else:
            self._solver.solve(rhs, out)
        return out


class PoissonSolver:
    """Reconstruct vertex positions from per-triangle target gradients on a fixed rest face.

    Parameters
    ----------
    vertices : (n, 3) float64
        The rest face (the dataset's average face).
    faces : (T, 3) int64
    backend : {"cholespy", "superlu"}
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, backend: str = "cholespy"):
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.n_vertices = len(vertices)
        grads, areas = hat_gradients(np.asarray(vertices, np.float64), self.faces)
        self.weighted_hat = np.ascontiguousarray(grads * areas[:, None, None])
        operator = gradient_operator(vertices, self.faces)
        laplacian = (operator.T @ sp.diags(np.repeat(areas, 3)) @ operator).tocsc()
        self.factor = CholeskyFactor(laplacian[1:, 1:], backend)
        self._rhs = np.zeros((self.n_vertices, 3))
        # cholespy is ~30 % slower on offset views than on arrays of their own.
        self._reduced_rhs = np.empty((self.n_vertices - 1, 3))
        self._reduced_solution = np.empty((self.n_vertices - 1, 3))

    def right_hand_side(self, gradients: np.ndarray) -> np.ndarray:
        """Gᵀ A F for target gradients (T, 3, 3); returns an internal (n, 3) buffer."""
        return _scatter_rhs(gradients, self.weighted_hat, self.faces, self._rhs)

    def back_substitute(self, rhs: np.ndarray, centroid: np.ndarray | None = None) -> np.ndarray:
        """Positions (n, 3) for a right-hand side (n, 3).

        Centred at ``centroid`` when it is given, else with vertex 0 at the origin.
        """
        np.copyto(self._reduced_rhs, rhs[1:])
        self.factor.solve(self._reduced_rhs, self._reduced_solution)
        out = np.empty((self.n_vertices, 3))
        out[0] = 0.0
        out[1:] = self._reduced_solution
        if centroid is not None:
            _move_centroid(out, np.asarray(centroid, np.float64))
        return out

    def solve(self, gradients: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        """Vertex positions (n, 3) whose gradients best match ``gradients``, centred at ``centroid``."""
        return self.back_substitute(self.right_hand_side(gradients), centroid)
