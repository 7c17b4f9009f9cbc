"""``OUT/report.html``: a ``reconstruct`` run for a person, one self-contained file (inline SVG plots, inline
thumbnails, no script, no network, no matplotlib).

It shows the run's options and timings per stage, the matrix of tried pairs (matches / inliers / outcome), the
reprojection-error histogram, the observations per image, the track lengths, why each unregistered image was
left out, the localised queries, and for ``dense`` its figures and depth maps as thumbnails.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from ..fileio import write_bytes
from .data import load_model, localized_queries, observation_errors, pair_table, read_report

MAX_MATRIX = 150  # images; a larger pair matrix is left out (the table remains)
MAX_PAIR_ROWS = 3000
MAX_DEPTH_THUMBNAILS = 60
OUTCOME_COLOURS = {"ok": "#3a3", "pure_rotation": "#e90", "failed": "#d33"}


def _e(value: object) -> str:
    return html.escape(str(value))


def _number(value: float) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def bars_svg(heights: list[float], labels: list[str], title: str, x_label: str, tips: list[str] | None = None,
             width: int = 640, height: int = 220) -> str:
    """A bar chart as inline SVG: one bar per value, ``labels`` under the first, middle and last bars, a tooltip
    (``tips``) per bar."""
    left, bottom, top = 48, 36, 22
    inner_w, inner_h = width - left - 10, height - bottom - top
    peak = max(heights, default=0) or 1
    n = max(len(heights), 1)
    parts = [f'<svg class="plot" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}">',
             f'<text x="{left}" y="14" font-weight="bold">{_e(title)}</text>',
             f'<line x1="{left}" y1="{top + inner_h}" x2="{left + inner_w}" y2="{top + inner_h}" stroke="#888"/>',
             f'<text x="{left - 4}" y="{top + 8}" text-anchor="end">{_e(_number(peak))}</text>',
             f'<text x="{left - 4}" y="{top + inner_h}" text-anchor="end">0</text>',
             f'<text x="{left + inner_w / 2}" y="{height - 4}" text-anchor="middle">{_e(x_label)}</text>']
    step = inner_w / n
    for k, value in enumerate(heights):
        h = inner_h * value / peak
        tip = tips[k] if tips else f"{labels[k] if k < len(labels) else k}: {_number(value)}"
        parts.append(f'<rect x="{left + k * step + 0.5:.1f}" y="{top + inner_h - h:.1f}" '
                     f'width="{max(step - 1, 0.5):.1f}" height="{h:.1f}" fill="#4a7fd0">'
                     f'<title>{_e(tip)}</title></rect>')
    for k in sorted({0, (len(heights) - 1) // 2, len(heights) - 1}):
        if 0 <= k < len(labels):
            parts.append(f'<text x="{left + (k + 0.5) * step:.1f}" y="{top + inner_h + 14}" text-anchor="middle">'
                         f'{_e(labels[k])}</text>')
    parts.append("</svg>")
    return "".join(parts)


def histogram_svg(values: np.ndarray, title: str, x_label: str, bins: int = 30) -> str:
    """A histogram of ``values`` up to their 99.5th percentile (the last bin holds everything above)."""
    values = np.asarray(values, np.float64)
    if not len(values):
        return f"<p>{_e(title)}: no values.</p>"
    hi = float(np.percentile(values, 99.5)) or float(values.max()) or 1.0
    counts, edges = np.histogram(np.minimum(values, hi), bins=bins, range=(0.0, hi))
    labels = [f"{edges[k]:.2g}" for k in range(bins)]
    labels[-1] = f">= {edges[-2]:.2g}"
    tips = [f"{edges[k]:.3g} - {edges[k + 1]:.3g}: {c}" for k, c in enumerate(counts)]
    return bars_svg(counts.tolist(), labels, title, x_label, tips)


def matrix_svg(names: list[str], rows: list[dict], cell: int | None = None) -> str:
    """The tried pairs as an image x image matrix: green (shade: inliers) verified, orange pure rotation, red
    failed, dark not tried; a tooltip per cell."""
    n = len(names)
    cell = cell or max(4, min(22, 660 // max(n, 1)))
    index = {name: k for k, name in enumerate(names)}
    most = max((r["inliers"] for r in rows), default=1) or 1
    size = n * cell + 70
    parts = [f'<svg class="plot" xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}">',
             f'<rect x="60" y="60" width="{n * cell}" height="{n * cell}" fill="#222"/>']
    if cell >= 10:
        for k, name in enumerate(names):
            parts.append(f'<text x="56" y="{60 + (k + 0.75) * cell:.1f}" text-anchor="end" font-size="9">{k}</text>')
            parts.append(f'<text x="{60 + (k + 0.5) * cell:.1f}" y="56" text-anchor="middle" font-size="9">{k}</text>')
    for r in rows:
        i, j = index.get(r["a"]), index.get(r["b"])
        if i is None or j is None:
            continue
        colour = OUTCOME_COLOURS[r["outcome"]]
        opacity = 0.35 + 0.65 * math.log1p(r["inliers"]) / math.log1p(most) if r["outcome"] == "ok" else 1.0
        tip = _e(f"{r['a']} - {r['b']}: {r['matches']} matches, {r['inliers']} inliers, {r['outcome']}")
        for x, y in ((i, j), (j, i)):
            parts.append(f'<rect x="{60 + x * cell}" y="{60 + y * cell}" width="{cell - 1}" height="{cell - 1}" '
                         f'fill="{colour}" fill-opacity="{opacity:.2f}"><title>{tip}</title></rect>')
    parts.append("</svg>")
    return "".join(parts)


def unregistered_reasons(names: list[str], registered: set[str], rows: list[dict],
                         no_model_reason: str | None = None) -> dict[str, str]:
    """Why each image of ``names`` outside ``registered`` was left out, from its tried pairs."""
    reasons = {}
    for name in names:
        if name in registered:
            continue
        if no_model_reason:
            reasons[name] = f"no model was built: {no_model_reason}"
            continue
        tried = [r for r in rows if name in (r["a"], r["b"])]
        verified = [r for r in tried if r["outcome"] != "failed"]
        joined = [r for r in verified if (r["b"] if r["a"] == name else r["a"]) in registered]
        if not tried:
            reasons[name] = "no pair with it was tried (see --pairs / --window)"
        elif not verified:
            best = max(r["matches"] for r in tried)
            reasons[name] = f"all {len(tried)} tried pairs failed verification (at most {best} matches kept)"
        elif not joined:
            others = sorted({r["b"] if r["a"] == name else r["a"] for r in verified})
            reasons[name] = (f"{len(verified)} verified pairs, only with other unregistered panoramas "
                             f"({', '.join(others[:5])}{', ...' if len(others) > 5 else ''}): a separate group")
        else:
            most = max(r["inliers"] for r in joined)
            reasons[name] = (f"{len(joined)} verified pairs with registered panoramas (at most {most} inliers), but "
                             "the mapper did not place it: its pairs disagreed with the others (outliers of the "
                             "rotation / translation averaging) or too few of its matches became 3D points")
    return reasons


def _table(header: list[str], rows: list[list[object]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_e(_number(v) if isinstance(v, float) else v)}</td>" for v in row)
                   + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _timings(report: dict) -> str:
    rows = [[stage, seconds] for stage, seconds in (report.get("timings_s") or {}).items()]
    rows += [[f"mapping: {stage}", seconds] for stage, seconds in ((report.get("mapper") or {}).get("timings_s")
                                                                   or {}).items()]
    if not rows:
        return "<p>No timings recorded.</p>"
    top = [r for r in rows if not str(r[0]).startswith("mapping: ")]  # the mapper's stages are within "mapping"
    return _table(["stage", "seconds"], rows) + bars_svg([float(r[1]) for r in top], [str(r[0]) for r in top],
                                                          "seconds per stage", "stage",
                                                          [f"{r[0]}: {r[1]} s" for r in top])


def _thumbnail(path: Path, width: int = 256) -> str | None:
    """An image (PNG, or a depth .npy, near = bright) as an inline JPEG data URL, ``width`` wide."""
    if path.suffix == ".npy":
        depth = np.load(path).astype(np.float32)
        valid = depth > 0
        lo, hi = np.percentile(depth[valid], [2, 98]) if valid.any() else (0.0, 1.0)
        grey = np.where(valid, 255 * (1 - np.clip((depth - lo) / max(hi - lo, 1e-9), 0, 1)), 0).astype(np.uint8)
        image = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    else:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        return None
    image = cv2.resize(image, (width, max(1, round(image.shape[0] * width / image.shape[1]))),
                       interpolation=cv2.INTER_AREA)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
    return "data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode("ascii") if ok else None


def _dense(out: Path) -> str:
    folder = out / "dense"
    if not folder.is_dir():
        return ""
    parts = ["<h2>Dense</h2>"]
    try:
        dense = json.loads((folder / "report.json").read_text())
        parts.append(_table(["figure", "value"], [[k, json.dumps(v) if isinstance(v, dict) else v]
                                                   for k, v in dense.items()]))
    except (OSError, ValueError):
        parts.append("<p>No dense/report.json.</p>")
    depth = folder / "depth"
    pictures = sorted(depth.glob("*.png")) if depth.is_dir() else []
    if not pictures and depth.is_dir():
        pictures = sorted(p for p in depth.glob("*.npy") if not p.name.endswith(".confidence.npy"))
    for path in pictures[:MAX_DEPTH_THUMBNAILS]:
        url = _thumbnail(path)
        if url:
            parts.append(f'<figure><img src="{url}" alt="depth {_e(path.stem)}"><figcaption>{_e(path.stem)}'
                         "</figcaption></figure>")
    if len(pictures) > MAX_DEPTH_THUMBNAILS:
        parts.append(f"<p>... and {len(pictures) - MAX_DEPTH_THUMBNAILS} more in {_e(depth)}.</p>")
    return "".join(parts)


STYLE = """body { font: 14px sans-serif; margin: 20px; color: #222; max-width: 1100px; }
table { border-collapse: collapse; margin: 6px 0; }
td, th { border: 1px solid #ccc; padding: 2px 6px; text-align: left; }
svg.plot { display: block; margin: 8px 0; font: 11px sans-serif; background: #fafafa; }
figure { display: inline-block; margin: 4px; font-size: 11px; } .bad { color: #b00; }"""


def report_html(out: str | Path) -> str:
    """The page (see the module's docstring) of a ``reconstruct`` output folder."""
    out = Path(out)
    report = read_report(out)
    names, rows = pair_table(out)
    try:
        reconstruction = load_model(out, report)
    except Exception:  # no model (InputError) or an unreadable one: the report still shows the pairs
        reconstruction = None
    registered = set(report.get("registered_images") or [])
    errors: dict[str, np.ndarray] = {}
    tracks: list[int] = []
    point_error = 0.0
    if reconstruction is not None:
        errors = observation_errors(reconstruction)
        registered = set(errors)
        tracks = [p.track.length() for p in reconstruction.points3D.values()]
        point_error = float(np.mean([p.error for p in reconstruction.points3D.values()])) if tracks else 0.0
    names = names or sorted(registered)
    reasons = unregistered_reasons(names, registered, rows, report.get("no_model_reason"))
    all_errors = np.concatenate(list(errors.values())) if errors else np.zeros(0)
    title = f"edm-sfm reconstruction {out.resolve().name}"
    error_text = ""
    if len(all_errors):
        error_text = (f", mean reprojection error {all_errors.mean():.3f} px over {len(all_errors)} observations "
                      f"({point_error:.3f} px as COLMAP averages it, per 3D point)")
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{_e(title)}</title>"
             f"<style>{STYLE}</style></head><body><h1>{_e(title)}</h1>",
             f"<p>{report.get('registered', len(registered))} of {report.get('images', len(names))} panoramas "
             f"registered, {report.get('points3D', len(tracks))} 3D points{error_text}. "
             f"Images: {_e(report.get('images_dir', '?'))}. "
             "<a href='viewer/index.html'>3-D viewer</a> (<code>edm-sfm view</code>).</p>"]
    if report.get("no_model_reason"):
        parts.append(f"<p class='bad'>No model: {_e(report['no_model_reason'])}</p>")
    parts.append("<h2>Options</h2>" + _table(["option", "value"], [[k, json.dumps(v)] for k, v in
                                                                  (report.get("options") or {}).items()]))
    parts.append("<h2>Timings</h2>" + _timings(report))
    outcomes = Counter(r["outcome"] for r in rows)
    parts.append(f"<h2>Pairs</h2><p>{len(rows)} tried: " + ", ".join(f"{v} {k}" for k, v in outcomes.items())
                 + ". Green: verified (darker: fewer inliers), orange: pure rotation, red: failed; hover a cell.</p>")
    if 0 < len(names) <= MAX_MATRIX:
        parts.append(matrix_svg(names, rows) + "<p>" + ", ".join(f"{k}: {_e(n)}" for k, n in enumerate(names)) + "</p>")
    elif names:
        parts.append(f"<p>{len(names)} images: the matrix is drawn up to {MAX_MATRIX}.</p>")
    shown = sorted(rows, key=lambda r: (r["outcome"] == "ok", r["inliers"]))[:MAX_PAIR_ROWS]
    parts.append("<details><summary>pair table</summary>" + _table(
        ["a", "b", "matches", "inliers", "outcome"], [[r["a"], r["b"], r["matches"], r["inliers"], r["outcome"]]
                                                      for r in shown]) + "</details>")
    parts.append("<h2>Reprojection errors</h2>" + histogram_svg(all_errors, "reprojection error per observation",
                                                                 "pixels"))
    ordered = sorted(errors)
    parts.append("<h2>Observations per image</h2>" + bars_svg(
        [float(len(errors[n])) for n in ordered], ordered, "observations of 3D points per registered image", "image",
        [f"{n}: {len(errors[n])} observations, mean error {errors[n].mean() if len(errors[n]) else 0:.3f} px"
         for n in ordered]))
    lengths = Counter(min(t, 30) for t in tracks)
    keys = list(range(2, max(lengths, default=2) + 1))
    parts.append("<h2>Track lengths</h2>" + bars_svg(
        [float(lengths.get(k, 0)) for k in keys], [str(k) if k < 30 else ">= 30" for k in keys],
        "3D points by track length (images observing them)", "track length",
        [f"length {k}: {lengths.get(k, 0)} points" for k in keys]))
    parts.append("<h2>Unregistered images</h2>" + (_table(["image", "why"], sorted(reasons.items())) if reasons
                                                    else "<p>None: every image was registered.</p>"))
    queries = localized_queries(out)
    if queries:
        parts.append("<h2>Localised queries</h2>" + _table(
            ["query", "ok", "reason", "sigma position", "sigma rotation (deg)", "inliers"],
            [[q["name"], q["ok"], q["reason"], q.get("sigma_position", ""), q.get("sigma_rotation_deg", ""),
              q.get("inliers", "")] for q in queries]))
    parts.append(_dense(out))
    parts.append("</body></html>\n")
    return "".join(parts)


def write_report(out: str | Path) -> Path:
    """Write ``OUT/report.html`` atomically; returns its path."""
    path = Path(out) / "report.html"
    write_bytes(path, report_html(out).encode("utf-8"))
    return path
