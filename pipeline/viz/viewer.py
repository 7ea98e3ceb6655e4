"""``wandcal view``: a recording opened in the rerun viewer bundled with rerun-sdk, or served to a
browser (``--web``, on this machine only unless ``--bind``)."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["LOOPBACK", "has_display", "run_view", "viewer_command", "web_viewer_url"]

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
"""Where ``wandcal view --web`` serves unless ``--bind`` says otherwise: this machine only (rerun's
own default, 0.0.0.0, would open the recording to the whole network)."""
WEB_VIEWER_PORT, GRPC_PORT = 9090, 9876
"""rerun's ports for the web viewer (HTTP) and for the recording (gRPC)."""


def viewer_command(path, web: bool = False, bind: str | None = None) -> list[str]:
    """The command line that opens ``path`` in the rerun viewer bundled with rerun-sdk.

    The ``rerun`` executable beside the running Python (a virtual environment's ``bin``) is
    preferred, then one on ``PATH``, then ``python -m rerun``. ``web`` adds ``--web-viewer``
    (serves the web viewer over HTTP; for machines without a display) on ``bind``, by default
    :data:`LOOPBACK`.
    """
    exe = Path(sys.executable).with_name("rerun.exe" if os.name == "nt" else "rerun")
    if exe.exists():
        cmd = [str(exe)]
    elif shutil.which("rerun"):
        cmd = [shutil.which("rerun")]
    else:
        cmd = [sys.executable, "-m", "rerun"]
    if web:
        cmd += ["--bind", bind or LOOPBACK, "--web-viewer"]
    return cmd + [str(path)]


def web_viewer_url(bind: str | None = None) -> str:
    """The address to open in a browser for ``wandcal view --web [--bind ADDR]``: the web viewer,
    told where the recording is served. An all-interfaces bind (``0.0.0.0``, ``::``) is shown as
    this machine's name, the address another machine would use."""
    import socket
    from urllib.parse import quote

    host = bind or LOOPBACK
    if host in ("0.0.0.0", "::", ""):
        host = socket.gethostname()
    if ":" in host:  # an IPv6 address
        host = f"[{host}]"
    grpc = quote(f"rerun+http://{host}:{GRPC_PORT}/proxy", safe="")
    return f"http://{host}:{WEB_VIEWER_PORT}/?url={grpc}"


def has_display(environ=None) -> bool:
    """Whether a native window can open: on Linux and the BSDs an X11 or Wayland display must be
    set (``DISPLAY`` / ``WAYLAND_DISPLAY``); elsewhere (macOS, Windows) there is one."""
    environ = os.environ if environ is None else environ
    if not sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return True
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def run_view(path, web: bool = False, bind: str | None = None) -> int:
    """Open a recording in the rerun viewer (``web``: serve the web viewer) and wait for it.

    Returns
    -------
    int
        The viewer's exit status.

    Raises
    ------
    ValueError
        If ``path`` is not an existing file, ``bind`` without ``web``, or no display for the
        native viewer (the message suggests ``--web``).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such recording file")
    if bind is not None and not web:
        raise ValueError("--bind is for the web viewer: give --web too")
    if not web and not has_display():
        raise ValueError(f"no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY are unset): serve it to a "
                         f"browser instead with: wandcal view {path} --web")
    cmd = viewer_command(path, web, bind)
    log.info("running %s", " ".join(cmd))
    if web:
        where = "this machine only (--bind ADDR to serve another interface)" if bind is None else f"{bind}"
        print(f"serving {path} on {where}: open {web_viewer_url(bind)} in a browser (Ctrl-C stops)", flush=True)
    return subprocess.call(cmd)
