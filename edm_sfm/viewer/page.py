"""``OUT/viewer/``: ``index.html``, ``data.js`` (the gathered data as a global, so that the page also opens from
file://, where a page may not fetch JSON), the package's own scripts (``static/``) and ``panos/`` (thumbnails).

Everything the page loads is in that folder: no network, no external library (plain WebGL 1).
"""

from __future__ import annotations

import html
import logging
import time
from importlib import resources
from pathlib import Path

from ..fileio import write_bytes
from . import DEFAULT_MAX_POINTS
from .data import gather, js_assignment, read_report, write_panoramas

log = logging.getLogger(__name__)

SCRIPTS = ("edm_math.js", "viewer.js")  # in edm_sfm/viewer/static/, loaded in this order after data.js

PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title} - edm-sfm viewer</title>
<style>
html, body {{ margin: 0; height: 100%; background: #141418; color: #ddd; font: 13px sans-serif; overflow: hidden; }}
#scene, #scene-labels {{ position: absolute; left: 0; top: 0; width: calc(100% - 300px); height: 100%; }}
#scene-labels {{ cursor: grab; }}
#side {{ position: absolute; right: 0; top: 0; width: 284px; height: 100%; padding: 8px; overflow-y: auto;
  background: #1e1e24; box-sizing: content-box; }}
#side ul {{ list-style: none; padding: 0; margin: 4px 0; }}
#side li {{ cursor: pointer; padding: 1px 0; font-family: monospace; }}
#side li:hover {{ background: #333; }}
#status {{ color: #f66; }}
#pano-box {{ display: none; position: absolute; left: 0; top: 0; width: calc(100% - 300px); height: 100%;
  background: #000; }}
#pano, #pano-labels {{ position: absolute; left: 0; top: 0; width: 100%; height: 100%; }}
#pano-strip {{ position: absolute; left: 8px; bottom: 8px; border: 1px solid #888; }}
#pano-title {{ position: absolute; left: 8px; top: 8px; background: rgba(0,0,0,.6); padding: 4px; }}
#pano-close {{ position: absolute; right: 8px; top: 8px; }}
a {{ color: #8cf; }}
</style>
</head>
<body>
<canvas id="scene"></canvas><canvas id="scene-labels"></canvas>
<div id="pano-box"><canvas id="pano"></canvas><canvas id="pano-labels"></canvas>
  <canvas id="pano-strip" width="512" height="256"></canvas>
  <div id="pano-title"></div><button id="pano-close">close (Esc)</button></div>
<div id="side">
  <b>{title}</b> <a href="{report}">report</a>
  <p id="status">loading... (this page needs JavaScript and WebGL)</p>
  <p id="summary"></p>
  <label><input type="checkbox" id="show-points" checked> points</label>
  <label><input type="checkbox" id="show-graph" checked> view graph</label>
  <label><input type="checkbox" id="show-labels" checked> labels</label><br>
  <label>point size <input type="range" id="point-size" min="1" max="8" step="0.5" value="2"></label>
  <button id="reset">reset view</button>
  <p id="legend"></p>
  <p>Drag: orbit; right- or shift-drag: pan; wheel: zoom. Click a panorama (or its name below) to stand inside it:
  the other panoramas are drawn where it sees them (yellow, with their distance), localised queries in magenta.</p>
  <b>Panoramas</b> (mean reprojection error)
  <ul id="cameras"></ul>
  <div id="queries-box"><b>Localised queries</b> (magenta)<ul id="queries"></ul></div>
</div>
{scripts}
</body>
</html>
"""


def static_file(name: str) -> bytes:
    """One of the package's own scripts (``edm_sfm/viewer/static/NAME``)."""
    return resources.files(__package__).joinpath("static", name).read_bytes()


def page_html(title: str, report: str = "../report.html") -> str:
    """``index.html``: the layout, and the scripts ``data.js`` then :data:`SCRIPTS`, all relative paths."""
    scripts = "\n".join(f'<script src="{name}"></script>' for name in ("data.js", *SCRIPTS))
    return PAGE.format(title=html.escape(title), report=html.escape(report), scripts=scripts)


def write_viewer(out: str | Path, points: str = "auto", max_points: int = DEFAULT_MAX_POINTS, seed: int = 0) -> dict:
    """Write ``OUT/viewer/`` (see the module's docstring); returns the gathered data (without the point arrays)
    and ``index`` (the page's path), ``bytes`` (the folder's size) and ``seconds``."""
    start = time.perf_counter()
    out = Path(out)
    report = read_report(out)
    data = gather(out, points, max_points, seed)
    viewer = out / "viewer"
    write_panoramas(data, report.get("images_dir"), viewer)
    write_bytes(viewer / "data.js", js_assignment("EDM_DATA", data).encode("utf-8"))
    for name in SCRIPTS:
        write_bytes(viewer / name, static_file(name))
    write_bytes(viewer / "index.html", page_html(data["name"]).encode("utf-8"))
    summary = {k: v for k, v in data.items() if k != "points"}
    summary["points"] = {k: v for k, v in data["points"].items() if k not in ("xyz", "rgb")}
    summary["index"] = viewer / "index.html"
    summary["bytes"] = sum(p.stat().st_size for p in viewer.rglob("*") if p.is_file())
    summary["seconds"] = round(time.perf_counter() - start, 3)
    return summary
