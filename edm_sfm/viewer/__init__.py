"""Looking at a reconstruction: a self-contained WebGL page (``edm-sfm view``) and ``report.html``.

:mod:`.data` gathers a ``reconstruct`` output folder into JSON-able data, :mod:`.page` writes
``OUT/viewer/index.html`` with its data and scripts (everything local, it opens from disk), :mod:`.report`
writes ``OUT/report.html`` (inline SVG plots) and :mod:`.serve` serves a folder on 127.0.0.1.
"""

DEFAULT_MAX_POINTS = 200_000  # points the page shows at most (4 MB of data.js), meant for a laptop's GPU
POINT_SOURCES = ("auto", "sparse", "dense")  # auto: the dense cloud when there is one
