"""CasADi functions compiled to C, with the virtual machine as the fallback.

:func:`compiled` generates C for a :class:`casadi.Function` (``casadi.CodeGenerator``), compiles
it with the system C compiler into a shared library and loads it with ``casadi.external``. The
flags keep IEEE semantics — ``-O2 -ffp-contract=off``, no ``-ffast-math``: every operation is one
rounded double operation, as in CasADi's virtual machine, and the math functions are the same
libm calls — so the compiled function returns the same bits as the interpreted one
(``tests/test_mpc.py`` checks it), only faster (the MPC's Gauss–Newton terms: ~20× here).

Libraries are cached by the SHA-256 of the generated source and the compiler command in
``$HCLM_CACHE_DIR`` (default ``$XDG_CACHE_HOME/hclm_lerobot`` or ``~/.cache/hclm_lerobot``), so
each function is compiled once per machine (a few seconds), not once per process. Without a
compiler, or if compiling fails, or with ``HCLM_CASADI_JIT=0``, the interpreted function is
returned (same results, slower).
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

_FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")


def cache_dir() -> Path:
    """Where compiled functions are kept (module doc)."""
    if os.environ.get("HCLM_CACHE_DIR"):
        return Path(os.environ["HCLM_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hclm_lerobot"


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


@functools.cache
def compiled(fn: ca.Function) -> ca.Function:
    """``fn`` compiled to C and loaded (module doc), or ``fn`` itself where that is not possible."""
    if os.environ.get("HCLM_CASADI_JIT", "1") == "0":
        return fn
    cc = _compiler()
    if cc is None:
        return fn
    try:
        with tempfile.TemporaryDirectory() as tmp:
            gen = ca.CodeGenerator("hclm_fn.c", {"with_header": False})
            gen.add(fn)
            source = Path(gen.generate(tmp + os.sep)).read_text()
        key = hashlib.sha256("\n".join((source, cc, *_FLAGS)).encode()).hexdigest()[:24]
        directory = cache_dir() / "casadi"
        library = directory / f"{fn.name()}_{key}.so"
        if not library.exists():
            directory.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=directory) as tmp:
                src = Path(tmp) / "fn.c"
                src.write_text(source)
                out = Path(tmp) / "fn.so"
                subprocess.run([cc, *_FLAGS, str(src), "-o", str(out)], check=True, capture_output=True, timeout=600)
                os.replace(out, library)  # atomic: concurrent processes see a whole library or none
        return ca.external(fn.name(), str(library))
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        warnings.warn(f"casadi function {fn.name()!r} runs interpreted (compiling it failed: {exc})", stacklevel=2)
        return fn
