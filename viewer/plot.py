"""PNG figures for reports, like the thesis' Fig. 7-2 and Fig. 7-4 (needs the ``plot`` extra, matplotlib).

:func:`plot_tubes` draws the tubes of every task over the scene, one panel per
environment: each tube as its mean line plus the 1σ ellipse of every few
steps' position covariance, the objects as labelled squares (3-D tubes are
shown from above, with the x–y block of their covariance).
:func:`plot_loglik` draws the log likelihood of every task, and "unknown",
against time, one panel per recorded run.
Colours are those of the live viewer (:func:`viewer.scene.task_colors`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from pft import FlowTube, State

from .scene import UNKNOWN, ellipsoid_transforms, task_colors


def _pyplot():
    try:
        import matplotlib  # noqa: PLC0415 - optional dependency
    except ImportError:
        raise ImportError("pft plot needs matplotlib: pip install 'pft[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    return plt


def _hex(color: int) -> str:
    return f"#{color:06x}"


def ellipse_outlines(tube: FlowTube, *, max_count: int = 30, n_vertices: int = 48) -> np.ndarray:
    """Top-view 1σ ellipse outlines of the tube's steps, shape (n_ellipses, n_vertices, 2)."""
    T = ellipsoid_transforms(tube, max_count=max_count)
    angles = np.linspace(0.0, 2 * np.pi, n_vertices)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if tube.n_dims == 2:
        B = T[:, :2, :2]
    else:
        # the x–y marginal of a 3-D Gaussian: its own eigen-decomposition, not a slice of the 3-D one
        A = T[:, :3, :3]
        w, V = np.linalg.eigh((A @ np.swapaxes(A, 1, 2))[:, :2, :2])
        B = V * np.sqrt(np.maximum(w, 0.0))[:, None, :]
    return np.einsum("kij,vj->kvi", B, circle) + T[:, None, :2, 3]


def plot_tubes(panels: Sequence[tuple[Mapping[str, FlowTube], State | None]], path: str | Path, *,
               titles: Sequence[str] | None = None, max_ellipses: int = 30) -> Path:
    """Write a PNG with one panel per ``(tubes, environment)`` pair (like Fig. 7-2).

    Positions are in world units (x right, y up); ``path`` is returned.
    """
    if not panels:
        raise ValueError("panels: expected at least one (tubes, environment) pair")
    plt, fig, axes, colors = _figure(len(panels), 4.6, {label for tubes, _ in panels for label in tubes})
    from matplotlib.patches import Polygon  # noqa: PLC0415

    for ax, (tubes, env) in zip(axes[0], panels):
        for label in sorted(tubes):
            tube, c = tubes[label], _hex(colors[label])
            for outline in ellipse_outlines(tube, max_count=max_ellipses):
                ax.add_patch(Polygon(outline, closed=True, facecolor=c, edgecolor=c, alpha=0.12, lw=0.5))
            ax.plot(tube.positions[:, 0], tube.positions[:, 1], color=c, lw=1.8, label=label)
        if env is not None:
            ax.plot(env.P[0, 0], env.P[0, 1], "o", color="black", ms=5)
            for b in range(1, env.n_points):
                ax.plot(env.P[b, 0], env.P[b, 1], "s", color="#8b5a2b", ms=8)
                ax.annotate(env.names[b], env.P[b, :2], textcoords="offset points", xytext=(6, 6), fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    return _save(plt, fig, axes, titles, path)


def plot_loglik(runs: Sequence[tuple[np.ndarray, Mapping[str, np.ndarray]]], path: str | Path, *,
                titles: Sequence[str] | None = None) -> Path:
    """Write a PNG of log likelihood against time, one panel per run (like Fig. 7-4).

    Each run is ``(t (n_steps,), {label: loglik (n_steps,)})`` in seconds and
    nats; ``-inf`` values are left out of the line. "unknown" is dashed grey.
    """
    if not runs:
        raise ValueError("runs: expected at least one (t, loglik) pair")
    plt, fig, axes, colors = _figure(len(runs), 3.6, {label for _, ll in runs for label in ll})
    for ax, (t, loglik) in zip(axes[0], runs):
        t = np.asarray(t, dtype=float)
        for label in sorted(loglik, key=lambda x: (x == UNKNOWN, x)):
            v = np.asarray(loglik[label], dtype=float)
            if v.shape != t.shape:
                raise ValueError(f"loglik[{label!r}]: expected shape {t.shape}, got {v.shape}")
            v = np.where(np.isfinite(v), v, np.nan)
            style = dict(color=_hex(colors[label]), lw=1.6, ls="--" if label == UNKNOWN else "-")
            ax.plot(t, v, label=label, **style)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("log likelihood")
        ax.grid(True, alpha=0.3)
    return _save(plt, fig, axes, titles, path)


def _figure(n_panels: int, height: float, labels: set[str]):
    """pyplot, a figure of ``n_panels`` panels side by side, its axes (1, n_panels) and each label's colour."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, n_panels, figsize=(5 * n_panels, height), squeeze=False)
    return plt, fig, axes, task_colors(sorted(labels))


def _save(plt, fig, axes, titles: Sequence[str] | None, path: str | Path) -> Path:
    """Titles, the legend of the first panel, then the PNG at ``path``."""
    for k, ax in enumerate(axes[0]):
        if titles is not None:
            ax.set_title(titles[k])
    axes[0][0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
