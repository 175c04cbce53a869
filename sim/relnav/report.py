"""``relnav report DIR``: one self-contained HTML page with every figure and table of a run
or campaign.

The page is built from what the run or campaign wrote: ``summary.json`` (tables, under
their headings), the PNG figures, the animation (``animation.gif`` / ``.mp4``, from
``relnav animate``) and the resolved scenario (every key, defaults filled in: from
``run.parquet``'s metadata or ``campaign.nc``'s attributes). Every image and the animation
are embedded as ``data:`` URIs, so the one file can be copied anywhere and still shows
everything; a table of contents links each section.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

#: the largest animation embedded (a data URI of it is 4/3 as large), bytes
MAX_ANIMATION_BYTES = 60 << 20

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
    "nees",
    "mc_spaghetti_position",
    "mc_spaghetti_velocity",
    "mc_spaghetti_attitude",
    "mc_spaghetti_rate",
    "mc_attitude_angle",
    "mc_mean_error",
    "mc_rms_vs_sigma",
    "mc_rms_groups",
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
    headings = summary.get("headings", {}) if isinstance(summary.get("headings"), dict) else {}
    sections: list[tuple[str, str, str]] = []  # (anchor, title, html)
    info = "".join(f"<p><b>{key}</b>: {html.escape(str(summary[key]))}</p>"
                   for key in ("description", "command", "machine") if key in summary)
    if info:
        sections.append(("about", "About", info))
    for name, rows in summary.get("tables", {}).items():
        sections.append((f"table-{_anchor(name)}", str(headings.get(name, name)), _table(rows)))
    skip = ("title", "description", "command", "machine", "tables", "headings")
    for key, value in summary.items():
        if key not in skip:
            sections.append((f"data-{_anchor(key)}", key, f"<pre>{html.escape(json.dumps(value, indent=1))}</pre>"))
    for p in pngs:
        sections.append((f"figure-{_anchor(p.stem)}", f"figure: {p.stem}",
                         f"<img src='{_data_uri(p, 'image/png')}' alt='{html.escape(p.stem)}'>"))
    anim = _animation(d)
    if anim:
        sections.append(("animation", "animation", anim))
    resolved = _resolved_scenario(d)
    if resolved is not None:
        sections.append(("scenario", "resolved scenario (every key, defaults filled in)",
                         f"<pre>{html.escape(json.dumps(resolved, indent=1))}</pre>"))
    toc = "".join(f"<li><a href='#{a}'>{html.escape(t)}</a></li>" for a, t, _ in sections)
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>relnav: {title}</title>",
        # an inline icon: a browser asks for /favicon.ico otherwise (a console error on file://)
        "<link rel='icon' href='data:,'>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:2px 6px;"
        "text-align:right;font-size:0.9em}img,video{max-width:100%;border:1px solid #ddd;margin:0.5em 0}"
        "pre{background:#f4f4f4;padding:0.5em;overflow-x:auto;max-height:40em}nav li{font-size:0.9em}</style></head><body>",
        f"<h1>relnav: {title}</h1>",
        f"<nav><h2>Contents</h2><ol>{toc}</ol></nav>",
    ]
    for a, t, body in sections:
        parts.append(f"<section id='{a}'><h2>{html.escape(t)}</h2>{body}</section>")
    parts.append("</body></html>")
    out = d / "report.html"
    tmp = d / ".report.html.tmp"
    tmp.write_text("\n".join(parts), encoding="utf-8")
    tmp.replace(out)
    return out


def _anchor(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-") or "x"


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _animation(d: Path) -> str | None:
    for name, mime in (("animation.gif", "image/gif"), ("animation.mp4", "video/mp4")):
        p = d / name
        if p.exists() and p.stat().st_size <= MAX_ANIMATION_BYTES:
            if mime == "image/gif":
                return f"<img src='{_data_uri(p, mime)}' alt='animation'>"
            return f"<video controls src='{_data_uri(p, mime)}'></video>"
    return None


def _resolved_scenario(d: Path) -> Any:
    """The resolved scenario a run (run.parquet metadata) or campaign (campaign.nc) kept."""
    try:
        if (d / "run.parquet").exists():
            import pyarrow.parquet as pq

            md = pq.read_schema(d / "run.parquet").metadata or {}
            if b"scenario_resolved" in md:
                return json.loads(md[b"scenario_resolved"])
        if (d / "campaign.nc").exists():
            import h5py

            with h5py.File(d / "campaign.nc", "r") as f:
                value = f.attrs.get("scenario_resolved")
                if value is not None:
                    return json.loads(value if isinstance(value, str) else bytes(value).decode())
    except (OSError, ValueError, KeyError):
        return None
    return None
