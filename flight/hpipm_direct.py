"""The SQP-RTI QP solved in one C call: QP-data function + hpipm, built once (flight/hpipm_qp.c).

CasADi's ``conic('hpipm')`` rebuilds hpipm's structures and copies every block out of the
sparse matrices on every call; that fixed cost was about acados' whole step. This module
compiles the QP-data function together with a small C driver that keeps hpipm's structures
alive between steps and scatters the Jacobian's nonzeros straight into the dense per-stage
blocks, then loads it with ctypes. The index maps are computed here from the Jacobian's
sparsity and the row kinds; the C file knows nothing about the vehicle.

It solves the same QP as the conic path (cost halved as CasADi does, every variable boxed,
the same hpipm arguments, plus the residuals computed at exit, which the conic path does not
report), so it is a drop-in replacement; ``nmpc.qp_interface = "casadi"``
keeps the conic path, and it is also the fallback when no compiler or no hpipm library is
found.
"""

from __future__ import annotations

import ctypes
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from flight.compiled import cpu_fingerprint, generated_source, native_flags, shared_library

log = logging.getLogger("swarmd.nmpc")

MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
STATUS = {0: "SUCCESS", 1: "MAX_ITER", 2: "MIN_STEP", 3: "NAN_SOL", 4: "INCONS_EQ", -1: "QP_DATA_FAILED",
          -2: "X0_NOT_FIXED", -3: "NOT_POS_DEF"}  # -2, -3: flight/riccati_qp.c only
# and "RESIDUAL" (flight.nmpc): solved, but a residual at exit above nmpc.qp_residual_max
_DRIVER = Path(__file__).with_name("hpipm_qp.c")
_RICCATI = Path(__file__).with_name("riccati_qp.c")
_QP_DATA = Path(__file__).with_name("qp_data.c")  # what both drivers share, prepended to either


def casadi_dir() -> Path:
    return Path(ca.__file__).parent


@dataclass(frozen=True)
class Maps:
    """Where each Jacobian nonzero and each constraint row goes in hpipm's per-stage data."""

    ng: np.ndarray  # (N+1,) general rows per stage
    jac_dst: np.ndarray  # (nnz,) offset into the block buffer, -1 for the dynamics' -I
    g_b: np.ndarray  # (n_g,) offset into b, -1 for a general row
    g_gen: np.ndarray  # (n_g,) offset into the general rows, -1 for a dynamics row
    blk_off: np.ndarray  # (N+1, 4) offsets of A, B, C, D
    blk_size: int


def index_maps(jac_sp: ca.Sparsity, is_eq: np.ndarray, ng: list[int], nx: int, nu: int) -> Maps:
    """Rows stage by stage: stage k < N has nx dynamics rows then its ng[k] general rows, stage N
    its ng[N] general rows; variables stage by stage, [x_k, u_k] (nx + nu) then x_N. Raises
    ValueError for rows or a sparsity not of this form."""
    n = len(ng) - 1
    stage_w = nx + nu
    ng = np.asarray(ng, dtype=int)
    row_stage = np.concatenate([np.full(nx + ng[k], k) for k in range(n)] + [np.full(ng[n], n)]).astype(int)
    row_local = np.concatenate([np.r_[np.arange(nx), np.arange(ng[k])] for k in range(n)] + [np.arange(ng[n])])
    want_eq = np.concatenate([np.r_[np.ones(nx, bool), np.zeros(ng[k], bool)] for k in range(n)]
                             + [np.zeros(ng[n], bool)])
    if len(is_eq) != len(want_eq) or np.any(np.asarray(is_eq, bool) != want_eq):
        raise ValueError("constraint rows are not in the order [dynamics_k, general_k]..., general_N")
    if jac_sp.size1() != len(is_eq) or jac_sp.size2() != n * stage_w + nx:
        raise ValueError(f"Jacobian is {jac_sp.size1()}x{jac_sp.size2()}, expected {len(is_eq)}x{n * stage_w + nx}")
    is_eq = want_eq
    blk_off = np.zeros((n + 1, 4), dtype=int)
    o = 0
    for k in range(n + 1):
        sizes = (nx * nx if k < n else 0, nx * nu if k < n else 0, ng[k] * nx, ng[k] * nu if k < n else 0)
        for j, s in enumerate(sizes):
            blk_off[k, j] = o
            o += s
    colind, rows = np.asarray(jac_sp.colind()), np.asarray(jac_sp.row())
    jac_dst = np.full(len(rows), -1, dtype=int)
    for c in range(jac_sp.size2()):
        kc, j = (c // stage_w, c % stage_w) if c < n * stage_w else (n, c - n * stage_w)
        for e in range(colind[c], colind[c + 1]):
            r = rows[e]
            kr, i = row_stage[r], row_local[r]
            if is_eq[r]:
                if kc == kr:
                    jac_dst[e] = blk_off[kr, 0] + i + j * nx if j < nx else blk_off[kr, 1] + i + (j - nx) * nx
                elif kc == kr + 1 and j == i:
                    jac_dst[e] = -1  # the -I of x_{k+1}: hpipm's dynamics carry it implicitly
                else:
                    raise ValueError(f"dynamics row {r} of stage {kr} depends on variable {c} (stage {kc})")
            else:
                if kc != kr:
                    raise ValueError(f"constraint row {r} of stage {kr} depends on variable {c} (stage {kc})")
                jac_dst[e] = blk_off[kr, 2] + i + j * ng[kr] if j < nx else blk_off[kr, 3] + i + (j - nx) * ng[kr]
    g_b = np.where(is_eq, row_stage * nx + row_local, -1)
    gen_start = np.concatenate([[0], np.cumsum(ng)])
    g_gen = np.where(is_eq, -1, gen_start[row_stage] + row_local)
    return Maps(ng, jac_dst, g_b, g_gen, blk_off, o)


def _qp_data_head(fn: ca.Function) -> bytes:
    """What either driver's source starts with: the QP-data function's C code and flight/qp_data.c."""
    return generated_source(fn) + f"\n#define SWARMD_QP_FN {fn.name()}\n".encode() + _QP_DATA.read_bytes()


def riccati_source(fn: ca.Function, nx: int, nu: int, ng: list[int], note: str = "") -> bytes:
    """The whole C source of one riccati library: the QP-data function, flight/qp_data.c, the
    compile-time dimensions and flight/riccati_qp.c (``note`` goes before the dimensions)."""
    dims = f"#define SWARMD_NX {nx}\n#define SWARMD_NU {nu}\n#define SWARMD_NG_MAX {max(ng)}\n"
    return _qp_data_head(fn) + (note + dims).encode() + _RICCATI.read_bytes()


class DirectQp:
    """One compiled QP-data function + hpipm driver for one problem variant; ``solve`` is one step."""

    def __init__(self, lib: ctypes.CDLL, handle: int, n_w: int, how: str) -> None:
        self._lib, self._h, self.n_w, self.how = lib, handle, n_w, how
        self._nothing = np.zeros(1)
        # the C call releases the GIL and the handle's buffers are per problem, shared by EcbfNmpc.clone():
        # one solve at a time
        self._lock = threading.Lock()

    @classmethod
    def build(cls, fn: ca.Function, jac_sp: ca.Sparsity, is_eq: np.ndarray, ng: list[int], nx: int, nu: int,
              hdiag: np.ndarray, lo_off: np.ndarray, hi_off: np.ndarray, big: float, mode: str, iter_max: int,
              mu0: float, *, solver: str = "hpipm", directory: Path | None = None) -> DirectQp | None:
        """None (logged) without a compiler or hpipm library, so the caller keeps CasADi's conic."""
        maps = index_maps(jac_sp, is_eq, ng, nx, nu)
        if solver == "riccati":
            # -march=native: the key carries the CPU, so a cache copied to another machine is rebuilt
            source = riccati_source(fn, nx, nu, ng, f"/* cpu: {cpu_fingerprint()} */\n")
            flags = ("-O3", *native_flags(), "-lm")
        else:
            inc = casadi_dir()
            if not (inc / "libhpipm.so").exists() or not (inc / "include" / "hpipm_d_ocp_qp_ipm.h").exists():
                log.warning("no hpipm library or headers in %s: the QP goes through CasADi's conic (slower)", inc)
                return None
            source = _qp_data_head(fn) + _DRIVER.read_bytes()
            flags = (f"-I{inc / 'include'}", f"-L{inc}", "-lhpipm", "-lblasfeo", "-lm", f"-Wl,-rpath,{inc}")
        suffix = "_riccati" if solver == "riccati" else "_direct"
        path, how = shared_library(f"{fn.name()}{suffix}", source, flags, directory=directory)
        if path is None:
            return None
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as e:  # e.g. hpipm's library gone since the build
            log.warning("loading %s failed (%s): the QP goes through CasADi's conic (slower)", path, e)
            return None
        # pointers go as raw addresses (data_as() costs ~2 us each); the driver copies what it keeps
        ptr, i32, f64 = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        lib.swarmd_qp_create.restype = ptr
        lib.swarmd_qp_create.argtypes = [i32, i32, i32, ptr, i32, i32, i32, ptr, ptr, ptr, ptr, i32, ptr, ptr, ptr,
                                         f64, i32, i32, f64]
        lib.swarmd_qp_solve.restype = i32
        lib.swarmd_qp_solve.argtypes = [ptr] * 10
        lib.swarmd_qp_free.argtypes = [ptr]
        ng_c, dst, g_b, g_gen, off = (np.ascontiguousarray(a, dtype=np.intc) for a in
                                      (maps.ng, maps.jac_dst, maps.g_b, maps.g_gen, maps.blk_off.ravel()))
        hd_c, lo_c, hi_c = (np.ascontiguousarray(a, dtype=float) for a in (hdiag, lo_off, hi_off))
        n = len(ng) - 1
        h = lib.swarmd_qp_create(n, nx, nu, ng_c.ctypes.data, nx + nu, len(is_eq), len(dst), dst.ctypes.data,
                                 g_b.ctypes.data, g_gen.ctypes.data, off.ctypes.data, maps.blk_size,
                                 hd_c.ctypes.data, lo_c.ctypes.data, hi_c.ctypes.data, big, MODES[mode], iter_max,
                                 mu0)
        if not h:
            raise MemoryError("hpipm driver: allocation failed")
        return cls(lib, h, n * (nx + nu) + nx, how)

    def solve(self, w: np.ndarray, nb: np.ndarray, d: np.ndarray, gains: np.ndarray, lbx: np.ndarray,
              ubx: np.ndarray, grad: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """(hpipm status, dw, info = [iterations, res_stat, res_eq, res_ineq, res_comp])."""
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (w, nb, d, gains, lbx, ubx, grad)]
        if arrays[1].size == 0:
            arrays[1] = self._nothing  # no neighbour slots: the function reads nothing from it
        if any(arrays[i].size != self.n_w for i in (0, 4, 5, 6)):
            raise ValueError(f"w, lbx, ubx and grad must have {self.n_w} entries")
        dw, info = np.empty(self.n_w), np.empty(5)
        with self._lock:
            status = self._lib.swarmd_qp_solve(self._h, *[a.ctypes.data for a in arrays], dw.ctypes.data,
                                               info.ctypes.data)
        return int(status), dw, info

    def __del__(self) -> None:
        h, self._h = getattr(self, "_h", None), None
        if h:
            self._lib.swarmd_qp_free(h)
