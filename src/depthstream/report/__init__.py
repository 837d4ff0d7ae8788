"""depthstream.report: one self-contained HTML page per run, evaluation or reconstruction.

``write_html_report(folder, out)`` collects what depthstream wrote under ``folder``
(:mod:`~depthstream.report.sources`), draws it with Plotly (:mod:`~depthstream.report.figures`)
and writes one offline HTML file (:mod:`~depthstream.report.page`). It sits beside
evaluation / inference / reconstruction in the layering: it may import them, and only the
CLI imports it.
"""

from __future__ import annotations

from pathlib import Path

from depthstream.report.frames import FrameCollector
from depthstream.report.sources import BASELINES_KEY, PROTOCOL_KEY, find_sources


def write_html_report(folder: str | Path, out: str | Path | None = None, title: str | None = None) -> Path:
    """Write the report of ``folder`` (a run, evaluation or reconstruction folder) to ``out``.

    ``out`` defaults to ``<folder>/report.html``. Returns the path written.

    Raises:
        FileNotFoundError / ValueError: one sentence naming the folder or file at fault.
    """
    try:
        import plotly  # noqa: F401
    except ImportError as exc:  # pragma: no cover - plotly is a runtime dependency
        raise ValueError("the HTML report needs plotly: pip install plotly.") from exc
    from depthstream.report.page import build_html

    sources = find_sources(folder)
    path = Path(out) if out is not None else Path(folder) / "report.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(build_html(sources, title), encoding="utf-8")
    return path


__all__ = ["BASELINES_KEY", "PROTOCOL_KEY", "FrameCollector", "find_sources", "write_html_report"]
