"""The viewer's frame source: :class:`npr_mi.frame.FrameRenderer` with the AOVs of recent cameras kept.

A change in the panel (a style, a parameter, the light, the background) keeps the camera, so
the field need not be marched again: :class:`ViewFrames` keeps the AOV maps of the last few
cameras (all of the field's AOVs, marched together once per camera) and re-shades them.  The
frames are the ones ``FrameRenderer`` draws, pixel for pixel: the same AOVs of the same camera
go through the same shading and lines.
"""
from __future__ import annotations

from collections import OrderedDict

from ..frame import FrameRenderer

#: Cameras whose AOVs are kept (a few browsers at once).
KEEP = 4


def camera_key(camera) -> tuple:
    """What makes two cameras draw the same pixels: pose, size and intrinsics."""
    return (camera.c2w.tobytes(), camera.width, camera.height, camera.fov_x, camera.fy, camera.cx, camera.cy)


class ViewFrames(FrameRenderer):
    """A :class:`~npr_mi.frame.FrameRenderer` that marches each camera once.

    Parameters
    ----------
    field : npr_mi.field.Field
        The field.
    **kw
        Passed to :class:`~npr_mi.frame.FrameRenderer`.
    """

    def __init__(self, field, **kw):
        super().__init__(field, **kw)
        from ..field.march import AOVS

        self._all = tuple(a for a in AOVS if a != "roughness" or self.has_roughness)
        self._kept: OrderedDict = OrderedDict()
        self.marches = 0

    def aovs(self, camera, names) -> dict:
        """The AOV maps ``names`` of ``camera``, marched (all of them at once) on a new camera only."""
        names = tuple(names)
        if not names:
            return {}
        key = camera_key(camera)
        got = self._kept.get(key)
        if got is None or any(n not in got for n in names):
            ask = tuple(dict.fromkeys(self._all + names))
            got = super().aovs(camera, ask)
            self.marches += 1
            self._kept[key] = got
            while len(self._kept) > KEEP:
                self._kept.popitem(last=False)
        self._kept.move_to_end(key)
        return {n: got[n] for n in names}
