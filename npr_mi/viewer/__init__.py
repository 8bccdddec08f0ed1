"""``npr-mi view``: a live web viewer of a fitted field (viser), styled with npr-mi's frame path.

Open the printed address in a browser: orbit the camera (drag), zoom (scroll); the
server draws the npr-mi frame of the browser's camera and sends it as the
background image (low resolution while the camera moves, full resolution when it
stops).  The panel holds every style, each style's parameters (generated from its
parameter class with the class's own ranges and defaults), the light, silhouettes
and creases with their parameters, line weights and style, the background, the
views of the dataset and of ``npr-mi render``'s orbit to jump to, and buttons to
save the current view as a PNG, record an orbit video and show the ``npr-mi
render`` command line of the settings.

Modules: :mod:`~npr_mi.viewer.camera` (viser ⇄ npr-mi cameras),
:mod:`~npr_mi.viewer.controls` (control specs from the parameter classes, the
settings and their command line), :mod:`~npr_mi.viewer.gui` (the panel),
:mod:`~npr_mi.viewer.server` (the server, per-browser frames, actions).
"""
from __future__ import annotations

from .camera import camera_from_viser, snap, viser_pose
from .controls import ParamSpec, ViewSettings, param_specs


def serve(*args, **kw):
    """Run the viewer until interrupted (see :func:`npr_mi.viewer.server.serve`)."""
    from .server import serve as _serve

    return _serve(*args, **kw)


def check_port_free(host: str, port: int) -> None:
    """``OSError`` when ``host:port`` cannot be listened on (see :func:`npr_mi.viewer.server.check_port_free`)."""
    from .server import check_port_free as _check

    return _check(host, port)


__all__ = ["ParamSpec", "ViewSettings", "camera_from_viser", "check_port_free", "param_specs", "serve", "snap",
           "viser_pose"]
