"""The numeric tests again, under a second floating-point setting: stored expectations must hold on any processor.

Floats differ in the last bit across processors: the BLAS kernel numpy's OpenBLAS picks (Haswell, SkylakeX,
Zen, ...), the SIMD level of torch's kernels, OpenCV's optimised paths. An expectation stored on one machine that
depends on such a bit (a knife-edge metric pair, an md5 of a rendered PNG, a too-tight bound) passes there and
fails on the next machine. So every test marked ``numeric`` runs a second time, in a subprocess, with:

- ``ATEN_CPU_CAPABILITY=default``: torch's scalar kernels instead of AVX2/AVX-512 (changes conv and matmul bits);
- ``AGPOSE_CV2_UNOPTIMIZED=1``: ``cv2.setUseOptimized(False)`` in ``tests/conftest.py`` (changes the image
  noise's ``filter2D`` and blur roundings);
- ``OPENBLAS_CORETYPE=Nehalem`` on x86-64 where the variable is not set already: OpenBLAS's SSE4.2 kernels, which
  every CPU numpy 2 runs on supports (changes 3x3 matmuls and so the metric's rotation errors). Where the machine
  sets ``OPENBLAS_CORETYPE`` itself (some processors need it for correct results), it is left as it is.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def second_setting() -> dict[str, str]:
    env = dict(os.environ, ATEN_CPU_CAPABILITY="default", AGPOSE_CV2_UNOPTIMIZED="1")
    if platform.machine() in ("x86_64", "AMD64") and "OPENBLAS_CORETYPE" not in os.environ:
        env["OPENBLAS_CORETYPE"] = "Nehalem"
    return env


@pytest.mark.slow
def test_numeric_tests_pass_under_a_second_floating_point_setting() -> None:
    env = second_setting()
    # the files that mark tests numeric (collecting the whole suite would import every test module: ~10 s)
    tests = sorted(f for f in (ROOT / "tests").glob("test_*.py") if f.name != Path(__file__).name)
    files = [str(f) for f in tests if "pytest.mark.numeric" in f.read_text()]
    assert len(files) >= 10, files
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-m", "numeric", "-p", "no:cacheprovider", "-n", "0", *files],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    lines = run.stdout.splitlines()
    setting = next((line for line in lines if line.startswith("floating point:")), "no setting reported")
    tail = "\n".join(lines[-40:])
    assert run.returncode == 0, f"numeric tests failed under {setting}:\n{tail}\n{run.stderr[-2000:]}"
    assert "torch DEFAULT" in setting and "cv2 optimised False" in setting, setting  # the setting took
    passed = re.search(r"(\d+) passed", lines[-1])
    assert passed and int(passed.group(1)) >= 100 and "skipped" not in lines[-1], lines[-1]  # 116 on 2026-12-22
