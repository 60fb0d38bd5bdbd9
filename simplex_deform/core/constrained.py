"""Minimising a quadratic with some unknowns fixed (DESIGN.md §1.3), as libigl's
`min_quad_with_fixed_precompute` / `_solve`: split K into free and fixed blocks once, factorise
K_ff, then for any right-hand side b and fixed values x_c solve K_ff x_f = b_f - K_fc x_c.

Right-hand sides and fixed values may be arrays or sparse maps (a map from the drivers' θ to
them), so a bind can fold the elimination into its per-frame maps.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .factor import SparseFactor


@dataclass
class FixedSplit:
    """K split by fixed (given) and free unknowns, with the factor of K_ff."""

    free: np.ndarray  # (f,) indices of the free unknowns
    fixed: np.ndarray  # (c,) indices of the fixed unknowns
    free_matrix: sp.csc_matrix  # K_ff
    coupling: sp.csr_matrix  # K_fc
    factor: SparseFactor | None  # None when nothing is free

    @property
    def size(self):
        return len(self.free) + len(self.fixed)

    def reduce(self, rhs, fixed_values):
        """b_f - K_fc x_c, for (n, k) right-hand sides and (c, k) fixed values (or maps)."""
        return self.reduce_free(rhs[self.free], fixed_values)

    def reduce_free(self, free_rhs, fixed_values):
        """reduce() given b_f, the right-hand sides' rows of the free unknowns only (as they
        are where the fixed values are a sparse map without entries)."""
        if not len(self.fixed) or (sp.issparse(fixed_values) and fixed_values.nnz == 0):
            return free_rhs
        return free_rhs - self.coupling @ fixed_values

    def solve_free(self, reduced):
        return self.factor.solve(reduced) if self.factor is not None else reduced[:0]

    def solve(self, rhs, fixed_values):
        """The full minimiser x (n, k) with x[fixed] = fixed_values."""
        rhs = np.asarray(rhs, dtype=np.float64)
        x = np.empty((self.size,) + rhs.shape[1:])
        x[self.fixed] = fixed_values
        if len(self.free):
            x[self.free] = self.solve_free(self.reduce(rhs, fixed_values))
        return x


def precompute(matrix, fixed, backend="auto"):
    """Split the SPD (once fixed) matrix K by the fixed unknowns and factorise K_ff."""
    k = sp.csr_matrix(matrix)
    fixed = np.unique(np.asarray(fixed, dtype=np.int64))
    free = np.setdiff1d(np.arange(k.shape[0]), fixed)
    rows = k[free]
    free_matrix = rows[:, free].tocsc()
    coupling = rows[:, fixed].tocsr()
    factor = SparseFactor(free_matrix, backend) if len(free) else None
    return FixedSplit(free, fixed, free_matrix, coupling, factor)
