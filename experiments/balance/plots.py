"""PNG figures of a run: the data-efficiency sweep, heat maps of ``L``, a trajectory of beliefs."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

STATE_NAMES = ("x", "θ", "ẋ", "θ̇")


def _save(figure, path: Path) -> Path:
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def sweep_plot(rows: list[dict], path: Path) -> Path:
    """Success rate and stabilisation error (median, 5-95% band) against training trajectories (like Fig. 3)."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    for variant in sorted({row["variant"] for row in rows}):
        mine = sorted((row for row in rows if row["variant"] == variant), key=lambda row: row["size"])
        sizes = [row["size"] for row in mine]
        style = dict(marker="o", label=variant, linestyle="--" if variant == "lyapunov" else "-")  # often == none
        left.plot(sizes, [100 * row["test"]["success_rate"] for row in mine], **style)
        median = [row["test"]["error_median"] for row in mine]
        right.plot(sizes, median, **style)
        low, high = ([row["test"][key] for row in mine] for key in ("error_p05", "error_p95"))
        right.fill_between(sizes, low, high, alpha=0.2)
    left.set(xlabel="training trajectories", ylabel="success (%)", ylim=(-5, 105), title="closed-loop success")
    right.set(xlabel="training trajectories", ylabel="error", yscale="log", title="stabilisation error (5-95%)")
    for axis in (left, right):
        axis.set_xscale("log")
        axis.grid(alpha=0.3)
        axis.legend()
    return _save(figure, path)


def robustness_curves(rows: list[dict], path: Path) -> Path:
    """Success of the plain and the robust observer against occlusion, noise and shift (one panel each;
    the clean score at strength 0 of every panel)."""
    clean = next(row for row in rows if row["curve"] == "clean")
    curves = [curve for curve in ("occlusion", "noise", "shift") if any(row["curve"] == curve for row in rows)]
    units = {"occlusion": "occluded fraction (%)", "noise": "pixel noise σ (grey levels)", "shift": "camera shift (px)"}
    figure, axes = plt.subplots(1, max(1, len(curves)), figsize=(4 * max(1, len(curves)), 3.4), squeeze=False)
    for axis, curve in zip(axes[0], curves, strict=False):
        mine = [clean, *sorted((row for row in rows if row["curve"] == curve), key=lambda row: row["strength"])]
        scale = 100 if curve == "occlusion" else 1
        strengths = [scale * row["strength"] for row in mine]
        for name, style in (("plain", dict(marker="o")), ("robust", dict(marker="s", linestyle="--"))):
            axis.plot(strengths, [100 * row[name]["success_rate"] for row in mine], label=name, **style)
        axis.set(xlabel=units[curve], ylabel="success (%)", ylim=(-5, 105), title=curve)
        axis.grid(alpha=0.3)
        axis.legend()
    return _save(figure, path)


def gain_heatmaps(gain_l: np.ndarray, image_shape: tuple[int, int], outline: np.ndarray | None, path: Path,
                  title: str) -> Path:
    """Each row of ``L (4, H*W)`` as an image (row-major), cropped to where gains are non-zero, with a frame
    ``outline (H, W)`` (the cart-pole at rest) contoured over it when given."""
    height, width = image_shape
    window = _support_window(gain_l.reshape(-1, height, width))
    figure, axes = plt.subplots(1, 4, figsize=(15, 3.4))
    for row, (axis, name) in enumerate(zip(axes, STATE_NAMES, strict=True)):
        image = gain_l[row].reshape(height, width)[window]
        bound = float(np.abs(image).max()) or 1.0
        shown = axis.imshow(image, cmap="RdBu_r", vmin=-bound, vmax=bound)
        if outline is not None:
            axis.contour(outline[window], levels=[0.5 * float(outline.max())], colors="k", linewidths=0.6)
        axis.set_title(f"L row {row} ({name})")
        axis.axis("off")
        figure.colorbar(shown, ax=axis, fraction=0.046)
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
    return path


def _support_window(gains: np.ndarray, margin: int = 4) -> tuple[slice, slice]:
    """Rows and columns around the non-zero gains (the whole frame when all are zero)."""
    rows, columns = np.nonzero(np.abs(gains).max(axis=0))
    if rows.size == 0:
        return slice(None), slice(None)
    height, width = gains.shape[1:]
    return (slice(max(rows.min() - margin, 0), min(rows.max() + margin + 1, height)),
            slice(max(columns.min() - margin, 0), min(columns.max() + margin + 1, width)))


def belief_frames(true_frames: np.ndarray, believed_frames: np.ndarray, times: np.ndarray, path: Path) -> Path:
    """Row 1: what the camera saw; row 2: the cart-pole rendered at the observer's estimate."""
    count = len(times)
    figure, axes = plt.subplots(2, count, figsize=(2.2 * count, 3.6))
    for column in range(count):
        for row, frames in enumerate((true_frames, believed_frames)):
            axes[row, column].imshow(frames[column], cmap="gray", vmin=0, vmax=255)
            axes[row, column].set_xticks([])
            axes[row, column].set_yticks([])
        axes[0, column].set_title(f"t = {times[column]:.2f} s", fontsize=9)
    axes[0, 0].set_ylabel("camera")
    axes[1, 0].set_ylabel("belief")
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
    return path
