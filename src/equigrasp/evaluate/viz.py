"""Pictures of grasps on point clouds: plotly HTML (interactive) and matplotlib PNG.

Grippers are drawn as the usual ACRONYM / GraspNet "fork" (stem from the hand base to the
palm, bar between the fingers, two fingers to the tips), in the gripper frame of
:mod:`equigrasp.gripper` (+z approach, x closing).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from equigrasp.gripper import FINGER_BOX, PALM_BOX

__all__ = ["gripper_segments", "save_html", "save_png"]


def _fork() -> np.ndarray:
    """The marker's 4 segments ``(4, 2, 3)`` in the gripper frame (metres)."""
    x = float(FINGER_BOX.lo[0] + FINGER_BOX.hi[0]) / 2.0
    zp, zt = float(PALM_BOX.hi[2]), float(FINGER_BOX.hi[2])
    return np.array(
        [
            [[0, 0, 0], [0, 0, zp]],
            [[-x, 0, zp], [x, 0, zp]],
            [[x, 0, zp], [x, 0, zt]],
            [[-x, 0, zp], [-x, 0, zt]],
        ],
        dtype=np.float64,
    )


def gripper_segments(grasps: np.ndarray) -> np.ndarray:
    """Marker segments of ``grasps (G, 4, 4)`` in the world frame: ``(G, 4, 2, 3)``."""
    g = np.asarray(grasps, dtype=np.float64)
    if g.ndim != 3 or g.shape[1:] != (4, 4):
        raise ValueError(f"grasps must be (G, 4, 4), got {g.shape}")
    f = _fork()
    return np.einsum("gij,skj->gski", g[:, :3, :3], f) + g[:, None, None, :3, 3]


def _colors(n: int, success: Sequence[bool] | None) -> list[str]:
    if success is None:
        return ["rgb(0,160,230)"] * n
    return ["rgb(30,170,60)" if s else "rgb(220,40,40)" for s in success]


def save_html(
    path: str | Path,
    points: np.ndarray,
    grasps: np.ndarray,
    title: str = "EquiGraspFlow grasps",
    success: Sequence[bool] | None = None,
    self_contained: bool = True,
) -> Path:
    """Interactive 3-D view: ``points (N, 3)`` and gripper markers of ``grasps (G, 4, 4)``.

    ``self_contained`` embeds plotly.js (~4 MB, works offline); else it is loaded from the
    plotly CDN when the page is opened (small file, needs internet).
    """
    import plotly.graph_objects as go

    pts = np.asarray(points, dtype=np.float64)
    segs = gripper_segments(grasps)
    cols = _colors(len(segs), success)
    traces = [
        go.Scatter3d(
            x=pts[:, 0],
            y=pts[:, 1],
            z=pts[:, 2],
            mode="markers",
            marker={"size": 2, "color": "rgb(90,90,90)"},
            name="points",
        )
    ]
    for colour in sorted(set(cols)):
        xs: list[float | None] = []
        ys: list[float | None] = []
        zs: list[float | None] = []
        for s, c in zip(segs, cols, strict=True):
            if c != colour:
                continue
            for a, b in s:
                xs += [a[0], b[0], None]
                ys += [a[1], b[1], None]
                zs += [a[2], b[2], None]
        traces.append(
            go.Scatter3d(
                x=xs, y=ys, z=zs, mode="lines", line={"color": colour, "width": 3}, name="grippers"
            )
        )
    fig = go.Figure(traces)
    fig.update_layout(title=title, scene={"aspectmode": "data"}, margin={"l": 0, "r": 0, "b": 0})
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.write_html(str(p), include_plotlyjs=True if self_contained else "cdn")
    return p


def save_png(
    path: str | Path,
    points: np.ndarray,
    grasps: np.ndarray,
    title: str = "EquiGraspFlow grasps",
    success: Sequence[bool] | None = None,
    views: Sequence[tuple[float, float]] = ((25, -60), (25, 30)),
    dpi: int = 110,
    hidden: np.ndarray | None = None,
) -> Path:
    """Static picture (one panel per ``(elevation, azimuth)`` view), headless (Agg).

    ``points (N, 3)`` are drawn grey, ``grasps (G, 4, 4)`` as forks (green / red by
    ``success``); ``hidden (M, 3)``, e.g. the surface a partial view did not see, in light
    blue."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    pts = np.asarray(points, dtype=np.float64)
    segs = gripper_segments(grasps)
    cols = ["tab:green" if s else "tab:red" for s in success] if success is not None else None
    fig = plt.figure(figsize=(5.0 * len(views), 5.0))
    allp = np.concatenate([pts, segs.reshape(-1, 3)])
    centre = (allp.max(0) + allp.min(0)) / 2
    half = float((allp.max(0) - allp.min(0)).max()) / 2 * 1.05
    for i, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), i + 1, projection="3d")
        if hidden is not None:
            h = np.asarray(hidden, dtype=np.float64)
            ax.scatter(h[:, 0], h[:, 1], h[:, 2], s=0.8, c="lightsteelblue", depthshade=False)
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1.5, c="0.35", depthshade=False)
        lines = segs.reshape(-1, 2, 3)
        colours = np.repeat(np.array(cols), 4) if cols is not None else "tab:blue"
        ax.add_collection3d(Line3DCollection(lines, colors=colours, linewidths=1.0))
        for k, setter in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
            setter(centre[k] - half, centre[k] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.tick_params(labelsize=6)
    fig.suptitle(title)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi)
    plt.close(fig)
    return p
