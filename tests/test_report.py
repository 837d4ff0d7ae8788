"""The HTML report: its pieces against their definitions, and the page in a real headless Chromium."""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from depthstream.cli import main
from depthstream.evaluation.metrics import METRIC_NAMES
from depthstream.evaluation.trajectory import compute_ate, read_tum, relative_poses, snippet_errors
from depthstream.report import write_html_report
from depthstream.report.figures import align_like_snippet_ate, decimate, trajectory_data
from depthstream.report.frames import FrameCollector
from depthstream.report.page import POSE_COLUMNS
from depthstream.report.sources import baseline_rows, find_sources
from report_fixture import HISTORY, build_run

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
SCREENSHOT = Path(__file__).resolve().parents[1] / "docs" / "report_screenshot.png"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return build_run(tmp_path_factory.mktemp("report"))


@pytest.fixture(scope="module")
def report_html(run_dir):
    return write_html_report(run_dir, run_dir.parent / "report.html")


# ---- pieces ------------------------------------------------------------------------------


def test_alignment_is_the_one_the_snippet_ate_scores():
    # evaluation/trajectory.py compute_ate (SfMLearner's / AF-SfMLearner's compute_ate in
    # evaluate_pose.py): first positions coincide, one least-squares scale, sqrt(sum err^2) / N
    rng = np.random.default_rng(1)
    gt = np.cumsum(rng.normal(size=(9, 3)), axis=0)
    pred = 0.3 * gt + rng.normal(scale=0.2, size=(9, 3)) + 5.0
    aligned = align_like_snippet_ate(gt, pred)
    err = np.sqrt(((aligned - gt) ** 2).sum()) / len(gt)
    assert err == pytest.approx(compute_ate(gt, pred), rel=1e-12)
    # and no other scale does better (least squares)
    for s in (0.9, 1.1):
        assert np.sqrt(((s * aligned - gt) ** 2).sum()) / len(gt) >= err


def test_trajectory_data_reproduces_the_pose_metrics(run_dir):
    ev = run_dir / "eval_test"
    pose = json.loads((ev / "self_supervised.json").read_text())["pose"]
    (sequence, expected), = pose.items()
    stem = sequence.replace("/", "_")
    data = trajectory_data(ev / f"{stem}_gt.tum", ev / f"{stem}_pred.tum")
    # the per-snippet errors read back from the TUM files average to what evaluate_pose reported
    assert data["ate"].mean() == pytest.approx(expected["snippet_ate_mean"], rel=1e-6)
    assert data["ate"].std() == pytest.approx(expected["snippet_ate_std"], rel=1e-5)
    assert data["re"].mean() == pytest.approx(expected["snippet_re_mean"], abs=1e-7)
    _, gt = read_tum(ev / f"{stem}_gt.tum")
    _, pred = read_tum(ev / f"{stem}_pred.tum")
    ate, _ = snippet_errors(gt, relative_poses(pred))
    assert torch.allclose(torch.from_numpy(data["ate"]), ate)
    assert np.allclose(data["gt"], gt[:, :3, 3].numpy())


def test_decimate_keeps_at_most_the_limit_without_repeats():
    keep = decimate(1000, 300)
    assert len(keep) == 300 and len(np.unique(keep)) == 300 and np.all(np.diff(keep) > 0)
    assert np.array_equal(decimate(50, 300), np.arange(50))


def test_frame_collector_keeps_the_worst_frames_and_an_even_strip(tmp_path):
    collector = FrameCollector(worst=2, strip=4, height=8)
    gt = np.full((8, 12), 10.0, np.float32)
    image = np.zeros((8, 12, 3), np.uint8)
    scores = [0.1, 0.5, 0.2, 0.9, 0.3, 0.05, 0.4, 0.6, 0.7]
    for i, s in enumerate(scores):
        collector("seq", i, image, gt * (1 + s), gt, {"abs_rel": s})
    manifest = json.loads(collector.write(tmp_path).read_text())
    assert [w["frame"] for w in manifest["worst"]] == [3, 8]  # 0.9, 0.7: highest first
    # 9 frames into a strip of at most 4: stride doubles 1 -> 2 -> 4, frames 0, 4, 8
    assert [s["frame"] for s in manifest["strip"]] == [0, 4, 8]
    for w in manifest["worst"]:
        assert set(w["files"]) == {"input", "prediction", "ground truth", "error"}
        assert all((tmp_path / "report_frames" / f).is_file() for f in w["files"].values())


def test_sources_find_every_section(run_dir):
    sources = find_sources(run_dir)
    assert sources.history == HISTORY
    (ev,) = sources.evaluations
    assert ev.path == run_dir / "eval_test"
    assert len(ev.per_frame) == ev.metrics["all"]["count"]
    assert ev.frames["worst"] and ev.frames["strip"] and ev.trajectories
    (rec,) = sources.reconstructions
    assert rec.points and rec.mesh and rec.trajectory
    assert list(baseline_rows(ev.metrics)) == ["constant_median"]
    assert baseline_rows({"baselines": {"flat": {"abs_rel": 0.5}}}) == {"flat": {"all": {"abs_rel": 0.5}, "sequences": {}}}


def test_per_frame_records_average_to_the_table(run_dir):
    ev = run_dir / "eval_test"
    records = json.loads((ev / "per_frame.json").read_text())
    metrics = json.loads((ev / "metrics.json").read_text())
    for k in METRIC_NAMES:  # the protocol averages per-image metrics over images
        assert np.mean([r[k] for r in records]) == pytest.approx(metrics["all"][k], rel=1e-12)
    assert metrics["protocol"]["median_scaling"] is True


def test_report_is_self_contained(report_html):
    from plotly.offline import get_plotlyjs

    text = report_html.read_text()
    assert re.search(r"<script[^>]*\bsrc\s*=", text) is None  # every script is inline
    bundle = get_plotlyjs()
    assert text.count(bundle) == 1  # Plotly's offline bundle, once
    page = text.replace(bundle, "")
    assert re.search(r"""(src|href)\s*=\s*["']?https?:""", page) is None  # the page itself links nothing
    assert text.count("data:image/jpeg;base64,") >= 8


def test_cli_report_and_bad_input(run_dir, tmp_path, capsys):
    out = tmp_path / "r.html"
    assert main(["report", str(run_dir / "eval_test"), "--out", str(out)]) == 0
    assert out.is_file() and "report written to" in capsys.readouterr().out
    assert main(["report", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nowhere" in err and len(err.splitlines()) == 1
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "holds no training run" in capsys.readouterr().err


# ---- the page in a real browser ---------------------------------------------------------


def _driver():
    """Headless Debian Chromium through Selenium and the system chromedriver, or skip."""
    if not (os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)):
        pytest.skip("no browser: /usr/bin/chromium and /usr/bin/chromedriver are not installed")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--enable-unsafe-swiftshader", "--window-size=1300,1000", "--hide-scrollbars"):
        options.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="ds-chromium-")
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options), profile


def _pixels(element) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    return np.asarray(Image.open(BytesIO(element.screenshot_as_png)).convert("RGB")).astype(np.int16)


def _near(pixels: np.ndarray, hex_colour: str, tol: int = 40) -> int:
    rgb = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)], np.int16)
    return int((np.abs(pixels - rgb).max(axis=-1) <= tol).sum())


def _expected_cells(run_dir: Path) -> dict[str, float]:
    """``data-key -> value`` as metrics.json and self_supervised.json hold them."""
    ev = run_dir / "eval_test"
    metrics = json.loads((ev / "metrics.json").read_text())
    keys = (*METRIC_NAMES, "count")
    cells = {f"eval0.all.{k}": metrics["all"][k] for k in keys}
    for seq, m in metrics["sequences"].items():
        cells.update({f"eval0.seq:{seq}.{k}": m[k] for k in keys})
    for name, b in metrics["baselines"].items():
        cells.update({f"eval0.baseline:{name}.{k}": b["all"][k] for k in keys if k in b["all"]})
    for seq, p in json.loads((ev / "self_supervised.json").read_text())["pose"].items():
        cells.update({f"eval0.pose.{seq}.{k}": p[k] for k in POSE_COLUMNS})
    return cells


def test_report_renders_in_chromium(run_dir, report_html):
    driver, profile = _driver()
    try:
        driver.get(report_html.as_uri())
        deadline = time.time() + 60
        while time.time() < deadline and driver.execute_script(
            "return document.querySelectorAll('.ds-plot .main-svg, .ds-3d canvas').length") < 5:
            time.sleep(0.25)
        time.sleep(1.5)  # WebGL draws after the layout
        severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not severe, severe
        fetched = driver.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name).filter(n => !/^(data|file|blob):/.test(n))")
        assert fetched == [], f"the page fetched {fetched}"

        # every 2D plot drew its data: traces in the DOM and the first trace's colour on screen
        plots = driver.find_elements("css selector", ".ds-plot")
        assert len(plots) == 3  # learning curves, trajectory, abs_rel per frame
        for plot in plots:
            driver.execute_script("arguments[0].scrollIntoView()", plot)
            assert plot.find_elements("css selector", ".scatterlayer .trace")
            assert _near(_pixels(plot), "#636efa") > 40, plot.get_attribute("data-plot")
        # the 3D view: axes are hidden, so every non-white pixel of its canvas is data
        (view,) = driver.find_elements("css selector", ".ds-3d")
        driver.execute_script("arguments[0].scrollIntoView()", view)
        canvas = _pixels(view.find_element("css selector", "canvas"))
        drawn = (np.abs(canvas - 255).max(axis=-1) > 24).mean()
        assert drawn > 0.02, f"only {drawn:.1%} of the 3D canvas is drawn"
        assert len(np.unique(canvas.reshape(-1, 3), axis=0)) > 50  # shaded, not one flat colour

        # the numbers in the page are metrics.json's
        cells = {
            td.get_attribute("data-key"): (td.get_attribute("data-value"), td.text)
            for td in driver.find_elements("css selector", "td[data-key]")
        }
        expected = _expected_cells(run_dir)
        assert set(cells) == set(expected)
        for key, value in expected.items():
            exact, shown = cells[key]
            assert float(exact) == value, key
            digits = 0 if key.endswith(".count") else (4 if ".pose." in key else 3)
            assert shown == f"{value:.{digits}f}", key

        # the frame scrubber moves
        scrubber = driver.find_element("css selector", ".ds-scrubber")
        first = scrubber.find_element("css selector", ".label").text
        driver.execute_script(
            "var r=arguments[0].querySelector('input'); r.value=r.max; r.dispatchEvent(new Event('input'));", scrubber)
        assert scrubber.find_element("css selector", ".label").text != first
        assert scrubber.find_element("css selector", "img").get_attribute("naturalWidth") != "0"

        _save_screenshot(driver, run_dir.parent / "report_screenshot.png")
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _save_screenshot(driver, path: Path) -> None:
    """The whole page, 900 px wide, 128-colour PNG; copied to docs/ with DEPTHSTREAM_UPDATE_SCREENSHOT=1."""
    import base64
    from io import BytesIO

    from PIL import Image

    width, height = driver.execute_script(
        "return [document.documentElement.scrollWidth, document.documentElement.scrollHeight]")
    driver.execute_script("window.scrollTo(0, 0)")
    shot = driver.execute_cdp_cmd("Page.captureScreenshot", {
        "format": "png", "captureBeyondViewport": True,
        "clip": {"x": 0, "y": 0, "width": width, "height": height, "scale": 1}})
    image = Image.open(BytesIO(base64.b64decode(shot["data"]))).convert("RGB")
    image = image.resize((900, round(image.height * 900 / image.width)), Image.LANCZOS)
    image.quantize(128).save(path, optimize=True)
    assert path.stat().st_size > 10_000
    if os.environ.get("DEPTHSTREAM_UPDATE_SCREENSHOT") == "1":
        shutil.copyfile(path, SCREENSHOT)


def test_cli_evaluate_and_reconstruct_write_their_reports(run_dir, tmp_path, capsys):
    from depthstream.core.checkpoint import save_checkpoint
    from test_streaming import _model

    save_checkpoint(_model(bottleneck="identity").checkpoint_payload() | {"input_size": [64, 96]}, tmp_path / "m.pt")
    data = run_dir.parent / "scared"
    ev = tmp_path / "ev"
    assert main(["evaluate", str(tmp_path / "m.pt"), "--data", str(data), "--format", "scared", "--out", str(ev),
                 "--device", "cpu", "--report", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert f"report written to {ev / 'report.html'}" in captured.out
    assert "img/s" not in captured.err  # --quiet: no progress bar
    metrics = json.loads((ev / "metrics.json").read_text())
    assert metrics["protocol"]["name"] == "SCARED (AF-SfMLearner)" and metrics["protocol"]["median_scaling"] is True
    assert metrics["protocol"]["max_depth"] == 150.0 and metrics["protocol"]["crop"] == "none"
    assert len(json.loads((ev / "per_frame.json").read_text())) == metrics["all"]["count"]
    manifest = json.loads((ev / "report_frames" / "manifest.json").read_text())
    assert len(manifest["worst"]) == min(4, metrics["all"]["count"])
    assert [w["abs_rel"] for w in manifest["worst"]] == sorted((w["abs_rel"] for w in manifest["worst"]), reverse=True)
    assert "per-image median scaling" in (ev / "report.html").read_text()

    recon = tmp_path / "recon"
    assert main(["reconstruct", "--data", str(data), "--format", "scared", "--gt-depth", "--gt-pose", "--out", str(recon),
                 "--max-frames", "3", "--quiet"]) == 0
    assert f"HTML report: depthstream report {recon}" in capsys.readouterr().out


def test_scene_figure_holds_the_decimated_cloud_the_mesh_and_the_camera_path(run_dir):
    import base64

    import trimesh

    from depthstream.report.figures import MAX_POINTS_3D, scene_figure

    rec = run_dir / "recon"
    fig = scene_figure(rec / "points.ply", rec / "mesh.ply", rec / "trajectory.txt")
    mesh, cloud, path = fig["data"]
    decode = lambda t: np.frombuffer(base64.b64decode(t["bdata"]), {"f4": np.float32, "i4": np.int32}[t["dtype"]])  # noqa: E731
    m = trimesh.load(rec / "mesh.ply", process=False)
    assert np.array_equal(decode(mesh["x"]), m.vertices[:, 0].astype(np.float32))
    assert np.array_equal(decode(mesh["k"]), m.faces[:, 2])
    points = trimesh.load(rec / "points.ply").vertices
    shown = np.stack([decode(cloud[a]) for a in "xyz"], axis=1)
    assert len(shown) == min(len(points), MAX_POINTS_3D) and len(cloud["marker"]["color"]) == len(shown)
    assert np.isin(shown[:, 0], points[:, 0].astype(np.float32)).all()  # a subset, not resampled
    _, poses = read_tum(rec / "trajectory.txt")
    assert np.allclose(path["x"], poses[:, 0, 3].numpy()) and np.allclose(path["z"], poses[:, 2, 3].numpy())
