"""Factorisation of the SPD system matrix (DESIGN.md §1.3).

Two backends, the same answer to round-off: cholespy (a sparse Cholesky, BSD-3; measured here at
100k vertices: factor 0.8 s and a 3-column solve 14 ms) when it is installed, else scipy's SuperLU
with the options that keep an SPD matrix's fill low (1.7 s and 44 ms).
"""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .errors import InvalidInputError, SingularSystemError

try:
    from cholespy import CholeskySolverD, MatrixType
except ImportError:  # optional: SuperLU is the fallback
    CholeskySolverD = None

BACKENDS = ("auto", "cholespy", "superlu")
# Round-off can make an SPD system lose definiteness: weights apart by some 20 orders of
# magnitude (a new user's Bone Follow of 1e22 on CesiumMan).
_NOT_SPD = ("the system cannot be factorised ({}): its weights are too far apart for double "
            "precision; use a smaller β or Bone Follow")


def available_backends():
    return ("cholespy", "superlu") if CholeskySolverD is not None else ("superlu",)


class SparseFactor:
    """A factorised symmetric positive definite matrix; solve() takes (n,) or (n, k)."""

    def __init__(self, matrix, backend="auto"):
        if backend not in BACKENDS:
            raise InvalidInputError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "auto":
            backend = available_backends()[0]
        if backend == "cholespy" and CholeskySolverD is None:
            raise InvalidInputError("the cholespy backend is not installed")
        self.backend = backend
        self.shape = matrix.shape
        if backend == "cholespy":
            # Compressed columns, as CHOLMOD stores them: no triplet conversion inside
            # (measured at 150k vertices: 1.90 s with COO, 1.74 s with CSC).
            csc = sp.csc_matrix(matrix)
            csc.sum_duplicates()
            try:
                self._chol = CholeskySolverD(
                    matrix.shape[0], csc.indptr.astype(np.int32), csc.indices.astype(np.int32),
                    csc.data.astype(np.float64), MatrixType.CSC,
                )
            except ValueError as error:  # "Matrix is not positive definite!"
                raise SingularSystemError(_NOT_SPD.format(error)) from error
            self.factor_nnz = None  # not exposed by cholespy
        else:
            try:
                self._lu = splu(
                    sp.csc_matrix(matrix),
                    permc_spec="MMD_AT_PLUS_A",
                    diag_pivot_thresh=0.0,
                    options={"SymmetricMode": True},
                )
            except RuntimeError as error:  # "Factor is exactly singular"
                raise SingularSystemError(_NOT_SPD.format(error)) from error
            self.factor_nnz = int(self._lu.nnz)  # L + U

    def solve(self, rhs):
        rhs = np.ascontiguousarray(rhs, dtype=np.float64)
        if self.backend == "superlu":
            return self._lu.solve(rhs)
        out = np.empty_like(rhs)
        self._chol.solve(rhs, out)
        return out
