"""Plotly figures of a report: learning curves, per-frame errors, trajectories, 3D scenes.

Each function returns a ``plotly.graph_objects.Figure``; :mod:`depthstream.report.page`
embeds them with one copy of Plotly's offline bundle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from depthstream.evaluation.trajectory import read_tum, relative_poses, snippet_errors
from depthstream.viz.curves import DEFAULT_METRIC, LOSS_KEYS, curve

MAX_POINTS_3D = 40_000
"""Points drawn in a 3D view at most (a browser turns 40 k WebGL points smoothly)."""

MAX_FACES_3D = 60_000
"""A mesh with more faces is shown as its point cloud only."""

CAMERA_PATH_COLOUR = "#ff2020"


def _go():
    import plotly.graph_objects as go

    return go


def learning_curve_figure(history: list[dict], metric: str = DEFAULT_METRIC):
    """Train / validation loss (left axis) and the validation ``metric`` (right axis) per epoch."""
    go = _go()
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=2, subplot_titles=("loss", f"validation {metric.removeprefix('val_')}"))
    for key, dash in zip(LOSS_KEYS, ("solid", "dash")):
        x, y = curve(history, key)
        if x.size:
            fig.add_trace(go.Scatter(x=x, y=y, name=key, mode="lines+markers", line={"dash": dash}), 1, 1)
    x, y = curve(history, metric)
    if x.size:
        fig.add_trace(go.Scatter(x=x, y=y, name=metric, mode="lines+markers"), 1, 2)
    fig.update_xaxes(title_text="epoch")
    fig.update_layout(height=340, margin={"t": 40, "b": 40, "l": 50, "r": 20})
    return fig


def per_frame_figure(records: list[dict], metric: str = "abs_rel"):
    """``metric`` of every scored image against its frame index, one line per sequence."""
    go = _go()
    fig = go.Figure()
    sequences = sorted({r["sequence"] for r in records})
    for seq in sequences:
        rows = sorted((r for r in records if r["sequence"] == seq), key=lambda r: r["frame"])
        fig.add_trace(go.Scatter(
            x=[r["frame"] for r in rows], y=[r[metric] for r in rows], name=seq or "(unnamed)",
            mode="lines+markers",
        ))
    fig.update_layout(height=320, xaxis_title="frame", yaxis_title=metric, margin={"t": 30, "b": 40, "l": 50, "r": 20})
    return fig


def align_like_snippet_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> np.ndarray:
    """``pred`` moved as :func:`~depthstream.evaluation.trajectory.compute_ate` moves it before scoring.

    The first positions are made to coincide, then the least-squares scale
    ``s = Σ gt·pred' / Σ pred'²`` (``pred' = pred + gt_0 - pred_0``) multiplies it:
    ``compute_ate(gt, pred) = sqrt(Σ ‖aligned - gt‖²) / N``.

    Args:
        gt_xyz, pred_xyz: ``(N, 3)`` camera positions.

    Returns:
        ``(N, 3)`` float64 aligned prediction.
    """
    gt = np.asarray(gt_xyz, dtype=np.float64)
    pred = np.asarray(pred_xyz, dtype=np.float64)
    pred = pred + (gt[0] - pred[0])
    denom = float((pred**2).sum())
    scale = float((gt * pred).sum()) / denom if denom > 0 else 0.0
    return pred * scale


def trajectory_data(gt_tum: Path, pred_tum: Path, snippet: int = 5) -> dict[str, np.ndarray]:
    """Positions and per-snippet errors of one pose evaluation's two TUM files.

    Returns:
        ``gt`` and ``pred`` ``(F, 3)`` positions, the prediction aligned to the ground truth
        over the whole sequence as the snippet ATE aligns each snippet
        (:func:`align_like_snippet_ate`), and ``ate`` / ``re`` ``(F-2,)``: the per-snippet
        errors of :func:`~depthstream.evaluation.trajectory.snippet_errors` (``re`` in radians).
    """
    _, gt = read_tum(gt_tum)
    _, pred = read_tum(pred_tum)
    if gt.shape != pred.shape:
        raise ValueError(f"'{gt_tum}' holds {gt.shape[0]} poses but '{pred_tum}' {pred.shape[0]}.")
    ate, re = snippet_errors(gt, relative_poses(pred), snippet)
    gt_xyz = gt[:, :3, 3].numpy()
    return {
        "gt": gt_xyz,
        "pred": align_like_snippet_ate(gt_xyz, pred[:, :3, 3].numpy()),
        "ate": ate.numpy(),
        "re": re.numpy(),
    }


def trajectory_figure(data: dict[str, np.ndarray]):
    """Top view (x, z) of the ground-truth and the aligned predicted camera path, and the
    per-snippet ATE and rotation error."""
    go = _go()
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=2, subplot_titles=("trajectory, top view (x, z)", "per 5-frame snippet"),
                        specs=[[{}, {"secondary_y": True}]])
    for name, key, dash in (("ground truth", "gt", "solid"), ("prediction (aligned)", "pred", "dash")):
        fig.add_trace(go.Scatter(x=data[key][:, 0], y=data[key][:, 2], name=name, mode="lines+markers",
                                 line={"dash": dash}, marker={"size": 4}), 1, 1)
    snippets = np.arange(data["ate"].shape[0])
    fig.add_trace(go.Scatter(x=snippets, y=data["ate"], name="ATE", mode="lines+markers"), 1, 2)
    fig.add_trace(go.Scatter(x=snippets, y=data["re"], name="RE (rad)", mode="lines+markers",
                             line={"dash": "dot"}), 1, 2, secondary_y=True)
    fig.update_xaxes(title_text="x", row=1, col=1)
    fig.update_yaxes(title_text="z", scaleanchor="x", row=1, col=1)
    fig.update_xaxes(title_text="snippet start frame", row=1, col=2)
    fig.update_layout(height=380, margin={"t": 40, "b": 40, "l": 50, "r": 20})
    return fig


def decimate(count: int, limit: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ``limit`` of ``count`` items, drawn without replacement (seeded)."""
    if count <= limit:
        return np.arange(count)
    return np.sort(np.random.default_rng(seed).choice(count, size=limit, replace=False))


def _load_ply(path: Path):
    """A trimesh object from a PLY file, or a ValueError naming it."""
    try:
        import trimesh
    except ImportError as exc:  # pragma: no cover - trimesh is in the dev extra
        raise ValueError("the 3D view reads PLY files with trimesh: pip install 'depthstream[mesh]'.") from exc
    try:
        return trimesh.load(str(path), process=False)
    except Exception as err:  # trimesh raises many types for a corrupt file
        raise ValueError(f"'{path}' could not be read as PLY ({err}).") from None


def _typed(array: np.ndarray) -> dict:
    """A float32 / int32 array as plotly.js's base64 typed-array spec ``{"dtype", "bdata"}``
    (what ``Figure.to_json`` writes for numpy arrays; ~4 bytes a value instead of ~20 as JSON text)."""
    import base64

    a = np.ascontiguousarray(array, dtype=np.int32 if np.issubdtype(np.asarray(array).dtype, np.integer) else np.float32)
    return {"dtype": "i4" if a.dtype == np.int32 else "f4", "bdata": base64.b64encode(a.tobytes()).decode("ascii")}


def _rgb_strings(colors: np.ndarray | None, n: int) -> list[str] | str:
    """``"#rrggbb"`` per row of ``(n, 3+)`` uint8 colours (one default blue without them)."""
    if colors is None or len(colors) != n:
        return "#3070b0"
    c = np.asarray(colors)[:, :3].astype(np.uint32)
    packed = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    return [f"#{v:06x}" for v in packed.tolist()]


def scene_figure(points: Path | None, mesh: Path | None, trajectory: Path | None) -> dict:
    """An orbit / zoom 3D view: the mesh (when small enough), the point cloud decimated to
    :data:`MAX_POINTS_3D` and the camera path in :data:`CAMERA_PATH_COLOUR`; axes hidden so
    that everything drawn is data.

    Returned as a plain Plotly figure dict (``{"data": [...], "layout": {...}}``), written
    without validation: validating 40 k per-point colours costs seconds and adds nothing.
    """
    traces: list[dict] = []
    shown_mesh = False
    if mesh is not None:
        m = _load_ply(mesh)
        faces = np.asarray(getattr(m, "faces", np.zeros((0, 3))))
        if 0 < len(faces) <= MAX_FACES_3D:
            v = np.asarray(m.vertices)
            vc = getattr(getattr(m, "visual", None), "vertex_colors", None)
            trace = {"type": "mesh3d", "x": _typed(v[:, 0]), "y": _typed(v[:, 1]), "z": _typed(v[:, 2]),
                     "i": _typed(faces[:, 0]), "j": _typed(faces[:, 1]), "k": _typed(faces[:, 2]),
                     "name": "mesh", "showlegend": True,
                     "flatshading": False, "lighting": {"ambient": 0.85, "diffuse": 0.5}}
            if vc is not None and len(vc) == len(v):
                trace["vertexcolor"] = _rgb_strings(np.asarray(vc), len(v))
            traces.append(trace)
            shown_mesh = True
    if points is not None:
        cloud = _load_ply(points)
        p = np.asarray(cloud.vertices)
        keep = decimate(len(p), MAX_POINTS_3D)
        colors = getattr(cloud, "colors", None)
        colors = None if colors is None or len(colors) != len(p) else np.asarray(colors)[keep]
        traces.append({"type": "scatter3d", "x": _typed(p[keep, 0]), "y": _typed(p[keep, 1]), "z": _typed(p[keep, 2]),
                       "mode": "markers",
                       "marker": {"size": 1.5, "color": _rgb_strings(colors, len(keep))},
                       "name": f"points ({len(keep)} of {len(p)})", "visible": "legendonly" if shown_mesh else True})
    if trajectory is not None:
        _, poses = read_tum(trajectory)
        c = poses[:, :3, 3].numpy()
        traces.append({"type": "scatter3d", "x": c[:, 0].tolist(), "y": c[:, 1].tolist(), "z": c[:, 2].tolist(),
                       "mode": "lines+markers",
                       "name": "camera path", "line": {"color": CAMERA_PATH_COLOUR, "width": 6},
                       "marker": {"size": 3, "color": CAMERA_PATH_COLOUR}})
    hidden = {"visible": False}
    # cameras look along +z with y down: view from above, beside and behind the first camera
    layout = {"height": 560, "margin": {"t": 10, "b": 10, "l": 10, "r": 10},
              "scene": {"xaxis": hidden, "yaxis": hidden, "zaxis": hidden, "aspectmode": "data",
                        "camera": {"up": {"x": 0, "y": -1, "z": 0}, "eye": {"x": 2.0, "y": -1.7, "z": -2.0},
                                   "projection": {"type": "orthographic"}}}}
    return {"data": traces, "layout": layout}
