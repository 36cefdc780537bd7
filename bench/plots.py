"""Figures of ``bench quality``: the convergence curve and the side-by-side comparison.

matplotlib with the Agg back end (no display needed), imported only here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench import metrics
from services.imageio import tonemap


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def convergence_plot(path: str | Path, result: dict) -> None:
    """log-log relMSE against wall time, one line per method; stars: the equal-time error at T."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for index, (name, entry) in enumerate(result["methods"].items()):
        color = f"C{index % 10}"
        curve = np.array(entry["curve"], dtype=float)
        ax.plot(curve[:, 0], curve[:, 1], "o-", color=color, label=name, markersize=4)
        if entry.get("relmse_at_budget"):
            ax.plot([result["seconds"]], [entry["relmse_at_budget"]], "*", color=color, markersize=10)
    ax.axvline(result["seconds"], color="0.5", linestyle="--", linewidth=1, label=f"budget {result['seconds']:g} s")
    noise = result.get("reference", {}).get("noise_relmse")
    if noise:
        ax.axhline(noise, color="0.7", linestyle=":", linewidth=1, label="reference noise (est.)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time per frame [s]")
    ax.set_ylabel("relMSE (eps 0.01)")
    w, h = result["resolution"]
    ax.set_title(f"{Path(result['scene']).parent.name or result['scene']}  {w}x{h}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def compare_plot(path: str | Path, reference: np.ndarray, images: dict[str, np.ndarray], result: dict,
                 reference_variance: np.ndarray | None = None) -> None:
    """Row 1: the reference and each method's last rung (one exposure); row 2: relative squared error
    per pixel, on one log scale, under the reference: its own estimated noise (variance / (ref^2 + 0.01))."""
    plt = _pyplot()
    lum = np.nan_to_num(reference) @ metrics.LUMINANCE
    white = float(np.percentile(lum, 99)) if lum.size else 1.0
    exposure = 1.0 / white if white > 0 else 1.0
    h, w = reference.shape[:2]
    columns = 1 + len(images)
    panel = 3.0
    fig, axes = plt.subplots(2, columns, figsize=(panel * columns, 2 * panel * h / w + 0.9), dpi=110, squeeze=False)
    maps = {name: metrics.relative_error_map(img, reference) for name, img in images.items()}
    positive = np.concatenate([m[m > 0].ravel() for m in maps.values()] or [np.array([1e-4])])
    vmax = float(np.percentile(positive, 99)) if positive.size else 1.0
    vmin = max(vmax * 1e-4, 1e-8)
    from matplotlib.colors import LogNorm
    norm = LogNorm(vmin=vmin, vmax=max(vmax, vmin * 10))

    axes[0, 0].imshow(tonemap(reference, exposure))
    axes[0, 0].set_title(f"reference {result['reference']['spp']} spp", fontsize=8)
    image = None
    if reference_variance is not None:
        noise = np.mean(np.asarray(reference_variance, dtype=np.float64)[..., None]
                        / (np.asarray(reference, dtype=np.float64) ** 2 + metrics.EPSILON), axis=-1)
        image = axes[1, 0].imshow(np.clip(noise, vmin, None), cmap="inferno", norm=norm)
        axes[1, 0].set_title("reference noise (est.)", fontsize=8)
    else:
        axes[1, 0].text(0.5, 0.5, "relative squared error\n(img-ref)² / (ref² + 0.01)\nmean over RGB",
                        ha="center", va="center", fontsize=8, transform=axes[1, 0].transAxes)
    for col, (name, img) in enumerate(images.items(), start=1):
        entry = result["methods"][name]
        axes[0, col].imshow(tonemap(img, exposure))
        axes[0, col].set_title(f"{name}: {entry['spp']} spp, {entry['time_s']:.2f} s", fontsize=8)
        image = axes[1, col].imshow(np.clip(maps[name], vmin, None), cmap="inferno", norm=norm)
        axes[1, col].set_title(f"relMSE {entry['relmse']:.4g}", fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if image is not None:
        fig.colorbar(image, ax=axes[1, :].tolist(), fraction=0.02, pad=0.01)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
