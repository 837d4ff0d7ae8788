"""``depthstream plot``: learning curves of runs' metrics.json as PNGs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from depthstream.cli import main
from depthstream.viz.curves import curve, curve_keys, load_history, plot_learning_curves
from report_fixture import HISTORY


def _run(tmp_path, name, history):
    run = tmp_path / name
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps(history))
    return run


def test_curve_reads_the_trainer_records_and_skips_missing_values():
    history = [*HISTORY, {"epoch": 4, "train_loss": 0.15}]  # an epoch without validation
    epochs, values = curve(history, "val_abs_rel")
    assert epochs.tolist() == [1, 2, 3] and values.tolist() == [0.42, 0.30, 0.26]
    assert curve(history, "train_loss")[1].tolist() == [0.31, 0.22, 0.18, 0.15]
    assert curve_keys(history) == ["train_loss", "val_loss", "val_abs_rel"]
    assert curve_keys([{"epoch": 1, "train_loss": float("nan")}]) == []


def test_plot_draws_each_run_in_its_own_colour(tmp_path):
    a = _run(tmp_path, "a", HISTORY)
    b = _run(tmp_path, "b", [{**r, "train_loss": r["train_loss"] * 2, "val_abs_rel": r["val_abs_rel"] / 2} for r in HISTORY])
    one = plot_learning_curves({"a": load_history(a)}, tmp_path / "one.png")
    two = plot_learning_curves({"a": load_history(a), "b": load_history(b)}, tmp_path / "two.png")
    img1 = np.asarray(Image.open(one).convert("RGB")).astype(int)
    img2 = np.asarray(Image.open(two).convert("RGB")).astype(int)
    assert img1.shape == img2.shape == (380, 1000, 3)

    def count(img, rgb):  # matplotlib's first two cycle colours, C0 and C1
        return int((np.abs(img - np.array(rgb)).max(axis=-1) < 30).sum())

    c0, c1 = (31, 119, 180), (255, 127, 14)
    assert count(img1, c0) > 200 and count(img1, c1) < 20  # one run: one colour
    assert count(img2, c0) > 200 and count(img2, c1) > 200  # two runs overlaid


def test_cli_plot_writes_beside_the_run_and_rejects_an_evaluation(tmp_path, capsys):
    run = _run(tmp_path, "run", HISTORY)
    assert main(["plot", str(run)]) == 0
    assert (run / "learning_curves.png").is_file()
    assert str(run / "learning_curves.png") in capsys.readouterr().out
    ev = tmp_path / "eval"
    ev.mkdir()
    (ev / "metrics.json").write_text(json.dumps({"all": {"abs_rel": 0.1}}))
    assert main(["plot", str(ev)]) == 2
    err = capsys.readouterr().err.strip()
    assert "metrics.json" in err and "no learning curve" in err and len(err.splitlines()) == 1
    assert main(["plot", str(tmp_path / "missing")]) == 2


def test_plot_with_nothing_to_draw_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="none of the runs"):
        plot_learning_curves({"x": [{"epoch": 1, "lr": 1e-4}]}, tmp_path / "x.png")
