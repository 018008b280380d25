"""The few array operations the model equations need, in each algebra they are evaluated in.

The equations of ``core.models`` are written once, as functions of their operands and an
algebra: ``NUMPY`` (re-simulation, checks, reports), ``CVXPY`` (the SOCPs of ``core.ocp``) and
``CASADI`` (Problem 1 in ``core.nlp``, symbolic). Vectors over the grid are 1-D in numpy and
CVXPY and columns in CasADi; matrices are (rows, grid points) in all three. CVXPY and CasADi
are imported on first use, so that numpy users of the models (the simulator, the message
conversions) load no optimiser.
"""

from __future__ import annotations

import numpy as np


class Numpy:
    """numpy arrays."""

    mul = staticmethod(np.multiply)
    sqrt = staticmethod(np.sqrt)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)

    @staticmethod
    def matmul(a: np.ndarray, x):
        return a @ x

    @staticmethod
    def shift(x):
        """x at the next grid point, periodic (node N is node 0): along the last axis."""
        return np.concatenate([x[..., 1:], x[..., :1]], axis=-1)

    @staticmethod
    def rows(vec, k: int):
        """A grid vector repeated as k rows, (k, N)."""
        return np.repeat(np.asarray(vec)[None, :], k, axis=0)

    @staticmethod
    def cols(vec, n: int):
        """A constant (k,) vector repeated over n grid points, (k, n)."""
        return np.repeat(np.asarray(vec)[:, None], n, axis=1)

    @staticmethod
    def row(mat, i: int, stop=None):
        return mat[i, :stop]

    @staticmethod
    def colsum(mat):
        return mat.sum(axis=0)

    @staticmethod
    def total(vec):
        return np.sum(vec)

    @staticmethod
    def ones(n: int):
        return np.ones(n)

    @staticmethod
    def concat(parts):
        """Vectors one after another (the rows of a problem)."""
        return np.concatenate(parts)

    @staticmethod
    def flat(mat):
        """A matrix as one vector, column by column."""
        return mat.ravel(order="F")


class Cvxpy(Numpy):
    """CVXPY expressions (numpy arrays where an operand is data)."""

    @property
    def cp(self):
        import cvxpy
        return cvxpy

    def mul(self, a, b):
        if isinstance(a, np.ndarray | float) and isinstance(b, np.ndarray | float):
            return np.multiply(a, b)
        return self.cp.multiply(a, b)

    def sqrt(self, x):
        return np.sqrt(x) if isinstance(x, np.ndarray | float) else self.cp.sqrt(x)

    def shift(self, x):
        if isinstance(x, np.ndarray):
            return Numpy.shift(x)
        if len(x.shape) == 1:
            return self.cp.hstack([x[1:], x[:1]])
        return self.cp.hstack([x[:, 1:], x[:, :1]])

    def rows(self, vec, k: int):
        if isinstance(vec, np.ndarray):
            return Numpy.rows(vec, k)
        return self.cp.vstack([vec] * k)

    def colsum(self, mat):
        return self.cp.sum(mat, axis=0)

    def total(self, vec):
        return self.cp.sum(vec)


class Casadi:
    """CasADi SX/DM (vectors are columns)."""

    @property
    def ca(self):
        import casadi
        return casadi

    def mul(self, a, b):
        """Element-wise; a numpy vector over the grid becomes a column."""
        if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
            return a * b
        return self._symbolic(a) * self._symbolic(b)

    def _symbolic(self, x):
        """A numpy operand as CasADi takes it: a number, or a vector as a column."""
        if not isinstance(x, np.ndarray):
            return x
        return float(x) if x.ndim == 0 else self.ca.DM(x)

    def matmul(self, a, x):
        return self.ca.mtimes(self.ca.DM(a), x)

    def sqrt(self, x):
        return self.ca.sqrt(x)

    def minimum(self, a, b):
        return self.ca.fmin(self._symbolic(a), self._symbolic(b))

    def maximum(self, a, b):
        return self.ca.fmax(self._symbolic(a), self._symbolic(b))

    def shift(self, x):
        if x.shape[1] == 1:                       # a column vector over the grid
            return self.ca.vertcat(x[1:], x[:1])
        return self.ca.horzcat(x[:, 1:], x[:, :1])

    def rows(self, vec, k: int):
        return self.ca.repmat(vec.T, k, 1)

    def cols(self, vec, n: int):
        return self.ca.repmat(self.ca.DM(vec), 1, n)

    @staticmethod
    def row(mat, i: int, stop=None):
        return mat[i, :stop].T

    def colsum(self, mat):
        return self.ca.sum1(mat).T

    def total(self, vec):
        return self.ca.sum1(vec)

    def ones(self, n: int):
        return self.ca.DM.ones(n)

    def concat(self, parts):
        return self.ca.vertcat(*parts)

    def flat(self, mat):
        return self.ca.vec(mat)


NUMPY = Numpy()
CVXPY = Cvxpy()
CASADI = Casadi()
