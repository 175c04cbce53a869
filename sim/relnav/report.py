"""``relnav report DIR``: one HTML page with every figure and table of a run or campaign.

The page is built from what the run or campaign wrote: ``summary.json`` (tables) and the
PNG figures in the directory. Images are referenced by relative path, so the directory can
be moved or served as it is.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

#: Figures in the order a reader wants them; any other PNG follows in name order.
FIGURE_ORDER = (
    "tracking_position",
    "tracking_velocity",
    "tracking_quaternion",
    "tracking_rate",
    "errors_position",
    "errors_velocity",
    "errors_attitude",
    "errors_rate",
    "mekf_minus_ukf",
    "nis",
    "mc_rms_per_state",
    "mc_nees",
    "mc_nis",
    "mc_pcrb",
)


class ReportError(ValueError):
    """The directory holds nothing a report can be made of."""


def _table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    cols = list(rows[0].keys())
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in cols)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(c)))}</td>" for c in cols) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, bool) or v is None:
        return str(v)
    return str(v)


def build_report(directory: Path) -> Path:
    """Write ``DIR/report.html`` and return its path."""
    d = Path(directory)
    if not d.is_dir():
        raise ReportError(f"{d}: not a directory")
    summary_path = d / "summary.json"
    summary: dict[str, Any] = {}
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise ReportError(f"{summary_path}: not valid JSON ({e})") from None
        except (OSError, UnicodeDecodeError) as e:
            raise ReportError(f"{summary_path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
        if not isinstance(summary, dict):
            raise ReportError(f"{summary_path}: expected a JSON object (what relnav writes), got a {type(summary).__name__}")
        tables = summary.get("tables", {})
        if not isinstance(tables, dict) or not all(
            isinstance(rows, list) and all(isinstance(r, dict) for r in rows) for rows in tables.values()
        ):
            raise ReportError(f"{summary_path}: \"tables\" must map names to lists of rows (objects)")
    pngs = sorted(d.glob("*.png"))
    if not pngs and not summary:
        raise ReportError(f"{d}: no summary.json and no figures: run `relnav run` or `relnav montecarlo` first")
    order = {name: i for i, name in enumerate(FIGURE_ORDER)}
    pngs.sort(key=lambda p: (order.get(p.stem, len(order)), p.stem))

    title = html.escape(str(summary.get("title", d.name)))
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>relnav: {title}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:2px 6px;"
        "text-align:right;font-size:0.9em}img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}"
        "pre{background:#f4f4f4;padding:0.5em;overflow-x:auto}</style></head><body>",
        f"<h1>relnav: {title}</h1>",
    ]
    for key in ("description", "command", "machine"):
        if key in summary:
            parts.append(f"<p><b>{key}</b>: {html.escape(str(summary[key]))}</p>")
    for name, rows in summary.get("tables", {}).items():
        parts.append(f"<h2>{html.escape(name)}</h2>")
        parts.append(_table(rows))
    for key, value in summary.items():
        if key in ("title", "description", "command", "machine", "tables"):
            continue
        parts.append(f"<h3>{html.escape(key)}</h3><pre>{html.escape(json.dumps(value, indent=1))}</pre>")
    if pngs:
        parts.append("<h2>Figures</h2>")
    for p in pngs:
        parts.append(f"<h3>{html.escape(p.stem)}</h3><img src='{html.escape(p.name)}' alt='{html.escape(p.stem)}'>")
    parts.append("</body></html>")
    out = d / "report.html"
    tmp = d / ".report.html.tmp"
    tmp.write_text("\n".join(parts), encoding="utf-8")
    tmp.replace(out)
    return out
