"""The interactive web viewer: ``toolkit view`` and :func:`show` (built on viser).

:class:`~toolkit.viewer.app.Viewer` is the server and its page; :mod:`toolkit.viewer.scene` is
what it draws, as arrays; :mod:`toolkit.viewer.results` reads a results folder.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

from ..errors import InputError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
_SHOWN: dict[str, Any] = {}  # show()'s viewer, kept for the next call


def check_port(host: str, port: int) -> None:
    """Raise InputError unless ``port`` can be bound on ``host`` (viser itself would move on to
    the next free port; a viewer must be where its URL says)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise InputError(f"--host {host}: not an address of this machine ({e.strerror})") from None
    fam, _, _, _, addr = infos[0]
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will: TIME_WAIT is free
        try:
            s.bind(addr)
        except PermissionError:
            raise InputError(f"--port {port}: not allowed to listen there (ports below 1024 need root)") from None
        except OSError as e:
            raise InputError(f"--port {port}: {host}:{port} is in use or cannot be bound ({e.strerror}); "
                             "choose another with --port") from None


def target_of(arg: str | None, scale: float | None = None):
    """What ``toolkit view ARG`` shows: None, an object name or file, a result file's Scene, or a
    ResultsFolder.  Raises InputError (naming ARG) for anything else."""
    from .results import ResultsFolder
    from .scene import load_result_file

    if arg is None:
        return None
    p = Path(arg)
    if p.is_dir():
        return ResultsFolder(p)
    if p.suffix.lower() == ".json":
        return load_result_file(p)
    from ..objects import load_object

    load_object(arg, scale=scale)  # fails here, with its own message, for a bad name or file
    return arg


def serve(target: Any = None, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, robot: bool = True, log=None,
          scale: float | None = None):
    """Start a viewer (returns it running; :meth:`~toolkit.viewer.app.Viewer.close` stops it);
    ``scale``: of an object file given as ``target``."""
    from .app import Viewer

    check_port(host, port)
    return Viewer(host, port, target, robot=robot, log=log, scale=scale)


def show(result=None, port: int | None = None, height: int = 600):
    """Show a :class:`~toolkit.result.GraspResult` in the viewer, started on first use on a free
    local port and kept for later calls.  In a notebook this returns the page to embed (an IPython
    IFrame); elsewhere the viewer (its ``url`` to open)."""
    from .scene import result_mesh, scene_of_result

    v = _SHOWN.get("viewer")
    if v is None:
        v = _SHOWN["viewer"] = serve(None, DEFAULT_HOST, port if port is not None else _free_port())
    if result is not None:
        v.show(scene_of_result(result, result_mesh(result)))
    try:
        from IPython import get_ipython
        from IPython.display import IFrame
    except ImportError:
        return v
    shell = get_ipython()
    if shell is None or not hasattr(shell, "kernel"):  # not a notebook's kernel
        return v
    return IFrame(v.url, width="100%", height=height)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((DEFAULT_HOST, 0))
        return int(s.getsockname()[1])


__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "check_port", "serve", "show", "target_of"]
