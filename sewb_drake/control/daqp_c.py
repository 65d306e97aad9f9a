"""DAQP's C API called from compiled code: one workspace, updated and solved in one call.

``daqp.Model`` (DAQP's Python wrapper) spends 3-6 µs a solve on Python argument handling
and result copies, around a solve of 1-3 µs on the controller's problems
(``benchmarks/daqp_call.py``); two solves a tick. This module calls the same C functions
the wrapper calls (``setup_daqp`` once, then ``daqp_update_ldp`` and ``daqp_solve`` per
solve) from a numba function, on arrays the solver owns.

Calling C directly needs the layout of DAQP's structs, which is not part of its Python
package. It is written down below for the daqp version this project pins
(:data:`LAYOUT_VERSION`); with any other version :func:`available` is False and
:class:`sewb_drake.control.qp.DaqpSolver` uses ``daqp.Model`` instead. The layout is checked
against ``daqp.Model`` on a small problem the first time :func:`available` is asked
(when the first solver is built), and in
``tests/test_qp.py`` on a sequence of 300 problems through one workspace each (bitwise
the same answers).

Layouts (x86-64, ``c_float`` = double), from DAQP's ``types.h`` and ``api.h``:

- ``DAQPProblem``: ``int n, m, ms`` (bytes 0-11), then pointers ``H`` (16), ``f`` (24),
  ``A`` (32, row-major), ``bupper`` (40), ``blower`` (48), ``sense`` (56, int), then
  ``break_points`` (64), ``int nh`` (72), ``int problem_type`` (76). Held here in a
  zeroed buffer of 256 bytes, so that any later field reads as zero (unused).
- ``DAQPResult``: pointers ``x`` (0), ``lam`` (8), doubles ``fval`` (16),
  ``soft_slack`` (24), ints ``exitflag`` (32), ``iter`` (36), ``nodes`` (40), doubles
  ``solve_time`` (48), ``setup_time`` (56). A zeroed buffer of 128 bytes.
- ``DAQPWorkspace``: opaque here; DAQP's wrapper allocates 504 bytes (``calloc(1,
  sizeof(DAQPWorkspace))`` in the 0.11.0 extension). A zeroed buffer of 2048 bytes;
  ``setup_daqp`` allocates what it points to (and its default settings), and
  ``free_daqp_workspace``/``free_daqp_ldp`` release it.

The update masks are DAQP's: 1 H (Rinv), 2 A (M), 4 f (v), 8 the bounds (d), 16 the
senses.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import logging
import math
import weakref

import daqp
import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

LAYOUT_VERSION = "0.11.0"
UPDATE_H, UPDATE_A, UPDATE_F, UPDATE_BOUNDS, UPDATE_SENSE = 1, 2, 4, 8, 16

_PROBLEM_BYTES, _RESULT_BYTES, _WORKSPACE_BYTES = 256, 128, 2048
# DAQPProblem's pointer fields from byte 16 on, in their order (the layout above), by the
# Workspace arrays they point to; the layout check (_layout_holds) is what catches a
# wrong one (tests/test_qp.py swaps two)
_PROBLEM_POINTERS = ("H", "f", "A", "bu", "bl", "sense")


def installed_version() -> str:
    try:
        return importlib.metadata.version("daqp")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


_LIB = None
if installed_version() == LAYOUT_VERSION:
    llvm.load_library_permanently(daqp.__file__)  # numba links the calls below by name
    _LIB = ctypes.CDLL(daqp.__file__)
    for _name in ("setup_daqp", "free_daqp_workspace", "free_daqp_ldp"):
        getattr(_LIB, _name).argtypes = [ctypes.c_void_p] * (3 if _name == "setup_daqp" else 1)
    _LIB.setup_daqp.restype = ctypes.c_int
    _LIB.free_daqp_workspace.restype = None
    _LIB.free_daqp_ldp.restype = None

_update_ldp = types.ExternalFunction(
    "daqp_update_ldp", types.int32(types.int32, types.voidptr, types.voidptr))
_solve = types.ExternalFunction("daqp_solve", types.void(types.voidptr, types.voidptr))


@intrinsic
def _address(typingctx, array):
    """The address of an array's first element, as ``void*``."""
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.bitcast(data, cgutils.voidptr_t)
    return types.voidptr(array), codegen


@numba.njit(cache=True)
def update_and_solve(mask, workspace, problem, result, x):
    """``daqp_update_ldp(mask)`` (none when ``mask`` is 0: just set up), then
    ``daqp_solve`` when the update succeeded. Returns (the update's flag, negative when a
    factorization failed; DAQP's exit flag, 0 when it did not solve; whether every entry
    of the answer ``x`` (the workspace's) is finite)."""
    if mask != 0:
        flag = _update_ldp(mask, _address(workspace), _address(problem))
        if flag < 0:
            return flag, 0, False
    _solve(_address(result), _address(workspace))
    finite = True
    for i in range(x.shape[0]):
        finite &= math.isfinite(x[i])
    return 0, result.view(np.int32)[8], finite


class Workspace:
    """One DAQP workspace over arrays it owns: ``H`` (n, n), ``f`` (n,), ``A`` (m, n),
    ``bu``/``bl`` (n + m,: the variables' bounds first, then the rows') and ``sense``
    (n + m, int32); the answer is ``x`` (n,). Fill them, then :meth:`setup` once and
    :func:`update_and_solve` for each solve."""

    def __init__(self, n: int, m: int):
        self.H, self.f, self.A = np.eye(n), np.zeros(n), np.zeros((m, n))
        self.bu, self.bl = np.zeros(n + m), np.zeros(n + m)
        self.sense = np.zeros(n + m, dtype=np.int32)
        self.x, self.lam = np.zeros(n), np.zeros(n + m)
        self.workspace = np.zeros(_WORKSPACE_BYTES, np.uint8)
        self.problem = np.zeros(_PROBLEM_BYTES // 8, np.int64)
        self.result = np.zeros(_RESULT_BYTES // 8, np.int64)
        ints = self.problem.view(np.int32)
        ints[0], ints[1], ints[2] = n, n + m, n
        self.problem[2:8] = [getattr(self, name).ctypes.data for name in _PROBLEM_POINTERS]
        self.result[0], self.result[1] = self.x.ctypes.data, self.lam.ctypes.data
        self.is_set_up = False
        self._finalizer: weakref.finalize | None = None  # frees DAQP's memory once set up

    def setup(self) -> int:
        """DAQP's set-up on the arrays as they are (H factorized); >= 0 on success."""
        self.release()
        setup_time = np.zeros(1)  # DAQP writes it: held here until the call returns
        flag = _LIB.setup_daqp(self.problem.ctypes.data, self.workspace.ctypes.data,
                               setup_time.ctypes.data)
        self.is_set_up = flag >= 0
        if self.is_set_up:
            # the library that set it up frees it (not whatever _LIB is by then)
            self._finalizer = weakref.finalize(self, _free, _LIB, self.workspace)
        return flag

    def release(self) -> None:
        """Frees what DAQP allocated and clears the workspace; :meth:`setup` is needed
        again."""
        if self._finalizer is not None:
            self._finalizer()
            self._finalizer = None
        self.workspace[:] = 0
        self.is_set_up = False


def _free(lib, workspace: np.ndarray) -> None:
    lib.free_daqp_workspace(workspace.ctypes.data)
    lib.free_daqp_ldp(workspace.ctypes.data)


def _layout_holds() -> bool:
    """The C path's answer on a small problem with a box, a row and an equality equals
    ``daqp.Model``'s, bitwise."""
    n, m = 3, 2
    w = Workspace(n, m)
    w.H[:] = np.diag([2.0, 1.0, 3.0])
    w.f[:] = [-1.0, 0.5, -2.0]
    w.A[:] = [[1.0, 1.0, 0.0], [0.0, 1.0, -1.0]]
    w.bu[:] = [0.6, 1.0, 1.0, 1e30, 0.25]
    w.bl[:] = [-1.0, -1.0, -1.0, 0.9, 0.25]
    w.sense[:] = [0, 0, 0, 0, 5]
    if w.setup() < 0:
        return False
    _, exitflag, _ = update_and_solve(UPDATE_BOUNDS | UPDATE_SENSE, w.workspace, w.problem,
                                      w.result, w.x)
    model = daqp.Model()
    model.setup(w.H.copy(), w.f.copy(), w.A.copy(), w.bu.copy(), w.bl.copy(), w.sense.copy())
    x_ref, _, exitflag_ref, _ = model.solve()
    w.release()
    return exitflag == exitflag_ref == 1 and np.array_equal(w.x, x_ref)


_CHECKED: list[bool] = []


def available() -> bool:
    """True when DAQP's C API is called directly: the pinned version is installed and its
    layout check passed (made once per process)."""
    if not _CHECKED:
        _CHECKED.append(_LIB is not None and _layout_holds())
        if not _CHECKED[0]:
            logging.getLogger(__name__).warning(
                "daqp %s installed; DAQP's C path is declared for daqp %s%s: the QPs are "
                "solved through daqp.Model (a few µs more a solve)", installed_version(),
                LAYOUT_VERSION, "" if _LIB is None else " and its layout check failed")
    return _CHECKED[0]
