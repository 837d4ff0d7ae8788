"""Learning curves of training runs: the per-epoch records of ``metrics.json`` as series and PNGs.

A run directory's ``metrics.json`` (written by the trainer) is a list with one record per
epoch: ``epoch``, ``train_<loss>`` (the epoch's mean of each named loss), ``lr``,
``seconds`` and, where the run validates, ``val_<name>`` (the validation loss and metrics).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

LOSS_KEYS = ("train_loss", "val_loss")
"""The two loss curves drawn in the loss panel (training and validation objective)."""

DEFAULT_METRIC = "val_abs_rel"
"""The validation metric drawn by default (the one ``best.pt`` is chosen by)."""


def load_history(run_dir: str | Path) -> list[dict]:
    """The per-epoch records of a run (``RUN_DIR/metrics.json``, or that file given directly).

    Raises:
        FileNotFoundError: there is no ``metrics.json``.
        ValueError: it is not a list of per-epoch records with an ``epoch`` field.
    """
    path = Path(run_dir)
    if path.is_dir():
        path = path / "metrics.json"
    if not path.is_file():
        raise FileNotFoundError(f"'{path}' does not exist: a training run directory holds metrics.json.")
    try:
        history = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"'{path}' is not valid JSON ({err.msg}, line {err.lineno}).") from None
    if not isinstance(history, list) or not all(isinstance(r, dict) and "epoch" in r for r in history):
        raise ValueError(
            f"'{path}' is not a training run's metrics.json (a list of per-epoch records with 'epoch'); "
            "an evaluation's metrics.json has no learning curve."
        )
    return history


def curve(history: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """``(epochs, values)`` of one field over a run's records; epochs lacking a finite value are left out.

    Returns:
        two ``(E,)`` float64 arrays.
    """
    pairs = [
        (float(r["epoch"]), float(r[key]))
        for r in history
        if isinstance(r.get(key), (int, float)) and math.isfinite(float(r[key]))
    ]
    if not pairs:
        return np.zeros(0), np.zeros(0)
    epochs, values = zip(*pairs)
    return np.asarray(epochs), np.asarray(values)


def curve_keys(history: list[dict], metric: str = DEFAULT_METRIC) -> list[str]:
    """The fields that have a learning curve in this run: the losses of :data:`LOSS_KEYS` and ``metric``."""
    return [k for k in (*LOSS_KEYS, metric) if curve(history, k)[0].size]


def plot_learning_curves(
    runs: dict[str, list[dict]], out_path: str | Path, metric: str = DEFAULT_METRIC, title: str | None = None
) -> Path:
    """Draw train / validation loss and the validation ``metric`` per epoch as one PNG.

    Two panels: the losses (solid = train, dashed = validation) and ``metric``; several runs
    are overlaid, one colour per run, labelled by the keys of ``runs``.

    Args:
        runs: ``{label: history}``, each a :func:`load_history` result.
        out_path: the PNG to write (parent folders are created).
        metric: the validation field of the second panel.
        title: figure title (default: the run label for one run).

    Returns:
        ``out_path``.

    Raises:
        ValueError: no run has any curve to draw.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not any(curve_keys(h, metric) for h in runs.values()):
        raise ValueError(f"none of the runs has {', '.join((*LOSS_KEYS, metric))} to draw.")
    fig, (ax_loss, ax_metric) = plt.subplots(1, 2, figsize=(10, 3.8), dpi=100)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, history) in enumerate(runs.items()):
        colour = colours[i % len(colours)]
        for key, style in zip(LOSS_KEYS, ("-", "--")):
            x, y = curve(history, key)
            if x.size:
                ax_loss.plot(x, y, style, color=colour, marker="o", ms=3, label=f"{label} {key}")
        x, y = curve(history, metric)
        if x.size:
            ax_metric.plot(x, y, "-", color=colour, marker="o", ms=3, label=label)
    ax_loss.set(xlabel="epoch", ylabel="loss", title="loss (solid: train, dashed: validation)")
    ax_metric.set(xlabel="epoch", ylabel=metric, title=f"validation {metric.removeprefix('val_')}")
    for ax in (ax_loss, ax_metric):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(title if title is not None else (next(iter(runs)) if len(runs) == 1 else "learning curves"))
    fig.tight_layout()
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
