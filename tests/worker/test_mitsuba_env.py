"""Starting the Mitsuba variant: clear errors instead of an LLVM abort or a bare traceback.

Each case runs in a fresh interpreter, since a process sets its variant once.
"""

import os
import subprocess
import sys

import pytest

from worker.engine.mitsuba_env import VariantError, find_libllvm

START = "from worker.engine.mitsuba_env import init_mitsuba; init_mitsuba({variant!r}); print('started')"


def _start(variant, **env):
    full_env = {**os.environ, **env}
    return subprocess.run([sys.executable, "-c", START.format(variant=variant)], capture_output=True, text=True,
                          env=full_env, timeout=120, cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))


def test_llvm_variant_starts():
    run = _start("llvm_ad_rgb")
    assert run.returncode == 0 and "started" in run.stdout, run.stderr


def test_old_llvm_is_refused_with_what_to_install(tmp_path):
    old = tmp_path / "libLLVM-15.so.1"
    old.write_bytes(b"")
    run = _start("llvm_ad_rgb", DRJIT_LIBLLVM_PATH=str(old))
    assert run.returncode != 0
    assert "LLVM 15" in run.stderr and "apt-get install libllvm19" in run.stderr


def test_missing_llvm_path_is_refused(monkeypatch, tmp_path):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "nope.so"))
    with pytest.raises(VariantError, match="does not exist"):
        find_libllvm()


def test_cuda_without_a_gpu_says_so():
    if os.path.exists("/dev/nvidia0"):
        pytest.skip("this machine has an NVIDIA GPU")
    run = _start("cuda_ad_rgb")
    assert run.returncode != 0
    assert "cuda_ad_rgb" in run.stderr and "llvm_ad_rgb" in run.stderr
