"""The frame images an HTML report shows, collected while an evaluation runs.

:class:`FrameCollector` is an ``on_frame`` callback of
:func:`depthstream.evaluation.runner.evaluate_offline` / ``evaluate_online``. It keeps the
``worst`` images by abs_rel (input, prediction, ground truth and error map side by side)
and an evenly thinned strip of input-beside-prediction frames (the report's frame
scrubber), and writes them into ``<eval dir>/report_frames/`` with a ``manifest.json``.
"""

from __future__ import annotations

import heapq
import json
from pathlib import Path

import numpy as np
from PIL import Image

from depthstream.viz import colorize_depth, disparity_range, error_map, side_by_side

FRAMES_DIR = "report_frames"
MANIFEST = "manifest.json"


def _thumbnail(image: np.ndarray, height: int) -> np.ndarray:
    """``(H, W, 3)`` uint8 resized to ``height`` rows, aspect kept (never enlarged)."""
    h, w = image.shape[:2]
    if h <= height:
        return image
    return np.asarray(Image.fromarray(image).resize((max(1, round(w * height / h)), height), Image.BILINEAR))


def frame_panels(image: np.ndarray, pred: np.ndarray, gt: np.ndarray, metrics: dict) -> dict[str, np.ndarray]:
    """Input, prediction, GT and error map of one scored image, all ``(H, W, 3)`` uint8.

    Prediction and GT share one colour scale (the GT's inverse-depth range); with median
    scaling the prediction is multiplied by the image's ``scale_ratio`` first, as the
    metric scores it, and the error map is ``|s·pred - gt| / gt`` on the valid GT pixels.
    """
    pred = np.asarray(pred, dtype=np.float32) * float(metrics.get("scale_ratio", 1.0))
    gt = np.asarray(gt, dtype=np.float32)
    lo, hi = disparity_range(gt)
    vmin, vmax = 1.0 / hi, 1.0 / lo
    return {
        "input": np.asarray(image)[..., :3].astype(np.uint8),
        "prediction": colorize_depth(pred, vmin=vmin, vmax=vmax),
        "ground truth": colorize_depth(gt, vmin=vmin, vmax=vmax),
        "error": error_map(pred, np.where(np.isfinite(gt) & (gt > 0), gt, 0.0)),
    }


class FrameCollector:
    """Keeps the worst frames and a thinned frame strip of an evaluation (an ``on_frame`` callback).

    Args:
        worst: how many of the highest-abs_rel images to keep (four panels each).
        strip: at most this many frames in the scrubber strip; when more arrive the strip
            keeps every second one and doubles its stride, so it stays evenly spread.
        height: rows of each stored panel (memory and file size stay small).
    """

    def __init__(self, worst: int = 4, strip: int = 48, height: int = 160):
        self.worst = int(worst)
        self.strip_size = int(strip)
        self.height = int(height)
        self._heap: list[tuple[float, int, dict]] = []
        self._strip: list[dict] = []
        self._stride = 1
        self._seen = 0

    def __call__(self, sequence: str, frame: int, image, pred, gt, metrics: dict) -> None:
        """Record one scored image (the signature of the runner's ``on_frame``)."""
        score = float(metrics["abs_rel"])
        record = {"sequence": sequence, "frame": int(frame), "abs_rel": score}
        if len(self._heap) < self.worst or score > self._heap[0][0]:
            panels = {k: _thumbnail(v, self.height) for k, v in frame_panels(image, pred, gt, metrics).items()}
            item = (score, self._seen, {**record, "panels": panels})
            if len(self._heap) < self.worst:
                heapq.heappush(self._heap, item)
            else:
                heapq.heapreplace(self._heap, item)
        if self._seen % self._stride == 0:
            rgb = np.asarray(image)[..., :3].astype(np.uint8)
            colour = colorize_depth(np.asarray(pred, dtype=np.float32))
            self._strip.append({**record, "panel": _thumbnail(side_by_side([rgb, colour]), self.height)})
            if len(self._strip) > self.strip_size:
                self._strip = self._strip[::2]
                self._stride *= 2
        self._seen += 1

    def write(self, eval_dir: str | Path) -> Path:
        """Write the kept images (JPEG) and ``manifest.json`` into ``eval_dir/report_frames``.

        Returns:
            the manifest's path. Its ``worst`` list (highest abs_rel first) names one file
            per panel; its ``strip`` list one input-beside-prediction file per frame.
        """
        out = Path(eval_dir) / FRAMES_DIR
        out.mkdir(parents=True, exist_ok=True)
        manifest: dict[str, list] = {"worst": [], "strip": []}
        for rank, (_, _, item) in enumerate(sorted(self._heap, key=lambda t: (-t[0], t[1]))):
            files = {}
            for name, panel in item["panels"].items():
                file = f"worst{rank}_{name.replace(' ', '_')}.jpg"
                Image.fromarray(panel).save(out / file, quality=88)
                files[name] = file
            manifest["worst"].append({k: v for k, v in item.items() if k != "panels"} | {"files": files})
        for i, item in enumerate(self._strip):
            file = f"strip{i:03d}.jpg"
            Image.fromarray(item["panel"]).save(out / file, quality=85)
            manifest["strip"].append({k: v for k, v in item.items() if k != "panel"} | {"file": file})
        path = out / MANIFEST
        path.write_text(json.dumps(manifest, indent=1))
        return path
