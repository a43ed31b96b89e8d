"""The batch's own outputs beside the part folders: one row per part in ``summary.csv``,
``summary.json`` and ``index.html`` (with a thumbnail of each thickness map in
``thumbnails/``, linked to the part's folder). Every figure of a planned row is read from
that part's ``report.json``, so the summary and the parts cannot disagree."""

from __future__ import annotations

import csv
import html
import io
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from stack.io import write_json_atomic, write_stream_atomic, write_text_atomic

SUMMARY_JSON, SUMMARY_CSV, INDEX_HTML, THUMBNAILS = (
    "summary.json",
    "summary.csv",
    "index.html",
    "thumbnails",
)
#: a part's state: waiting or being planned (while the batch runs), then one of the last three
STATES = ("queued", "planned", "failed", "cancelled")


@dataclass
class Row:
    part: str
    mesh: str
    status: str = "queued"
    reason: str = ""  # a failed or cancelled part: why, one line
    reused: bool = False  # planned by an earlier run with the same inputs (not re-planned)
    film_in_tolerance_pct: float | None = None  # the 200 gauge points, timed trajectory
    film_min_um: float | None = None
    film_max_um: float | None = None
    film_mean_um: float | None = None
    area_in_tolerance_pct: float | None = None  # the painted area, timed trajectory
    transfer_efficiency_pct: float | None = None
    cycle_time_s: float | None = None
    spray_time_s: float | None = None
    plan_seconds: float | None = None  # wall time of paths (+ place) + plan on its worker
    warnings: list[str] = field(default_factory=list)
    base_pose: dict | None = None  # the base pose the part was planned from
    worker: str = ""
    input_sha256: str = ""

    @property
    def folder(self) -> str | None:
        return f"{self.part}/" if self.status == "planned" else None

    def take_report(self, report: dict) -> Row:
        """The row's figures from the part's report.json."""
        t = report["thickness_um"]
        area = report["coating"]["area"]
        batch = report.get("batch") or {}
        self.status, self.reason = "planned", ""
        self.film_in_tolerance_pct = 100 * t["within_tolerance_fraction"]
        self.film_min_um, self.film_max_um, self.film_mean_um = t["min"], t["max"], t["mean"]
        self.area_in_tolerance_pct = 100 * area["in_tolerance_area_fraction"]
        self.transfer_efficiency_pct = 100 * report["coating"]["transfer_efficiency"]
        self.cycle_time_s = report["cycle_time_s"]
        self.spray_time_s = report["spray_time_s"]
        self.plan_seconds = batch.get("plan_seconds")
        self.warnings = list(report.get("warnings", []))
        self.base_pose = batch.get("base_pose")
        self.worker = batch.get("worker", "")
        self.input_sha256 = batch.get("input_sha256", "")
        return self

    def to_dict(self) -> dict:
        out = asdict(self)
        out["folder"] = self.folder
        return out


CSV_COLUMNS = (
    "part",
    "status",
    "reason",
    "film_in_tolerance_pct",
    "film_min_um",
    "film_max_um",
    "film_mean_um",
    "area_in_tolerance_pct",
    "transfer_efficiency_pct",
    "cycle_time_s",
    "spray_time_s",
    "plan_seconds",
    "warnings",
    "reused",
    "mesh",
    "folder",
    "worker",
    "input_sha256",
)


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    if isinstance(value, list):
        return " | ".join(value)
    return str(value)


def counts(rows: list[Row]) -> dict[str, int]:
    out = {s: sum(r.status == s for r in rows) for s in STATES}
    out["reused"] = sum(r.reused for r in rows)
    out["with_warnings"] = sum(bool(r.warnings) for r in rows if r.status == "planned")
    return out


def write_summary(out: Path, head: dict, rows: list[Row]) -> dict:
    """summary.json, summary.csv and index.html, each replaced whole; returns the JSON."""
    doc = {**head, "counts": counts(rows), "parts": [r.to_dict() for r in rows]}
    write_json_atomic(out / SUMMARY_JSON, doc)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for r in rows:
        d = r.to_dict()
        writer.writerow([_cell(d[c]) for c in CSV_COLUMNS])
    write_text_atomic(out / SUMMARY_CSV, buf.getvalue())
    write_text_atomic(out / INDEX_HTML, index_html(out, doc, rows))
    return doc


def thumbnail_png(thickness_map: Path, shrink: int = 4) -> bytes | None:
    """A thickness map ``shrink`` times smaller, as PNG bytes (each pixel the mean of a
    block, so thin features do not alias away); None without a map. Made on the worker,
    which has drawn the map with matplotlib already: the client only writes the bytes."""
    import numpy as np
    from matplotlib.image import imread, imsave

    if not thickness_map.is_file():
        return None
    image = imread(thickness_map)
    h, w = (image.shape[0] // shrink) * shrink, (image.shape[1] // shrink) * shrink
    blocks = image[:h, :w].reshape(h // shrink, shrink, w // shrink, shrink, -1)
    small = np.clip(blocks.mean(axis=(1, 3)), 0.0, 1.0)
    buf = io.BytesIO()
    imsave(buf, small, format="png")
    return buf.getvalue()


def write_thumbnail(out: Path, part: str, png: bytes | None) -> None:
    """thumbnails/<part>.png, written whole (or dropped, without a thumbnail)."""
    if png is None:
        drop_thumbnail(out, part)
        return
    (out / THUMBNAILS).mkdir(exist_ok=True)
    write_stream_atomic(out / THUMBNAILS / f"{part}.png", lambda f: f.write(png))


def drop_thumbnail(out: Path, part: str) -> None:
    (out / THUMBNAILS / f"{part}.png").unlink(missing_ok=True)


_STYLE = """
body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse}
td,th{border:1px solid #ccc;padding:4px 8px;vertical-align:top;font-size:14px}
th{background:#eee}.planned{color:#176a17}.failed{color:#b00}.cancelled,.queued{color:#777}
.warn{color:#a60;font-size:12px}.why{font-size:12px;max-width:40em}td.n{text-align:right}
"""


def _num(value, digits: int = 1) -> str:
    return "" if value is None else f"{value:.{digits}f}"


def index_html(out: Path, doc: dict, rows: list[Row]) -> str:
    c = doc["counts"]
    e = html.escape
    title = f"spray-stack batch: {doc.get('catalogue_name', '')}"
    lines = [
        "<!DOCTYPE html>",
        f'<html><head><meta charset="utf-8"><title>{e(title)}</title>',
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>{e(title)}</h1>",
        f"<p>{e(str(doc.get('catalogue', '')))}: {len(rows)} parts — {c['planned']} planned "
        f"({c['reused']} from an earlier run, {c['with_warnings']} with warnings), "
        f"{c['failed']} failed, {c['cancelled']} cancelled"
        + (f", {c['queued']} not finished" if c["queued"] else "")
        + f". Film: paint target ± tolerance at {e(str(doc.get('gauge_points', 200)))} gauge "
        "points of the timed trajectory.</p>",
        "<table><tr><th>thickness map</th><th>part</th><th>status</th>"
        "<th>film in tol. (%)</th><th>min / max (µm)</th><th>area in tol. (%)</th>"
        "<th>transfer eff. (%)</th><th>cycle (s)</th><th>plan (s)</th><th>warnings</th></tr>",
    ]
    for r in rows:
        thumb = out / THUMBNAILS / f"{r.part}.png"
        link = e(r.folder or "")
        if r.status == "planned" and thumb.is_file():
            pic = f'<a href="{link}"><img src="{THUMBNAILS}/{e(r.part)}.png" alt="film"></a>'
        else:
            pic = ""
        name = f'<a href="{link}">{e(r.part)}</a>' if r.folder else e(r.part)
        status = r.status + (" (earlier run)" if r.reused else "")
        why = f'<div class="why">{e(r.reason)}</div>' if r.reason else ""
        warn = "".join(f'<div class="warn">{e(w)}</div>' for w in r.warnings)
        minmax = (
            f"{_num(r.film_min_um)} / {_num(r.film_max_um)}" if r.film_min_um is not None else ""
        )
        lines.append(
            f"<tr><td>{pic}</td><td>{name}<div class='why'>{e(r.mesh)}</div></td>"
            f'<td class="{e(r.status)}">{e(status)}{why}</td>'
            f'<td class="n">{_num(r.film_in_tolerance_pct)}</td><td class="n">{minmax}</td>'
            f'<td class="n">{_num(r.area_in_tolerance_pct)}</td>'
            f'<td class="n">{_num(r.transfer_efficiency_pct, 0)}</td>'
            f'<td class="n">{_num(r.cycle_time_s)}</td><td class="n">{_num(r.plan_seconds)}</td>'
            f"<td>{warn}</td></tr>"
        )
    lines += ["</table>", "</body></html>", ""]
    return "\n".join(lines)
