"""CasADi Functions called on preallocated numpy arrays, for the MPC's per-step path.

A plain ``f(numpy_array)`` call converts every argument to a ``DM`` and every result back to
numpy: about 15 us plus 40 ns per number in, 5 us plus 35 ns per number out on a 2-core AMD EPYC, so a
QP call with the whole horizon's A, B and plan spent more time converting than HPIPM spent
solving (docs/performance.md, docs/studies/solvers.md). CasADi's ``Function.buffer()`` evaluates on memory the
caller owns; ``BufferedFunction`` keeps one numpy array per input and output bound to it, so a call
is a copy into the input arrays, the evaluation, and a copy out.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import numpy.typing as npt

from snocp.util import interrupts


class BufferedFunction:
    """``fn`` with its inputs and outputs in numpy arrays bound to a CasADi function buffer.

    ``__call__(*args)`` takes numpy-compatible arguments of the inputs' shapes (vectors as 1-D
    arrays or columns) and returns the outputs as new numpy arrays: 0-D for scalars, 1-D for column
    vectors, 2-D otherwise (sparse outputs are returned dense). Not re-entrant: one call at a time per object.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        # The evaluation closure holds a raw pointer to the buffer: the buffer object must live as
        # long as it (dropping it and calling the closure crashed the interpreter).
        self._buffer, self._eval = fn.buffer()
        self._in = [self._slot(fn.sparsity_in(i)) for i in range(fn.n_in())]
        self._out = [self._slot(fn.sparsity_out(i)) for i in range(fn.n_out())]
        # (casadi's stub lists the C++ size argument, which the buffer typemap takes from the memoryview)
        for i, (_, nz, _) in enumerate(self._in):
            self._buffer.set_arg(i, memoryview(nz))  # type: ignore[call-arg]
        for i, (_, nz, _) in enumerate(self._out):
            self._buffer.set_res(i, memoryview(nz))  # type: ignore[call-arg]

    @staticmethod
    def _slot(sp: ca.Sparsity) -> tuple:
        """(shape of the numpy value, the nonzero array bound to the buffer, the nonzeros'
        (row, column) in the matrix (None: dense, column-major))."""
        shape = () if sp.numel() == 1 else (sp.size1(),) if sp.size2() == 1 else (sp.size1(), sp.size2())
        where = (
            None
            if sp.is_dense()
            else (np.array(sp.row(), dtype=int), np.array(sp.get_col(), dtype=int), sp.size1(), sp.size2())
        )
        return shape, np.zeros(sp.nnz()), where

    def __call__(self, *args: npt.ArrayLike) -> list[np.ndarray]:
        if len(args) != len(self._in):
            raise TypeError(f"{self.fn.name()}: expected {len(self._in)} arguments, got {len(args)}")
        for i, ((shape, nz, where), a) in enumerate(zip(self._in, args)):
            a = np.asarray(a, dtype=float)
            if (
                a.ndim > 1
                and a.shape != shape
                and not (a.shape[1:] == (1,) and shape == a.shape[:1])
                and not (shape == () and a.size == 1)
            ):
                raise ValueError(
                    f"{self.fn.name()}: input {i} ({self.fn.name_in(i)}): expected shape {shape}, got {a.shape}"
                )
            if where is None:
                nz[:] = a.reshape(-1, order="F") if a.ndim > 1 else a
            else:
                nz[:] = a.reshape(where[2], where[3], order="F")[where[0], where[1]]
        with interrupts.solving():  # a Ctrl-C inside the call is held until it returns
            self._eval()
        if self._buffer.ret():
            raise RuntimeError(f"{self.fn.name()}: evaluation failed (return code {self._buffer.ret()})")
        return [self._value(slot) for slot in self._out]

    @staticmethod
    def _value(slot: tuple) -> np.ndarray:
        shape, nz, where = slot
        if where is None:
            return nz.reshape(shape, order="F").copy()
        dense = np.zeros(where[2:])
        dense[where[0], where[1]] = nz
        return dense.reshape(shape)

    def stats(self) -> dict:
        """The statistics of the last evaluation (e.g. an embedded solver's return status)."""
        return self._buffer.stats()
