"""The live viewer: a viser server that draws npr-mi frames for each browser's camera.

Every connected browser gets its own camera and render thread; the control panel
is shared.  A camera that moves gets a quick low-resolution frame (JPEG), and
the full-resolution frame (PNG, lossless: the pixels ``npr-mi render`` writes)
once it has been still for :data:`SETTLE_S`; a control change redraws at full
resolution directly, re-shading the AOVs of the camera
(:class:`~npr_mi.viewer.frames.ViewFrames`, a :class:`npr_mi.frame.FrameRenderer`
that marches each camera once).  Its kernels take camera, parameters and light
as opaque values, so dragging a slider compiles nothing after the first frame of
a style.  One frame is
drawn at a time (the CPU is the renderer); a request that arrives meanwhile
replaces the older one.  Any error — a value the parameter classes refuse, a
failed frame — is shown in the panel and the server goes on.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from ..frame import srgb_encoded
from ..images import to_uint8, write_png
from .camera import camera_from_viser, snap, viser_pose
from .frames import ViewFrames

#: Seconds a camera must stay still before the full-resolution frame is drawn.
SETTLE_S = 0.15
#: Resolution divisor of the frames drawn while the camera moves.
MOVING_DIVISOR = 4
#: Frame rate of a recorded orbit video (its frame count is a control).
ORBIT_FPS = 12.0


def _fit_res(width: int, height: int, max_res: int) -> tuple[int, int]:
    """``(w, h)`` scaled down so that the longer side is at most ``max_res``."""
    s = min(1.0, max_res / max(width, height))
    return max(1, round(width * s)), max(1, round(height * s))


class ClientView:
    """The frames of one browser: its camera, pending requests, last full frame."""

    def __init__(self, viewer: "Viewer", client):
        self.viewer, self.client = viewer, client
        self.reference = None        # (name, Camera): the view jumped to, for snapping
        self.last_move = 0.0
        self.need_low = self.need_full = False
        self.last = None             # (image float32, settings, Camera) of the last full frame
        self.wake = threading.Event()
        self.alive = True
        self.thread = threading.Thread(target=self._loop, name=f"npr-mi view client {client.client_id}", daemon=True)
        self.thread.start()

    def camera(self, full: bool):
        """The npr-mi camera of the browser at full (or moving) resolution, snapped to a jumped-to view."""
        c = self.client.camera
        w, h = _fit_res(c.image_width, c.image_height, self.viewer.max_res)
        if not full:
            w, h = max(8, w // MOVING_DIVISOR), max(8, h // MOVING_DIVISOR)
        cam = camera_from_viser(c.position, c.wxyz, c.fov, w, h)
        if self.reference is not None:
            cam = snap(cam, self.reference[1])
        return cam

    def moved(self):
        """The browser's camera changed: a low-resolution frame now if it is moving, the full one once still."""
        now = time.monotonic()
        self.need_low = self.last_move > 0.0 and now - self.last_move < 1.0
        self.need_full = True
        self.last_move = now
        self.wake.set()

    def redraw(self):
        """The settings changed: draw the full frame."""
        self.need_full = True
        self.wake.set()

    def _loop(self):
        while self.alive:
            self.wake.wait(0.05)
            self.wake.clear()
            if not self.alive:
                return
            if self.need_low:
                self.need_low = False
                self._draw(full=False)
            elif self.need_full and time.monotonic() - self.last_move >= SETTLE_S:
                self.need_full = False
                self._draw(full=True)

    def _draw(self, full: bool):
        v = self.viewer
        try:
            settings = v.settings()
            if settings is None:
                return
            cam = self.camera(full)
            t0 = time.perf_counter()
            img = v.render(cam, settings)
            ms = 1e3 * (time.perf_counter() - t0)
            u8 = to_uint8(img, srgb=srgb_encoded(settings.style))
            if full:
                self.client.scene.set_background_image(u8, format="png")
                self.last = (img, settings, cam)
                v.frames_drawn += 1
                v.say(f"{settings.style} · {cam.width}×{cam.height} · {ms:.0f} ms · frame {v.frames_drawn}")
                v.show_command(self)
            else:
                self.client.scene.set_background_image(u8, format="jpeg", jpeg_quality=80)
        except Exception as e:  # a failed frame is shown, never fatal
            v.say(f"**error:** {_one_line(e)}")

    def stop(self):
        """End the render thread (the browser left)."""
        self.alive = False
        self.wake.set()


def _one_line(e: BaseException) -> str:
    lines = [ln for ln in str(e).splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


class Viewer:
    """A live viewer of a fitted field.

    Parameters
    ----------
    fit : path
        The field file (``npr-mi fit``'s output).
    dataset : path, optional
        A dataset folder: its test cameras become views to jump to.
    host : str
        Address to listen on.
    port : int
        Port (0: any free port; :attr:`port` says which).
    max_res : int
        Longest side of the full-resolution frame in pixels (the browser scales
        it to the canvas).
    out : path
        Folder of saved PNGs and videos.
    verbose : bool
        Print viser's banner.
    """

    def __init__(self, fit, dataset=None, host: str = "127.0.0.1", port: int = 8080, max_res: int = 512,
                 out="view", verbose: bool = False):
        import viser

        from ..field.io import load_field
        from ..shading.lights import fitted_light
        from ..stylize import STYLES

        self.fit, self.dataset = str(fit), (str(dataset) if dataset is not None else None)
        self.max_res, self.out = int(max_res), Path(out)
        self.field = load_field(fit)
        self.renderer = ViewFrames(self.field)
        self.lock = threading.Lock()
        self.frames_drawn = 0
        self.saved = 0
        self.views = self._views()
        meta = self.field.meta or {}
        try:
            fitted_light(meta)
            fitted = True
        except (ValueError, TypeError, KeyError):
            fitted = False
        styles = [s for s in STYLES if s != "rgb" or "fit_config" in meta]
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()) if not verbose else contextlib.nullcontext():
            self.server = viser.ViserServer(host=host, port=port, label="npr-mi", verbose=verbose)
        self.port = self.server.get_port()
        try:
            if port and self.port != port:
                raise OSError(f"port {port}: already in use")
            self.server.scene.set_up_direction("+y")  # npr-mi scenes are y-up
            self.server.gui.configure_theme(control_layout="fixed", control_width="medium", show_share_button=False,
                                            show_logo=False)
            from .gui import Controls

            self.controls = Controls(self.server.gui, styles, fitted, list(self.views), self._changed)
            self.controls.goto.on_click(lambda e: self.goto(e.client, self.controls.view.value))
            self.controls.save.on_click(lambda e: self._safely(self.save_png, e.client))
            self.controls.record.on_click(lambda e: threading.Thread(
                target=self._safely, args=(self.record_orbit, e.client), daemon=True).start())
            self.clients: dict[int, ClientView] = {}
            self.server.on_client_connect(self._connect)
            self.server.on_client_disconnect(self._disconnect)
            self._settings_error = None
            self.controls.say("ready")
        except BaseException:
            self.server.stop()
            raise

    # ------------------------------------------------------------ set-up ---
    def _views(self) -> dict:
        """``{name: Camera}`` to jump to: the dataset's test cameras, then the 8 orbit views of ``render``."""
        from ..stylize import dataset_orbit, dataset_views, orbit_views

        views = {}
        if self.dataset is not None:
            for i, c in enumerate(dataset_views(self.dataset, None)):
                views[f"test {i}"] = c
        ds = self.dataset or (self.field.meta or {}).get("dataset")
        orbit = None
        try:
            orbit = dataset_orbit(ds, 8, None) if ds else None
        except ValueError:
            orbit = None
        for k, c in enumerate(orbit or orbit_views(self.field, 8, 256)):
            views[f"orbit {k}"] = c
        return views

    def _connect(self, client):
        cv = ClientView(self, client)
        self.clients[client.client_id] = cv
        client.camera.on_update(lambda _cam: cv.moved())
        self.goto(client, next(iter(self.views)))
        cv.redraw()

    def _disconnect(self, client):
        cv = self.clients.pop(client.client_id, None)
        if cv is not None:
            cv.stop()

    def _centre(self):
        return 0.5 * (np.asarray(self.field.bbox_min, np.float64) + np.asarray(self.field.bbox_max, np.float64))

    # ----------------------------------------------------------- frames ---
    def settings(self):
        """The controls' settings, or None (the error is shown) when a value is refused."""
        try:
            s = self.controls.settings()
        except ValueError as e:
            self.say(f"**error:** {_one_line(e)}")
            return None
        return s

    def render(self, camera, settings) -> np.ndarray:
        """One frame of ``settings`` for ``camera`` (linear RGB, (H, W, 3) float32)."""
        with self.lock:
            self.renderer.background = tuple(settings.background)
            return self.renderer.render(camera, **settings.render_args())

    def _changed(self):
        for cv in list(self.clients.values()):
            cv.redraw()

    def say(self, text: str):
        self.controls.say(text)

    def _safely(self, fn, *args):
        try:
            fn(*args)
        except Exception as e:
            self.say(f"**error:** {_one_line(e)}")

    # ---------------------------------------------------------- actions ---
    def goto(self, client, name: str):
        """Put ``client``'s camera on the view ``name`` (a key of :attr:`views`)."""
        if client is None or name not in self.views:
            return
        cv = self.clients.get(client.client_id)
        cam = self.views[name]
        pose = viser_pose(cam, self._centre())
        if cv is not None:
            cv.reference = (name, cam)
        with client.atomic():
            client.camera.fov = pose["fov"]
            client.camera.position = pose["position"]
            client.camera.look_at = pose["look_at"]
            client.camera.up_direction = pose["up_direction"]

    def command(self, cv: ClientView) -> str:
        """The ``npr-mi render`` command line of the current settings and ``cv``'s view."""
        if cv.last is None:
            return ""
        _, settings, cam = cv.last
        name, ref = cv.reference if cv.reference is not None else (None, None)
        if ref is not None and snap(cam, ref) is not cam:
            kind, idx = name.split()
            views = "test" if kind == "test" else "orbit:8"
            note = f"  # view {name}: {settings.style}_{int(idx):03d}.png"
            return settings.command(self.fit, views, self.dataset, res=cam.width) + note
        return settings.command(self.fit, "orbit:8", self.dataset, res=cam.width) + \
            "  # a free camera: render draws the 8 orbit views"

    def show_command(self, cv: ClientView):
        self.controls.command.value = self.command(cv)

    def save_png(self, client) -> Path:
        """Write ``client``'s last full frame as ``render`` writes it (``view_NNN.png`` in :attr:`out`)."""
        cv = self.clients.get(client.client_id) if client is not None else None
        if cv is None or cv.last is None:
            raise ValueError("save: no frame drawn yet")
        img, settings, _ = cv.last
        self.out.mkdir(parents=True, exist_ok=True)
        while (self.out / f"view_{self.saved:03d}.png").exists():
            self.saved += 1
        path = write_png(self.out / f"view_{self.saved:03d}.png", img, srgb=srgb_encoded(settings.style))
        self.say(f"saved {path}")
        client.send_file_download(path.name, path.read_bytes())
        return path

    def record_orbit(self, client) -> Path:
        """Render an orbit around ``client``'s look-at point as an MP4 (``orbit_NNN.mp4`` in :attr:`out`).

        The camera turns about the browser's up direction through its look-at point, in as many
        steps as the ``video frames`` control says, at the current settings and full resolution.
        """
        from ..data.cameras import Camera
        from ..video import write_video

        cv = self.clients.get(client.client_id) if client is not None else None
        settings = self.settings()
        if cv is None or settings is None:
            raise ValueError("record: no camera or no valid settings")
        base = cv.camera(full=True)
        centre = np.asarray(client.camera.look_at, np.float64)
        up = np.asarray(client.camera.up_direction, np.float64)
        up = up / (np.linalg.norm(up) or 1.0)
        frames = []
        n_frames = int(self.controls.video_frames.value)
        for k in range(n_frames):
            a = 2 * np.pi * k / n_frames
            K = np.array([[0, -up[2], up[1]], [up[2], 0, -up[0]], [-up[1], up[0], 0]])
            R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K  # Rodrigues: rotation about up
            c2w = np.eye(4)
            c2w[:3, :3] = R @ base.c2w[:3, :3]
            c2w[:3, 3] = centre + R @ (base.c2w[:3, 3] - centre)
            cam = Camera(c2w, base.width, base.height, base.fov_x)
            frames.append(to_uint8(self.render(cam, settings), srgb=srgb_encoded(settings.style)))
            self.say(f"recording orbit: frame {k + 1}/{n_frames}")
        self.out.mkdir(parents=True, exist_ok=True)
        n = 0
        while (self.out / f"orbit_{n:03d}.mp4").exists():
            n += 1
        path = write_video(self.out / f"orbit_{n:03d}.mp4", frames, fps=ORBIT_FPS)
        self.say(f"saved {path}")
        return path

    def stop(self):
        for cv in list(self.clients.values()):
            cv.stop()
        self.server.stop()


def check_port_free(host: str, port: int) -> None:
    """``OSError`` when ``host:port`` cannot be listened on (viser would silently take the next port)."""
    import socket

    if port == 0:
        return
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))


def serve(fit, dataset=None, host: str = "127.0.0.1", port: int = 8080, max_res: int = 512, out="view",
          ready=None) -> None:
    """Run the viewer until interrupted (the ``npr-mi view`` verb).

    Prints the address to open; ``ready(viewer)``, when given, is called once it listens.
    """
    viewer = Viewer(fit, dataset, host=host, port=port, max_res=max_res, out=out)
    try:
        print(f"npr-mi view: http://{host if host not in ('0.0.0.0', '::') else 'localhost'}:{viewer.port}",
              flush=True)
        if ready is not None:
            ready(viewer)
        while True:
            time.sleep(3600)
    finally:
        viewer.stop()
