"""Starting Mitsuba with the configured variant, or failing with a message that says what to install.

Dr.Jit's LLVM back end aborts the whole process (not an exception) at its first
kernel when it loads an LLVM older than 19, so the library is checked *before*
the variant is set. ``mi.set_variant`` must also run before any class that
subclasses ``mi.SamplingIntegrator`` is defined (mitsuba3 #1611), which is why the
integrator module is imported only after :func:`init_mitsuba`.
"""

from __future__ import annotations

import glob
import os
import re

LLVM_SEARCH = ["/usr/lib/x86_64-linux-gnu/libLLVM.so.19*", "/usr/lib/*/libLLVM.so.19*",
               "/usr/lib/llvm-19/lib/libLLVM*.so*", "/usr/local/lib/libLLVM.so.19*"]
MIN_LLVM_MAJOR = 19


class VariantError(RuntimeError):
    """The requested Mitsuba variant cannot start on this machine."""


def _llvm_major(path: str) -> int | None:
    match = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    return int(match.group(1)) if match else None


def find_libllvm() -> str:
    """The libLLVM Dr.Jit should load: $DRJIT_LIBLLVM_PATH if set, else a system LLVM 19."""
    configured = os.environ.get("DRJIT_LIBLLVM_PATH")
    if configured:
        if not os.path.exists(configured):
            raise VariantError(
                f"DRJIT_LIBLLVM_PATH={configured} does not exist. Install LLVM 19 "
                "(apt-get install libllvm19) and set DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
            )
        major = _llvm_major(configured)
        if major is not None and major < MIN_LLVM_MAJOR:
            raise VariantError(
                f"DRJIT_LIBLLVM_PATH={configured} is LLVM {major}; Dr.Jit 1.5 needs LLVM >= {MIN_LLVM_MAJOR}. "
                "Install it with: apt-get install libllvm19"
            )
        return configured
    for pattern in LLVM_SEARCH:
        found = sorted(glob.glob(pattern))
        if found:
            return found[0]
    raise VariantError(
        "The llvm_ad_rgb variant needs LLVM 19, which was not found. Install it with: "
        "apt-get install libllvm19 (or set DRJIT_LIBLLVM_PATH to a libLLVM.so of version >= 19), "
        "or use PSSFARM_VARIANT=cuda_ad_rgb on a machine with an NVIDIA GPU."
    )


_active_variant: str | None = None


def init_mitsuba(variant: str = "llvm_ad_rgb", threads: int = 0):
    """Set the Mitsuba variant once per process and return the ``mitsuba`` module.

    ``threads`` > 0 limits Dr.Jit's thread pool and numba's (the tree kernels) to that many
    threads (one per core is the default).
    Calling again with the same variant is free; another variant in the same process is an error,
    because the integrator classes are bound to the first one.
    """
    global _active_variant
    if _active_variant is not None:
        if variant != _active_variant:
            raise VariantError(f"this process already renders with {_active_variant}; start another for {variant}")
        import mitsuba as mi
        return mi
    if variant.startswith("llvm_"):
        os.environ["DRJIT_LIBLLVM_PATH"] = find_libllvm()
    import drjit as dr
    import mitsuba as mi

    if variant not in mi.variants():
        raise VariantError(f"Mitsuba variant {variant!r} is not built; available: {', '.join(mi.variants())}")
    try:
        mi.set_variant(variant)
        if threads > 0:
            dr.set_thread_count(threads)
            # The tree kernels' thread pool (numba) gets the same limit: a worker given one
            # core must not spread its tree work over all of them.
            import numba
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        # Touch the back end now, so a missing driver fails here with our message.
        dr.eval(mi.Float(1.0) + 1.0)
    except Exception as exc:  # noqa: BLE001 - re-raised with what to do about it
        hint = ("an NVIDIA GPU with a CUDA driver is needed for cuda_ad_rgb; use PSSFARM_VARIANT=llvm_ad_rgb on a CPU machine"
                if variant.startswith("cuda") else "check that libllvm19 is installed")
        raise VariantError(f"Mitsuba variant {variant} cannot start: {exc}. {hint}") from exc
    _active_variant = variant
    return mi
