"""The notice printed when a kernel is compiled rather than loaded from numba's cache
(:func:`nmpc_gym._numba.bind`): once before a first compilation, silent when the cache
holds the kernel, silenced by ``NMPC_GYM_COMPILE_NOTICES=0``."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap


def _run(tmp_path, **env):
    module = tmp_path / "tiny_kernel.py"
    module.write_text(textwrap.dedent("""
        import numba

        @numba.njit(cache=True)
        def add_one(x):
            return x + 1.0
        """))
    code = ("import tiny_kernel\nfrom nmpc_gym._numba import bind\n"
            "print(bind(tiny_kernel.add_one, 1.0, label='demo')(2.0))\n")
    full = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
            "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]),
            **env}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=full, timeout=120, check=True)
    assert out.stdout.strip() == "3.0"
    return out.stderr


def test_first_compilation_is_announced_then_loaded_silently(tmp_path):
    first = _run(tmp_path)
    assert "nmpc_gym: compiling kernels for demo, once" in first
    assert "nmpc_gym: compiled demo add_one in" in first
    second = _run(tmp_path)  # the cache now holds it: loaded, nothing printed
    assert "nmpc_gym:" not in second


def test_notices_can_be_silenced(tmp_path):
    assert "nmpc_gym:" not in _run(tmp_path, NMPC_GYM_COMPILE_NOTICES="0")
