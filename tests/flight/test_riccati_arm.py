"""The riccati driver on aarch64, the architecture of the drones' companion computers: cross-compiled
by gcc and run under qemu-user on QPs recorded on this host (a closed loop past 0, 2 and 6
neighbours), it must return what this host's build returned: the same statuses and iteration counts
and the same plans to rounding. (The hpipm driver links CasADi's x86 libhpipm: not portable as is.)"""

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

import flight.hpipm_direct as hd
from flight.nmpc import EcbfNmpc, NmpcConfig

from .qp_helpers import fly, past_neighbours

CC, QEMU = shutil.which("aarch64-linux-gnu-gcc"), shutil.which("qemu-aarch64")
HARNESS = Path(__file__).with_name("riccati_harness.c")
pytestmark = pytest.mark.skipif(not (CC and QEMU),
                                reason="needs aarch64-linux-gnu-gcc and qemu-aarch64 (.ci/run installs them)")


def _put(out, values, kind: int) -> None:
    """One record of riccati_harness.c: count, kind (0 int32, 1 double), values."""
    a = np.ascontiguousarray(values, dtype=np.int32 if kind == 0 else np.float64).ravel()
    out.write(struct.pack("<ii", a.size, kind))
    out.write(a.tobytes())


def test_aarch64_build_solves_the_recorded_qps_as_this_host_does(tmp_path, monkeypatch):
    built = {}
    real_build = hd.DirectQp.build.__func__

    def build(cls, *args, **kw):
        if kw.get("solver") == "riccati":
            built[max(args[3]) // 2] = args  # ng's largest row count: 2 rows per slot + the tilt row
        return real_build(cls, *args, **kw)

    monkeypatch.setattr(hd.DirectQp, "build", classmethod(build))
    m = EcbfNmpc(cfg=NmpcConfig(nodes=15, qp_interface="riccati"))
    recorded = {p.slots: [] for p in m._problems}
    for p in m._problems:
        def recorder(*args, _solve=p.direct.solve, _slots=p.slots):
            result = _solve(*args)
            recorded[_slots].append(([np.array(a, dtype=float) for a in args], result))
            return result

        p.direct.solve = recorder
    fly(m, past_neighbours(), 45)
    assert set(built) == set(recorded) == {0, 2, 6} and all(len(r) >= 10 for r in recorded.values())

    jobs = {}
    for slots, (fn, jac_sp, is_eq, ng, nx, nu, hdiag, lo_off, hi_off, big, mode, iter_max, mu0) in built.items():
        maps = hd.index_maps(jac_sp, is_eq, ng, nx, nu)
        src, data, exe = (tmp_path / f"s{slots}{ext}" for ext in (".c", ".bin", ""))
        src.write_bytes(hd.riccati_source(fn, nx, nu, ng))
        with open(data, "wb") as out:
            for values, kind in (([len(ng) - 1, nx, nu], 0), (maps.ng, 0),
                                 ([nx + nu, len(is_eq), len(maps.jac_dst), maps.blk_size, hd.MODES[mode], iter_max], 0),
                                 (maps.jac_dst, 0), (maps.g_b, 0), (maps.g_gen, 0), (maps.blk_off, 0), (hdiag, 1),
                                 (lo_off, 1), (hi_off, 1), ([big, mu0], 1), ([len(recorded[slots])], 0)):
                _put(out, values, kind)
            for args, (status, dw, info) in recorded[slots]:
                for a in args:
                    _put(out, a if a.size else np.zeros(1), 1)  # as DirectQp.solve passes an empty nb
                _put(out, dw, 1)
                _put(out, [status, int(info[0])], 0)
        # a Raspberry Pi 4's core; -O3 as shipped (native_flags gives -mcpu=native on the device itself)
        jobs[slots] = (subprocess.Popen([CC, "-O3", "-mcpu=cortex-a72", "-static", "-o", str(exe), str(src),
                                         str(HARNESS), "-lm"], stderr=subprocess.PIPE, text=True), exe, data)
    for slots, (cc, exe, data) in jobs.items():
        _, err = cc.communicate(timeout=600)
        assert cc.returncode == 0, err[-2000:]
        run = subprocess.run([QEMU, str(exe), str(data)], capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
        fields = run.stdout.split()
        got = dict(zip(fields[::2], fields[1::2]))
        n = len(recorded[slots])
        assert int(got["qps"]) == n
        assert int(got["status_differs"]) == 0 and int(got["failed"]) == sum(r[1][0] != 0 for r in recorded[slots])
        assert int(got["iterations_differ"]) <= n // 10  # rounding may move an exit by one iteration, rarely
        assert float(got["worst"]) <= 1e-6, f"{slots} slots: plans differ by {got['worst']}"
