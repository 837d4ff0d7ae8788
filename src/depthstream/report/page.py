"""One self-contained HTML page from a :class:`~depthstream.report.sources.ReportSources`.

Plotly's offline bundle is embedded once (``plotly.offline.get_plotlyjs``), images are
``data:`` URIs, and the frame scrubber is a few lines of inline script: the page fetches
nothing and works from a USB stick. Every plot sits in a ``div.ds-plot`` (3D views in a
``div.ds-3d``), every metric cell carries ``data-key`` (``<table>.<row>.<metric>``) and
``data-value`` (the exact float of ``metrics.json``) so tests can read the page back.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from depthstream.evaluation.metrics import METRIC_NAMES
from depthstream.report import figures
from depthstream.report.frames import FRAMES_DIR
from depthstream.report.sources import Evaluation, ReportSources, baseline_rows, protocol_text

STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:24px;color:#222;max-width:1280px}
h1{font-size:22px}h2{font-size:18px;margin-top:32px;border-bottom:1px solid #ddd}h3{font-size:15px}
table.metrics{border-collapse:collapse;font-size:13px;margin:8px 0}
table.metrics td,table.metrics th{border:1px solid #ccc;padding:3px 8px;text-align:right}
table.metrics td:first-child,table.metrics th:first-child{text-align:left}
tr.baseline td{color:#666;font-style:italic}tr.overall td{font-weight:600}
.note{color:#555;font-size:13px}.frames{display:flex;flex-wrap:wrap;gap:6px}
figure{margin:4px}figure img{display:block;max-height:160px}figcaption{font-size:12px;color:#444}
.worst{margin-bottom:12px}.scrub img{max-width:100%}
"""

SCRUBBER_JS = """
document.querySelectorAll('.ds-scrubber').forEach(function (box) {
  var frames = JSON.parse(box.querySelector('script[type="application/json"]').textContent);
  var img = box.querySelector('img'), label = box.querySelector('.label'), range = box.querySelector('input');
  function show(i) { img.src = frames[i].src; label.textContent = frames[i].caption; }
  range.addEventListener('input', function () { show(+range.value); });
  show(0);
});
"""

# the pose numbers shown, in evaluate_pose's PoseReport.as_dict() names
POSE_COLUMNS = ("snippet_ate_mean", "snippet_ate_std", "snippet_re_mean", "snippet_re_std", "trajectory_ate")


class _Page:
    """Accumulates sections and gives every plot a unique id."""

    def __init__(self) -> None:
        self.parts: list[str] = []
        self.count = 0

    def add(self, text: str) -> None:
        """Append an HTML fragment."""
        self.parts.append(text)

    def plot(self, fig, three_d: bool = False) -> None:
        """Append a Plotly figure or figure dict (without its bundle) in a ``div.ds-plot`` / ``div.ds-3d``."""
        self.count += 1
        div_id = f"plot{self.count}"
        import plotly.io as pio

        inner = pio.to_html(fig, validate=False, full_html=False, include_plotlyjs=False, div_id=div_id,
                            config={"displaylogo": False, "responsive": True})
        self.add(f'<div class="{"ds-3d" if three_d else "ds-plot"}" data-plot="{div_id}">{inner}</div>')


def _data_uri(path: Path) -> str:
    """``data:image/...;base64,...`` of a JPEG or PNG file."""
    mime = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _esc(text) -> str:
    return html.escape(str(text))


def _metric_row(table: str, row: str, label: str, values: dict, css: str = "") -> str:
    cells = []
    for k in (*METRIC_NAMES, "count"):
        v = values.get(k)
        if isinstance(v, (int, float)):
            shown = f"{int(v)}" if k == "count" else f"{v:.3f}"
            cells.append(f'<td data-key="{_esc(table)}.{_esc(row)}.{k}" data-value="{float(v)!r}">{shown}</td>')
        else:
            cells.append("<td>–</td>")
    return f'<tr class="{css}"><td>{_esc(label)}</td>{"".join(cells)}</tr>'


def metrics_table(ev: Evaluation, table: str) -> str:
    """The model's rows (overall first, then per sequence), then each trivial baseline's rows."""
    head = "<tr><th>rows</th>" + "".join(f"<th>{k}</th>" for k in (*METRIC_NAMES, "images")) + "</tr>"
    rows = [_metric_row(table, "all", "model: all", ev.metrics["all"], "overall")]
    for seq, m in (ev.metrics.get("sequences") or {}).items():
        rows.append(_metric_row(table, f"seq:{seq}", f"model: {seq}", m))
    for name, base in baseline_rows(ev.metrics).items():
        rows.append(_metric_row(table, f"baseline:{name}", f"baseline {name}: all", base["all"], "baseline overall"))
        for seq, m in base["sequences"].items():
            rows.append(_metric_row(table, f"baseline:{name}:seq:{seq}", f"baseline {name}: {seq}", m, "baseline"))
    return f'<table class="metrics" data-table="{_esc(table)}">{head}{"".join(rows)}</table>'


def _self_supervised_section(page: _Page, ev: Evaluation, table: str) -> None:
    extra = ev.self_supervised or {}
    if extra.get("ncc"):
        cells = "".join(
            f'<tr><td>{_esc(seq)}</td><td data-key="{table}.ncc.{_esc(seq)}" data-value="{float(v)!r}">{v:.4f}</td></tr>'
            for seq, v in extra["ncc"].items()
        )
        page.add(f'<h3>NCC</h3><table class="metrics"><tr><th>sequence</th><th>NCC</th></tr>{cells}</table>')
    if extra.get("pose"):
        rows = []
        for seq, p in extra["pose"].items():
            tds = "".join(
                f'<td data-key="{table}.pose.{_esc(seq)}.{k}" data-value="{float(p[k])!r}">{p[k]:.4f}</td>'
                for k in POSE_COLUMNS if k in p
            )
            rows.append(f"<tr><td>{_esc(seq)}</td>{tds}</tr>")
        page.add('<h3>Pose (5-frame snippets, AF-SfMLearner protocol)</h3><table class="metrics"><tr><th>sequence</th>'
                 f'<th>snippet ATE mean</th><th>snippet ATE std</th><th>snippet RE mean (rad)</th><th>snippet RE std (rad)</th><th>trajectory ATE</th></tr>{"".join(rows)}</table>')
    for seq, (gt, pred) in ev.trajectories.items():
        page.add(f"<h3>Trajectory {_esc(seq)}</h3><p class='note'>prediction aligned to the ground truth as the "
                 "snippet ATE aligns each snippet: first positions coincide, one least-squares scale.</p>")
        page.plot(figures.trajectory_figure(figures.trajectory_data(gt, pred)))


def _frames_section(page: _Page, ev: Evaluation) -> None:
    frames_dir = ev.path / FRAMES_DIR
    if ev.frames and ev.frames.get("worst"):
        page.add("<h3>Worst frames (highest abs_rel): input, prediction, ground truth, error</h3>")
        for item in ev.frames["worst"]:
            figs = "".join(
                f'<figure><img alt="{_esc(name)}" src="{_data_uri(frames_dir / file)}"><figcaption>{_esc(name)}</figcaption></figure>'
                for name, file in item["files"].items()
            )
            page.add(f'<div class="worst"><div class="note">{_esc(item["sequence"])} frame {item["frame"]}: '
                     f'abs_rel {item["abs_rel"]:.3f}</div><div class="frames">{figs}</div></div>')
    if ev.frames and ev.frames.get("strip"):
        strip = [
            {"src": _data_uri(frames_dir / it["file"]),
             "caption": f'{it["sequence"]} frame {it["frame"]} — abs_rel {it["abs_rel"]:.3f}'}
            for it in ev.frames["strip"]
        ]
        data = json.dumps(strip).replace("</", "<\\/")
        page.add(
            '<h3>Frame scrubber: input beside predicted depth</h3><div class="ds-scrubber scrub">'
            f'<input type="range" min="0" max="{len(strip) - 1}" value="0" step="1" style="width:100%">'
            f'<div class="label note"></div><img alt="frame"><script type="application/json">{data}</script></div>'
        )


def evaluation_section(page: _Page, ev: Evaluation, index: int, root: Path) -> None:
    """Metrics table, NCC / pose tables, per-frame plot, worst frames, scrubber, trajectories."""
    table = f"eval{index}"
    rel = ev.path.relative_to(root) if ev.path != root else Path(".")
    page.add(f"<h2>Evaluation: {_esc(rel)}</h2><p class='note'>Protocol: {_esc(protocol_text(ev.metrics))}.</p>")
    page.add(metrics_table(ev, table))
    ratio = ev.metrics.get("scale_ratio")
    if ratio:
        page.add(f"<p class='note'>Scaling ratios | med: {ratio['median']:0.3f} | std: {ratio['std']:0.3f}</p>")
    if ev.metrics.get("skipped_images"):
        page.add(f"<p class='note'>{ev.metrics['skipped_images']} image(s) had no valid ground truth and were skipped.</p>")
    if not ev.metrics.get("baselines"):
        page.add("<p class='note'>No trivial-baseline rows: this evaluation's metrics.json has no 'baselines'.</p>")
    _self_supervised_section(page, ev, table)
    if ev.per_frame:
        page.add("<h3>abs_rel per frame</h3>")
        page.plot(figures.per_frame_figure(ev.per_frame))
    _frames_section(page, ev)


def build_html(sources: ReportSources, title: str | None = None) -> str:
    """The whole report page as one string (see the module docstring)."""
    from plotly.offline import get_plotlyjs

    page = _Page()
    root = sources.root
    page.add(f"<h1>{_esc(title or f'depthstream report: {root.name}')}</h1>")
    if sources.history is not None:
        page.add(f"<h2>Training run: {_esc(sources.run_path.relative_to(root) if sources.run_path != root else '.')}</h2>")
        page.add(f"<p class='note'>{len(sources.history)} epoch(s); loss per epoch (mean over its steps) and "
                 "the validation metric.</p>")
        page.plot(figures.learning_curve_figure(sources.history))
    for i, ev in enumerate(sources.evaluations):
        evaluation_section(page, ev, i, root)
    for rec in sources.reconstructions:
        rel = rec.path.relative_to(root) if rec.path != root else Path(".")
        page.add(f"<h2>Reconstruction: {_esc(rel)}</h2><p class='note'>Drag to orbit, scroll to zoom; "
                 f"camera path in red. Points decimated to at most {figures.MAX_POINTS_3D}.</p>")
        page.plot(figures.scene_figure(rec.points, rec.mesh, rec.trajectory), three_d=True)
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'>"
        f"<title>{_esc(title or root.name)}</title><style>{STYLE}</style>"
        f"<script type='text/javascript'>{get_plotlyjs()}</script></head><body>"
        + "\n".join(page.parts)
        + f"<script>{SCRUBBER_JS}</script></body></html>"
    )
