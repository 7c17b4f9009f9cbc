"""``edm-sfm view`` and ``report.html``: the data the page shows, the page's files (local only), the projection of
the other panoramas into a panorama (Python and the page's own JavaScript, run under node), the page in headless
Chromium (from disk and served, inside a panorama, without WebGL), the report's plots and reasons, and bad input as
a one-line error."""

from __future__ import annotations

import fnmatch
import json
import logging
import math
import re
import shutil
import subprocess
import threading
import tomllib
import urllib.parse
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from edm_sfm import sphere
from edm_sfm.cli import main
from edm_sfm.colmap.mapping import write_ply
from edm_sfm.sfm import pipeline
from edm_sfm.sfm.pipeline import ReconstructOptions, reconstruct
from edm_sfm.viewer.data import erp_pixel_of, gather, read_ply
from edm_sfm.viewer.page import SCRIPTS, write_viewer
from edm_sfm.viewer.report import report_html
from edm_sfm.viewer.serve import make_server
from viewer_browser import chromium, load, screenshot

ROOT = Path(__file__).resolve().parents[1]
NOISE = "zz_noise.jpg"  # a panorama of nothing: every pair with it fails, it stays unregistered
needs_chromium = pytest.mark.skipif(chromium() is None, reason="no chromium binary on PATH (`apt-get install "
                                    "chromium`; .ci/setup installs it)")


@pytest.fixture(scope="module")
def out(sample, tmp_path_factory):
    """The sample reconstructed (SIFT at 512 wide) with one unrelated panorama, and a localised query (a
    results.json as `edm-sfm localize` writes it, posed at pano_003's centre + 0.1 in x)."""
    root = tmp_path_factory.mktemp("view")
    images = root / "images"
    shutil.copytree(sample["out_dir"] / "images", images)
    rng = np.random.default_rng(0)
    cv2.imwrite(str(images / NOISE), cv2.GaussianBlur(rng.integers(0, 255, (512, 1024, 3), dtype=np.uint8), (0, 0), 2))
    out = root / "out"
    reconstruct(images, out, ReconstructOptions(matcher="sift", max_size=512), progress=False)
    model = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    image = next(i for i in model.images.values() if i.name == "pano_003.jpg")
    R = np.array(image.cam_from_world().rotation.matrix())
    centre = np.array(image.projection_center()) + [0.1, 0, 0]
    xyzw = pycolmap.Rotation3d(R).quat
    (out / "localize").mkdir()
    (out / "localize" / "results.json").write_text(json.dumps([
        {"name": "query.jpg", "ok": True, "reason": "ok", "centre": centre.tolist(), "inliers": 321,
         "cam_from_world": {"quaternion_wxyz": [xyzw[3], *xyzw[:3]], "translation": (-R @ centre).tolist()},
         "sigma_position": 0.02, "sigma_rotation_deg": 0.1},
        {"name": "lost.jpg", "ok": False, "reason": "no verified pair", "centre": None, "cam_from_world": None}]))
    return out


def test_the_data_has_every_registered_camera_and_at_most_the_budget_of_points(out):
    report = json.loads((out / "report.json").read_text())
    assert NOISE not in report["registered_images"] and report["registered"] >= 8
    data = gather(out)
    assert [c["name"] for c in data["cameras"]] == report["registered_images"]
    assert data["points"]["shown"] == data["points"]["total"] == report["points3D"]
    assert data["loaded"] == f"{report['points3D']} points, {report['registered']} cameras, 1 localised"
    small = gather(out, max_points=500)
    assert small["points"]["shown"] == 500 and small["points"]["total"] == report["points3D"]
    xyz = np.frombuffer(__import__("base64").b64decode(small["points"]["xyz"]), "<f4")
    assert len(xyz) == 3 * 500 and small["points"]["xyz"] == gather(out, max_points=500)["points"]["xyz"]  # seeded
    assert small["loaded"].startswith("500 points, ")
    for camera in data["cameras"]:  # centre = -R^T t, a rotation, an error per camera
        R, t = np.reshape(camera["rotation"], (3, 3)), np.array(camera["translation"])
        assert np.allclose(-R.T @ t, camera["centre"], atol=1e-5) and np.allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert 0 <= camera["error_px"] < 2.0 and camera["observations"] > 0
    verified = {(data["cameras"][a]["name"], data["cameras"][b]["name"]) for a, b, _, _ in data["pairs"]}
    assert verified and not any(NOISE in pair for pair in verified)
    assert np.dot(data["up"], [0, -1, 0]) > 0.9  # the sample's panoramas stand upright: up is -y
    (query, lost) = data["queries"]
    assert query["ok"] and query["sigma_position"] == 0.02 and not lost["ok"] and lost["reason"]


def test_the_pixel_of_a_point_follows_the_sphere_convention():
    identity = (np.eye(3), np.zeros(3))
    W, H = 1000, 500
    expected = {(0, 0, 1): (500, 250), (1, 0, 0): (750, 250), (-1, 0, 0): (250, 250), (0, -1, 0): (None, 0),
                (0, 1, 0): (None, 500)}
    for point, (u, v) in expected.items():
        pixel = erp_pixel_of(identity, np.array(point, float), W, H)
        assert (u is None or abs(pixel[0] - u) < 1e-9) and abs(pixel[1] - v) < 1e-9, (point, pixel)
    # a camera at C turned 90 degrees to the right (its z is the world's x): world point C + x is straight ahead
    R, C = sphere.look_rotation(math.pi / 2).T, np.array([1.0, 2.0, 3.0])
    assert np.allclose(R @ [1, 0, 0], [0, 0, 1])
    pixel = erp_pixel_of((R, -R @ C), C + [2, 0, 0], W, H)
    assert np.allclose(pixel, [500, 250])
    points = np.random.default_rng(1).normal(size=(20, 3))
    assert np.allclose(erp_pixel_of((R, -R @ C), points, W, H), sphere.bearing_to_pixel((points - C) @ R.T, W, H))


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_pages_geometry_is_the_spheres():
    """edm_math.js against edm_sfm.sphere: ERP pixels of bearings, and the look inside a panorama (its pitch is
    positive upwards, sphere.look_rotation's downwards)."""
    bearings = np.random.default_rng(3).normal(size=(50, 3)).tolist()
    script = (f"const E = require({json.dumps(str(ROOT / 'edm_sfm' / 'viewer' / 'static' / 'edm_math.js'))});"
              f"const b = {json.dumps(bearings)};"
              "process.stdout.write(JSON.stringify({pixels: b.map(v => E.bearingToPixel(v, 2048, 1024)),"
              "look: E.lookRotation(0.7, 0.3), back: E.pixelToBearing(100, 200, 2048, 1024)}));")
    result = json.loads(subprocess.run(["node", "-e", script], capture_output=True, text=True, timeout=60,
                                       check=True).stdout)
    assert np.allclose(result["pixels"], sphere.bearing_to_pixel(np.array(bearings), 2048, 1024), atol=1e-9)
    assert np.allclose(np.reshape(result["look"], (3, 3)), sphere.look_rotation(0.7, -0.3), atol=1e-12)
    assert np.allclose(result["back"], sphere.pixel_to_bearing(np.array([100.0, 200.0]), 2048, 1024), atol=1e-12)


def test_the_page_loads_only_its_own_files(out):
    summary = write_viewer(out)
    page = (out / "viewer" / "index.html").read_text()
    assert not re.search(r"https?://", page) and "<script" in page
    for ref in re.findall(r'(?:src|href)="([^"]+)"', page):
        assert (out / "viewer" / ref).resolve().is_file() or ref == "../report.html", ref
    for script in ("data.js", *SCRIPTS):
        text = (out / "viewer" / script).read_text()
        assert not re.search(r"https?://|import\s|fetch\(", text), script
    assert (out / "viewer" / "data.js").read_text().startswith("window.EDM_DATA = {")
    panos = sorted((out / "viewer" / "panos").glob("*.js"))
    assert len(panos) == len(summary["cameras"]) and panos[0].read_text().startswith('EDM_PANO("pano_000.jpg", "data:')
    assert summary["bytes"] < 3e6 and summary["loaded"] == gather(out)["loaded"]


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_pages_script_loads_and_draws_the_others_where_the_panorama_sees_them(out):
    """viewer.js under node with a stand-in DOM and WebGL (tests/viewer_headless.js): what it sets as loaded,
    the points it draws, and where it marks the other panoramas on the first panorama's ERP strip (512x256)."""
    write_viewer(out, max_points=1000)
    result = json.loads(subprocess.run(["node", str(ROOT / "tests" / "viewer_headless.js"), str(out / "viewer")],
                                       capture_output=True, text=True, timeout=60, check=True).stdout)
    data = gather(out, max_points=1000)
    assert result["loaded"] == data["loaded"] and result["status"] == ""
    assert ["POINTS", 1000] in result["draws"] and ["TRIANGLE_STRIP", 4] in result["panoDraws"]
    here = data["cameras"][0]
    assert result["title"].startswith(here["name"]) and result["pano"].startswith(f"{here['name']}: picture shown, ")
    R, t = np.reshape(here["rotation"], (3, 3)), np.array(here["translation"])
    others = [c for c in data["cameras"][1:]] + [q for q in data["queries"] if q["ok"]]
    W, H = here["size"]
    marked = {m["name"]: (m["x"], m["y"]) for m in result["strip"]}
    assert set(marked) == {c["name"] for c in others}
    for other in others:
        expected = erp_pixel_of((R, t), np.array(other["centre"]), W, H) * [512 / W, 256 / H]
        assert np.allclose(marked[other["name"]], expected, atol=1e-3), other["name"]
    assert result["markers"]  # some are in front of the first view (straight ahead, 90 degrees)


@pytest.fixture
def page(out):
    """OUT/viewer/index.html written with the defaults, and its data."""
    write_viewer(out)
    return out / "viewer" / "index.html", gather(out)


@needs_chromium
def test_the_page_loads_from_disk_in_chromium_and_draws(page, tmp_path):
    """A file:// URL, as a double-click opens it: every script and data file loads, no script error, WebGL draws."""
    index, data = page
    dataset, errors = load(index.as_uri())
    assert dataset.get("loaded") == data["loaded"] and "error" not in dataset and not errors, (dataset, errors)
    picture = cv2.imread(str(screenshot(index.as_uri(), tmp_path / "page.png", (900, 600))))
    scene = picture[:, :600].astype(int)  # the 3-D view (the side bar is the last 300 pixels)
    coloured = scene.max(axis=2) - scene.min(axis=2) > 25  # WebGL's points, markers and lines, not the white labels
    assert coloured.mean() > 0.005, coloured.mean()


@needs_chromium
def test_the_page_opens_a_panorama_named_in_its_address(page):
    index, data = page
    name = data["cameras"][3]["name"]
    others = len(data["cameras"]) - 1 + sum(q["ok"] for q in data["queries"])
    dataset, errors = load(f"{index.as_uri()}#pano={urllib.parse.quote(name)}")
    assert dataset["pano"].startswith(f"{name}: picture shown, {others} others marked, "), dataset
    assert "error" not in dataset and not errors, (dataset, errors)
    dataset, _ = load(f"{index.as_uri()}#pano=missing.jpg")
    assert dataset["pano"] == "error: no panorama missing.jpg" and dataset["loaded"] == data["loaded"]


@needs_chromium
def test_the_page_without_webgl_says_so(page):
    dataset, _ = load(page[0].as_uri(), "--disable-3d-apis")
    assert dataset["loaded"] == "error: WebGL is not available in this browser", dataset


@needs_chromium
def test_the_served_page_loads_in_chromium(out, page):
    server = make_server(out, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        dataset, errors = load(f"http://127.0.0.1:{server.server_address[1]}/viewer/index.html")
    finally:
        server.shutdown()
        server.server_close()
    assert dataset.get("loaded") == page[1]["loaded"] and "error" not in dataset and not errors, (dataset, errors)


def test_reconstruct_writes_the_report_with_plots_and_the_reason_of_an_unregistered_image(out):
    page = (out / "report.html").read_text()  # written by reconstruct itself
    assert page.count("<svg") >= 5  # timings, pair matrix, errors, observations, track lengths
    for title in ("reprojection error per observation", "observations of 3D points per registered image",
                  "3D points by track length", "seconds per stage"):
        assert title in page
    row = re.search(rf"<tr><td>{re.escape(NOISE)}</td><td>([^<]+)</td></tr>", page)
    assert row and "failed verification" in row.group(1), row
    assert "query.jpg" in report_html(out) and "no verified pair" in report_html(out)  # the localised queries


def test_a_failing_report_only_warns(tmp_path, monkeypatch, caplog):
    import edm_sfm.viewer.report as report

    monkeypatch.setattr(report, "write_report", lambda out: 1 / 0)
    with caplog.at_level(logging.WARNING):
        pipeline._write_html_report(tmp_path)
    assert "could not write" in caplog.text and not (tmp_path / "report.html").exists()


def test_the_report_without_a_model_and_with_dense_depth_maps(out, tmp_path):
    no_model = tmp_path / "no_model"
    no_model.mkdir()
    shutil.copy(out / "database.db", no_model / "database.db")
    (no_model / "report.json").write_text(json.dumps({"images": 11, "no_model_reason": "too few pairs"}))
    page = report_html(no_model)
    assert "No model: too few pairs" in page and "no model was built: too few pairs" in page
    dense = tmp_path / "dense_out"
    shutil.copytree(out, dense, ignore=shutil.ignore_patterns("viewer"))
    (dense / "dense" / "depth").mkdir(parents=True)
    depth = np.fromfunction(lambda y, x: 1 + x / 64.0, (32, 64), dtype=np.float32)
    np.save(dense / "dense" / "depth" / "pano_000.jpg.npy", depth)
    (dense / "dense" / "report.json").write_text(json.dumps({"points": 5}))
    write_ply(dense / "dense" / "points.ply", np.random.default_rng(0).normal(size=(50, 3)),
              np.full((50, 3), 200, np.uint8))
    assert 'src="data:image/jpeg;base64,' in report_html(dense)
    data = gather(dense)
    assert data["points"]["source"] == "dense" and data["points"]["total"] == 50
    assert gather(dense, points="sparse")["points"]["source"] == "sparse"


def test_ply_reader_takes_float_and_double_files(tmp_path):
    xyz = np.random.default_rng(2).normal(size=(7, 3))
    rgb = np.arange(21, dtype=np.uint8).reshape(7, 3)
    write_ply(tmp_path / "a.ply", xyz, rgb)
    got_xyz, got_rgb = read_ply(tmp_path / "a.ply")
    assert np.allclose(got_xyz, xyz, atol=1e-6) and (got_rgb == rgb).all()
    fields = [(c, "<f8") for c in ("x", "y", "z", "nx", "ny", "nz")] + [(c, "u1") for c in ("red", "green", "blue")]
    vertex = np.zeros(7, fields)
    for k, c in enumerate("xyz"):
        vertex[c] = xyz[:, k]
    for k, c in enumerate(("red", "green", "blue")):
        vertex[c] = rgb[:, k]
    header = "ply\nformat binary_little_endian 1.0\ncomment Created by Open3D\nelement vertex 7\n" + "".join(
        f"property {'double' if t == '<f8' else 'uchar'} {n}\n" for n, t in fields) + "end_header\n"
    (tmp_path / "b.ply").write_bytes(header.encode() + vertex.tobytes())
    got_xyz, got_rgb = read_ply(tmp_path / "b.ply")
    assert np.allclose(got_xyz, xyz, atol=1e-6) and (got_rgb == rgb).all()


def test_view_on_a_folder_that_is_not_a_reconstruction_is_one_line(tmp_path, capsys, out):
    cases = {(str(tmp_path),): "not a reconstruction", (str(tmp_path / "missing"),): "no such folder",
             (str(out), "--points", "dense"): "no dense cloud", (str(out), "--max-points", "0"): "at least 1"}
    for argv, text in cases.items():
        assert main(["view", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("edm-sfm: error: ") and err.count("\n") == 1 and text in err, err
    (tmp_path / "report.json").write_text(json.dumps({"no_model_reason": "2 panoramas only"}))
    assert main(["view", str(tmp_path)]) == 2
    assert "has no model (2 panoramas only)" in capsys.readouterr().err


def test_view_writes_the_page_and_the_report(out, capsys):
    (out / "report.html").unlink()
    assert main(["view", str(out), "--max-points", "300"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("300 points, ") and (out / "report.html").is_file()
    assert "300 points" in (out / "viewer" / "data.js").read_text()


def test_the_server_answers_on_localhost_only(out):
    write_viewer(out)
    server = make_server(out, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        host, port = server.server_address[:2]
        assert host == "127.0.0.1"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/viewer/index.html", timeout=10) as response:
            assert response.status == 200 and b"data.js" in response.read()
    finally:
        server.shutdown()
        server.server_close()


def test_the_wheel_would_ship_the_scripts():
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    patterns = package_data["edm_sfm.viewer"]
    static = sorted(p.name for p in (ROOT / "edm_sfm" / "viewer" / "static").iterdir())
    assert set(SCRIPTS) <= set(static)
    assert all(any(fnmatch.fnmatch(f"static/{name}", pattern) for pattern in patterns) for name in static)
