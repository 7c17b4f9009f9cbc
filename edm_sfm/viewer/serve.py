"""A folder over HTTP on 127.0.0.1 only (Python's own ``http.server``): for browsers that restrict pages opened
from disk; the page itself needs no server."""

from __future__ import annotations

import functools
import logging
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

log = logging.getLogger(__name__)


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # requests to the debug log, not stderr
        log.debug("%s " + format, self.address_string(), *args)


def make_server(folder: str | Path, port: int = 8000) -> ThreadingHTTPServer:
    """A server of ``folder`` bound to 127.0.0.1:``port`` (0: any free port; the bound one is
    ``server.server_address[1]``). Call ``serve_forever()``; ``shutdown()`` from another thread stops it."""
    handler = functools.partial(_QuietHandler, directory=str(Path(folder).resolve()))
    return ThreadingHTTPServer(("127.0.0.1", port), handler)


def serve(folder: str | Path, port: int = 8000, page: str = "viewer/index.html") -> None:
    """Serve ``folder`` until Ctrl-C, printing the address of ``page``."""
    with make_server(folder, port) as server:
        print(f"serving {folder} at http://127.0.0.1:{server.server_address[1]}/{page} (Ctrl-C stops)", flush=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
