"""The frame's denoised layer: Intel Open Image Denoise (the ``pyoidn`` binding, CPU).

OIDN's ``RT`` filter takes the noisy HDR beauty with the albedo and normal AOVs (which it
prefilters itself: ours are Monte Carlo estimates too, ``clean_aux`` off) and returns the
denoised beauty. It runs in the compositor on the assembled frame, after the tiles are added up,
so a denoised frame is the same whatever the workers (OIDN on the CPU gives the same bits for the
same input, tested). The noisy beauty is always kept beside it.
"""

from __future__ import annotations

import time

import numpy as np


class DenoiseError(RuntimeError):
    """The frame cannot be denoised (no albedo or normal layer)."""


def denoise(rgb: np.ndarray, aovs: dict[str, np.ndarray]) -> tuple[np.ndarray, float]:
    """(the denoised (H, W, 3) float32 beauty, seconds it took) from ``rgb`` and the frame's
    ``albedo.R/G/B`` and ``normal.X/Y/Z`` channels (``compositor.AssembledFrame.aovs``)."""
    import pyoidn

    from services.render_spec import DENOISE_AOVS, aov_channel_names

    names = aov_channel_names(DENOISE_AOVS)  # albedo.R, .G, .B, normal.X, .Y, .Z
    missing = [name for name in names if name not in aovs]
    if missing:
        raise DenoiseError(f"denoising needs the albedo and normal AOVs; the frame lacks {', '.join(missing)}")
    albedo = np.stack([aovs[n] for n in names[:3]], axis=-1).astype(np.float32).clip(0.0, 1.0)
    normal = np.stack([aovs[n] for n in names[3:]], axis=-1).astype(np.float32).clip(-1.0, 1.0)
    # OIDN wants finite, non-negative HDR colour.
    color = np.nan_to_num(np.asarray(rgb, np.float32), nan=0.0, posinf=0.0, neginf=0.0).clip(0.0, None)
    start = time.perf_counter()
    out = pyoidn.denoise(np.ascontiguousarray(color), np.ascontiguousarray(albedo), np.ascontiguousarray(normal),
                         hdr=True, quality="high")
    return np.asarray(out, np.float32), time.perf_counter() - start
