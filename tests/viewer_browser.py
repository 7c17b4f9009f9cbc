"""Headless Chromium for the viewer's tests: a page's DOM after its scripts ran, its console errors, a screenshot.

WebGL runs on SwiftShader (software, no GPU needed). No ``--allow-file-access-from-files``: a page from disk is
held to what a double-clicked file gets in Chrome. As a script, for the README's picture::

    python tests/viewer_browser.py OUT/viewer/index.html [--hash pano=NAME] [--screenshot PNG] [--size 1200x800]
        [--colours 256]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars",
         "--mute-audio", "--no-first-run", "--enable-logging=stderr", "--v=0")
ERRORS = ("Uncaught", "Failed to load", "SecurityError", "CORS", "Not allowed to load")  # in a console line


def chromium() -> str | None:
    """The first Chromium (or Chrome) binary on PATH, or None."""
    return next((path for path in map(shutil.which, NAMES) if path), None)


def run(url: str, *flags: str, budget_ms: int = 10_000, timeout: float = 60) -> subprocess.CompletedProcess:
    """Chromium on ``url`` with :data:`FLAGS` and ``flags``, in a fresh profile; the page gets ``budget_ms`` of
    virtual time (timers and loads run fast forward) before Chromium dumps or shoots it and quits."""
    binary = chromium()
    if binary is None:
        raise FileNotFoundError("no chromium binary on PATH")
    with tempfile.TemporaryDirectory(prefix="edm-chromium-") as profile:
        return subprocess.run([binary, *FLAGS, f"--user-data-dir={profile}", f"--virtual-time-budget={budget_ms}",
                               *flags, url], capture_output=True, text=True, timeout=timeout)


class _Body(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.data: dict[str, str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "body" and self.data is None:
            self.data = {k[5:]: v or "" for k, v in attrs if k.startswith("data-")}


def body_data(dom: str) -> dict[str, str]:
    """The ``data-*`` attributes of the page's <body> (``document.body.dataset``), without the ``data-``."""
    parser = _Body()
    parser.feed(dom)
    return parser.data or {}


def console_errors(log: str) -> list[str]:
    """The console lines of Chromium's log (stderr) that report a script error or a blocked load."""
    return [line for line in log.splitlines() if ":CONSOLE" in line and any(e in line for e in ERRORS)]


def load(url: str, *flags: str) -> tuple[dict[str, str], list[str]]:
    """(the <body>'s dataset, the console errors) of ``url`` once its scripts ran."""
    result = run(url, "--dump-dom", *flags)
    return body_data(result.stdout), console_errors(result.stderr)


def screenshot(url: str, path: str | Path, size: tuple[int, int] = (1200, 800)) -> Path:
    """A PNG of ``url`` at a ``size`` (width, height) window; returns its path."""
    path = Path(path).resolve()
    result = run(url, f"--screenshot={path}", f"--window-size={size[0]},{size[1]}")
    if not path.is_file():
        raise RuntimeError(f"chromium wrote no screenshot: {result.stderr[-2000:]}")
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("page", type=Path)
    parser.add_argument("--hash", default="", help="the URL's fragment, e.g. pano=pano_003.jpg")
    parser.add_argument("--screenshot", type=Path)
    parser.add_argument("--size", default="1200x800")
    parser.add_argument("--colours", type=int, help="save the screenshot with a palette of this many (smaller)")
    args = parser.parse_args()
    url = args.page.resolve().as_uri() + (f"#{args.hash}" if args.hash else "")
    data, errors = load(url)
    print(data, *errors, sep="\n")
    if args.screenshot:
        width, height = (int(v) for v in args.size.split("x"))
        path = screenshot(url, args.screenshot, (width, height))
        if args.colours:
            from PIL import Image

            with Image.open(path) as image:
                palette = image.convert("RGB").quantize(args.colours, Image.Quantize.MEDIANCUT,
                                                        dither=Image.Dither.NONE)
            palette.save(path, optimize=True)
        print(path, path.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
