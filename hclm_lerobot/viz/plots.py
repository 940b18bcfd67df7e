"""The studies' figures (matplotlib, Agg backend; PNG files).

Every function takes the study's numbers (plain lists, arrays and dicts, as the study's JSON holds
them), writes one PNG and returns its path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "compliance_internal_force",
    "grid_heatmaps",
    "latency_success",
    "obstacle_trajectory",
    "push_timeseries",
    "success_drop_heatmap",
]

DPI = 110


def _save(fig, path: Path) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return str(path)


def _grid_axes(ax, forces: Sequence[float], durations: Sequence[float]) -> None:
    ax.set_xticks(range(len(forces)), [f"{f:.0f}" for f in forces])
    ax.set_yticks(range(len(durations)), [f"{d:.1f}" for d in durations])
    ax.set_xlabel("push force [N]")
    ax.set_ylabel("duration [s]")


def grid_heatmaps(panels: Sequence[tuple[np.ndarray, str, str]], forces: Sequence[float], durations: Sequence[float],
                  path: Path) -> str:
    """One heatmap per ``(values (durations, forces), title, cell format)`` over the push grid."""
    fig, axes = plt.subplots(1, len(panels), figsize=(4.7 * len(panels), 3.6), squeeze=False)
    for ax, (data, title, fmt) in zip(axes[0], panels, strict=True):
        im = ax.imshow(data, origin="lower", cmap="viridis", aspect="auto")
        _grid_axes(ax, forces, durations)
        ax.set_title(title)
        for (a, b), v in np.ndenumerate(data):
            ax.text(b, a, format(v, fmt), ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax)
    return _save(fig, path)


def success_drop_heatmap(drop_pct: np.ndarray, forces: Sequence[float], durations: Sequence[float], title: str,
                         path: Path) -> str:
    """The success-rate drop [%] (durations, forces) over the push grid, 0..100."""
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    im = ax.imshow(drop_pct, origin="lower", cmap="magma_r", aspect="auto", vmin=0, vmax=100)
    _grid_axes(ax, forces, durations)
    ax.set_title(title)
    for (a, b), v in np.ndenumerate(drop_pct):
        ax.text(b, a, f"{v:.0f}", ha="center", va="center", color="c", fontsize=9)
    fig.colorbar(im, ax=ax)
    return _save(fig, path)


def push_timeseries(series: Sequence[tuple[Sequence[float], Sequence[float], str, str]], push_s: tuple[float, float],
                    push_label: str, title: str, path: Path, threshold_m: float | None = None) -> str:
    """Deviation curves ``(t [s], deviation [m], label, line style)`` in cm, the push interval
    ``push_s = (start, end)`` shaded, and an optional horizontal ``threshold_m``."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for t, dev, label, style in series:
        ax.plot(t, np.asarray(dev) * 100, style, label=label)
    ax.axvspan(*push_s, color="red", alpha=0.15, label=push_label)
    if threshold_m is not None:
        ax.axhline(100 * threshold_m, color="k", lw=0.8, ls=":", label=f"{100 * threshold_m:.0f} cm")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("deviation [cm]")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def obstacle_trajectory(base_xy: np.ndarray, centre: np.ndarray, radius_m: float, rho_m: float, title: str,
                        path: Path) -> str:
    """Both bases' paths ``base_xy`` (T, 2, 2) [m] around a post at ``centre`` (radius ``radius_m``)
    and its barrier's zero level ``h = 0`` (radius ``radius_m + rho_m``)."""
    fig, ax = plt.subplots(figsize=(5, 5))
    for i, name in enumerate(("robot A", "robot B")):
        ax.plot(base_xy[:, i, 0], base_xy[:, i, 1], label=f"{name} base")
    ax.add_patch(plt.Circle(centre, radius_m, color="orange", label="obstacle"))
    ax.add_patch(plt.Circle(centre, radius_m + rho_m, color="orange", fill=False, ls="--", label="barrier h=0"))
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return _save(fig, path)


def compliance_internal_force(panels: dict[str, list[tuple[Sequence[float], Sequence[float], str]]], subtitle: str,
                              path: Path, bands_n: tuple[float, float] = (15.0, 50.0)) -> str:
    """Per task (one panel each), ``(t [s], ‖f_int‖ [N], label)`` curves; the ``bands_n`` lines
    mark the paper's comfortable and harmful internal force."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 3.6), squeeze=False)
    for ax, (task, curves) in zip(axes[0], panels.items(), strict=True):
        for t, f, label in curves:
            ax.plot(t, f, label=label, lw=0.9)
        ax.axhline(bands_n[0], color="g", ls=":", lw=0.8)
        ax.axhline(bands_n[1], color="r", ls=":", lw=0.8)
        ax.set_title(f"{task}: {subtitle}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("‖f_int‖ [N]")
        ax.legend(fontsize=7)
    return _save(fig, path)


def latency_success(latency_ms: Sequence[float], success_rate: Sequence[float], hidden_below_ms: float, title: str,
                    path: Path) -> str:
    """Success rate [%] against inference latency [ms]; a marker at the latency the asynchronous
    schedule hides fully (``d = T_a / 2``)."""
    fig, ax = plt.subplots(figsize=(6, 3.4))
    ax.plot(latency_ms, [100 * r for r in success_rate], "o-")
    ax.axvline(hidden_below_ms, color="k", lw=0.8, ls=":", label="d = T_a / 2 (latency fully hidden below)")
    ax.set_xlabel("inference latency [ms]")
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(-5, 105)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)
