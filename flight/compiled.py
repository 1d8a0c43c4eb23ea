"""Compile CasADi functions to C once and cache the shared library.

The cache key is a hash of the generated C source (and the compiler flags), so a changed
problem gets a new artifact and an unchanged one is never rebuilt. A lock file serializes
builders and the library is compiled to a temporary name and renamed into place
atomically, so ten daemons starting together build it once and never load a half-written
file. Without a C compiler the interpreted CasADi function is returned, with a warning.
Compilation never happens in a control loop: callers do this at start-up.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

log = logging.getLogger("swarmd.compiled")

# -march=x86-64 keeps a cached library loadable on any x86-64 (the key does not carry the CPU)
CFLAGS = ("-O2", "-fPIC", "-shared") + (("-march=x86-64",) if platform.machine() in ("x86_64", "AMD64") else ())


def native_flags() -> tuple[str, ...]:
    """Compiler flags for this host's vector units (a library built with them must key on cpu_fingerprint)."""
    m = platform.machine()
    if m in ("x86_64", "AMD64"):
        return ("-march=native",)
    if m in ("aarch64", "arm64"):
        return ("-mcpu=native",)
    return ()


def cpu_fingerprint() -> str:
    """The machine and its CPU's model and feature flags, short: what -march=native compiles for."""
    text = ""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        pass
    keep = [ln for ln in text.splitlines() if ln.split(":")[0].strip() in ("model name", "flags", "Features",
                                                                         "CPU part")]
    return platform.machine() + "-" + hashlib.sha256("\n".join(sorted(set(keep))).encode()).hexdigest()[:12]


def cache_dir() -> Path:
    """``$SWARMD_CACHE_DIR``, else systemd's ``$CACHE_DIRECTORY``, else ``~/.cache/swarmd``."""
    env = os.environ.get("SWARMD_CACHE_DIR") or os.environ.get("CACHE_DIRECTORY")
    return Path(env) if env else Path.home() / ".cache" / "swarmd"


def compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def shared_library(name: str, source: bytes, flags: tuple[str, ...] = (), *,
                   directory: Path | None = None) -> tuple[Path | None, str]:
    """Compile one C source to a cached shared library: (path, how), how 'compiled' or 'cached';
    (None, 'interpreted') without a compiler or when the build fails (logged)."""
    cc = compiler()
    if cc is None or os.environ.get("SWARMD_NO_COMPILE"):
        log.warning("no C compiler found (or SWARMD_NO_COMPILE set): %s runs interpreted, slower", name)
        return None, "interpreted"
    root = (directory or cache_dir()) / "casadi"
    root.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha256(source + " ".join((cc, *CFLAGS, *flags)).encode() + ca.__version__.encode()).hexdigest()[:20]
    lib = root / f"{name}-{key}.so"
    if lib.exists():
        return lib, "cached"
    with open(root / f"{name}-{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder; the others wait, then load
        if lib.exists():
            return lib, "cached"
        with tempfile.TemporaryDirectory(dir=root) as tmp:
            src, part = Path(tmp, f"{name}.c"), Path(tmp, f"{name}.so")
            src.write_bytes(source)
            r = subprocess.run([cc, *CFLAGS, "-o", str(part), str(src), *flags], capture_output=True, text=True)
            if r.returncode != 0:
                log.warning("compiling %s failed, running interpreted: %s", name, r.stderr.strip()[:500])
                return None, "interpreted"
            os.replace(part, lib)  # atomic: readers see no file or the whole file
    return lib, "compiled"


def generated_source(fn: ca.Function) -> bytes:
    """CasADi's C code for ``fn`` (no header, no main)."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        gen.add(fn)
        gen.generate(tmp + os.sep)
        return Path(tmp, f"{fn.name()}.c").read_bytes()


def compiled(fn: ca.Function, *, directory: Path | None = None) -> tuple[ca.Function, str]:
    """Returns (function, how): how is 'compiled', 'cached' or 'interpreted'."""
    lib, how = shared_library(fn.name(), generated_source(fn), directory=directory)
    if lib is None:
        return fn, how
    return ca.external(fn.name(), str(lib)), how
