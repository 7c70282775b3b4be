"""Stereo frame sources opened by URL, always handing the loop the newest frame.

    sim                   the live synthetic stack (sim.live); `sim?seed=3` picks another scene
    zed:/dev/video0       a ZED 2i as a UVC camera: side-by-side frame at a ZED mode, split into two eyes
    v4l2:/dev/video0      any side-by-side stereo UVC camera
    video:stack.mp4       a side-by-side video file, paced at its own fps like a camera (`?realtime=0`: every frame)
    dir:frames/           image pairs: left/ + right/ folders, *_left.* + *_right.* files, or side-by-side images

A live camera keeps delivering frames whether or not they are read, and its driver queues several
(V4L2 keeps 4 by default), so acting on the queue head would mean acting on the past. Live sources are
read by a grab thread that keeps only the newest frame (and the driver buffer is set to one); frames that
were overwritten unread are counted as superseded. Files, folders and the synthetic stack are read on
demand, so the frame handed over is made at the moment it is asked for.

A source that fails (a read error, a live read slower than `read_timeout_s`, an unplugged camera) is
closed and reopened with exponential backoff; every failure and reopen is counted and logged. An
on-demand read that is slow (the sim re-rendering the stack after a pick) is counted, and its frame used.

    with open_capture("sim", config.source) as cap:
        frame = cap.next_frame(timeout_s=2.0)     # StereoFrame(left, right, t_capture, seq, truth)
        age_s = time.monotonic() - frame.t_capture
"""

from __future__ import annotations

import inspect
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

import cv2
import numpy as np

from edge_runtime.config import SourceConfig
from edge_runtime.errors import ColdpickError

log = logging.getLogger("coldpick.capture")

# ZED 2i UVC side-by-side modes (both eyes): width x height -> name.
ZED_MODES = {(4416, 1242): "2K", (3840, 1080): "HD1080", (2560, 720): "HD720", (1344, 376): "VGA"}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm"}


class SourceError(ColdpickError):
    """A frame source cannot be opened or read (bad URL, missing device or file, wrong resolution)."""


class SourceEnded(Exception):
    """A finite source (a file, a folder) has no more frames."""


class FrameTimeout(Exception):
    """No new frame arrived in time; the source is being retried in the background."""


@dataclass(frozen=True)
class StereoFrame:
    """One stereo pair: left, right (H, W, 3) uint8 BGR; t_capture monotonic seconds; truth from the sim."""

    left: np.ndarray
    right: np.ndarray
    t_capture: float
    seq: int
    truth: Any = None


@dataclass
class CaptureStats:
    """Counters of one capture; all of them are reported by the loop."""

    frames: int = 0
    superseded: int = 0
    stale: int = 0
    read_failures: int = 0
    open_failures: int = 0
    reopens: int = 0
    slow_reads: int = 0  # on-demand reads slower than read_timeout_s (used: the frame is fresh)
    last_error: str = ""

    def as_dict(self) -> dict[str, Any]:
        """The counters as a JSON-able dict."""
        return dict(self.__dict__)


class Backend:
    """One kind of camera. `read()` returns (left, right, t_capture, truth) or raises SourceError/SourceEnded."""

    live = False  # frames arrive whether read or not, so a grab thread must drain them

    def open(self) -> None:
        """Acquire the device or file."""

    def read(self) -> tuple[np.ndarray, np.ndarray, float, Any]:
        """The next stereo pair."""
        raise NotImplementedError

    def eye_size(self) -> tuple[int, int] | None:
        """(W, H) of each eye once open, when the source knows it before its first frame; None otherwise."""
        return None

    def close(self) -> None:
        """Release the device or file; safe to call twice."""


def split_side_by_side(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, 2W, 3) side-by-side -> left (H, W, 3), right (H, W, 3): views of the frame, no copy.

    Every stage takes strided views (OpenCV and numpy alike); copying the two eyes out cost 0.3 ms a frame.
    A stage that draws on an eye must copy it first (the console does).
    """
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    h, w = frame.shape[:2]
    if w % 2:
        raise SourceError(f"side-by-side frame of odd width {w}: not a stereo pair")
    half = w // 2
    return frame[:, :half], frame[:, half:]


class UvcBackend(Backend):
    """A side-by-side stereo UVC camera through V4L2 (`zed:` checks the size is a ZED 2i mode)."""

    live = True

    def __init__(self, device: str, width: int, height: int, fps: float, zed: bool):
        self.device, self.width, self.height, self.fps, self.zed = device, width, height, fps, zed
        self._cap: cv2.VideoCapture | None = None
        if zed and (width, height) not in ZED_MODES:
            modes = ", ".join(f"{w}x{h} ({n})" for (w, h), n in ZED_MODES.items())
            raise SourceError(f"zed:{device}: {width}x{height} is not a ZED 2i side-by-side mode; use one of {modes}")

    def open(self) -> None:
        """Open the device, ask for the size and fps, and keep the driver queue at one frame."""
        if self.device.startswith("/dev/") and not Path(self.device).exists():
            raise SourceError(f"no camera at {self.device} (is it plugged in? `ls /dev/video*` lists the cameras)")
        index: Any = int(self.device[len("/dev/video"):]) if self.device.startswith("/dev/video") and \
            self.device[len("/dev/video"):].isdigit() else self.device
        cap = cv2.VideoCapture(index, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise SourceError(f"cannot open camera {self.device} (is it plugged in, and may this user read it?)")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if got != (self.width, self.height):
            cap.release()
            raise SourceError(f"camera {self.device} gives {got[0]}x{got[1]}, asked for {self.width}x{self.height}")
        self._cap = cap

    def eye_size(self) -> tuple[int, int]:
        """Half the side-by-side frame's width (open checked the camera gives the size asked for)."""
        return self.width // 2, self.height

    def read(self) -> tuple[np.ndarray, np.ndarray, float, Any]:
        """Block for the next frame from the driver and split it."""
        assert self._cap is not None, "read before open"
        ok, frame = self._cap.read()
        t = time.monotonic()
        if not ok or frame is None:
            raise SourceError(f"camera {self.device}: read failed")
        left, right = split_side_by_side(frame)
        return left, right, t, None

    def close(self) -> None:
        """Release the device."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class VideoBackend(Backend):
    """A side-by-side video file; with `realtime` it behaves like a camera running at the file's fps."""

    def __init__(self, path: str, realtime: bool, loop: bool):
        self.path, self.loop = path, loop
        self.live = realtime
        self._cap: cv2.VideoCapture | None = None
        self._t0 = 0.0
        self._n = 0
        self._period_s = 0.0

    def open(self) -> None:
        """Open the file and restart its clock."""
        if not Path(self.path).is_file():
            raise SourceError(f"video:{self.path}: no such file")
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            raise SourceError(f"video:{self.path}: OpenCV cannot decode it")
        fps = cap.get(cv2.CAP_PROP_FPS)
        self._period_s = 1.0 / fps if fps and fps > 0 else 1.0 / 30
        self._cap, self._t0, self._n = cap, time.monotonic(), 0

    def read(self) -> tuple[np.ndarray, np.ndarray, float, Any]:
        """The next frame of the file, waiting for its time when paced."""
        assert self._cap is not None, "read before open"
        if self.live:
            due = self._t0 + self._n * self._period_s
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        ok, frame = self._cap.read()
        if not ok and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        if not ok:
            raise SourceEnded(f"video:{self.path}: end of file after {self._n} frames")
        self._n += 1
        left, right = split_side_by_side(frame)
        return left, right, time.monotonic(), None

    def close(self) -> None:
        """Close the file."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class DirBackend(Backend):
    """Stereo pairs from a folder, in name order."""

    def __init__(self, path: str, loop: bool):
        self.path, self.loop = Path(path), loop
        self._pairs: list[tuple[Path, Path | None]] = []
        self._i = 0

    def open(self) -> None:
        """List the folder's pairs: left/ + right/, *_left + *_right, or side-by-side images."""
        if not self.path.is_dir():
            raise SourceError(f"dir:{self.path}: no such folder")
        self._pairs = list_pairs(self.path)
        if not self._pairs:
            raise SourceError(f"dir:{self.path}: no images (expected left/ and right/, *_left.png + "
                              f"*_right.png, or side-by-side images)")

    def read(self) -> tuple[np.ndarray, np.ndarray, float, Any]:
        """Decode the next pair."""
        if self._i >= len(self._pairs):
            if not self.loop:
                raise SourceEnded(f"dir:{self.path}: all {len(self._pairs)} pairs read")
            self._i = 0
        left_path, right_path = self._pairs[self._i]
        self._i += 1
        left = cv2.imread(str(left_path), cv2.IMREAD_COLOR)
        if left is None:
            raise SourceError(f"dir:{self.path}: cannot read {left_path.name}")
        if right_path is None:
            left, right = split_side_by_side(left)
        else:
            right = cv2.imread(str(right_path), cv2.IMREAD_COLOR)
            if right is None:
                raise SourceError(f"dir:{self.path}: cannot read {right_path.name}")
            if right.shape != left.shape:
                raise SourceError(f"dir:{self.path}: {left_path.name} is {left.shape[1]}x{left.shape[0]} but "
                                  f"{right_path.name} is {right.shape[1]}x{right.shape[0]}")
        return left, right, time.monotonic(), None


def list_pairs(folder: Path) -> list[tuple[Path, Path | None]]:
    """The (left, right) image paths of a folder in name order; right is None for side-by-side images."""
    def images(d: Path) -> list[Path]:
        return sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)

    if (folder / "left").is_dir() and (folder / "right").is_dir():
        rights = {p.stem: p for p in images(folder / "right")}
        return [(p, rights[p.stem]) for p in images(folder / "left") if p.stem in rights]
    files = images(folder)
    by_stem = {p.stem: p for p in files}
    pairs = [(p, by_stem[p.stem[: -len("_left")] + "_right"]) for p in files
             if p.stem.endswith("_left") and p.stem[: -len("_left")] + "_right" in by_stem]
    if pairs:
        return pairs
    return [(p, None) for p in files if not p.stem.endswith("_right")]


class SimBackend(Backend):
    """The live synthetic stack; `dropout_after`/`dropout_s` unplug the virtual camera once, for tests."""

    def __init__(self, seed: int, params: dict[str, str]):
        from sim.live import LiveStack  # the synthetic warehouse: numpy + OpenCV only

        self.params = params
        options = _sim_options(params)
        if "rig" in options:  # calib.sim_rig.RIGS: "distorted" needs its own calibration (coldpick calib from-sim)
            from calib.errors import CalibrationError
            from calib.sim_rig import sim_rig

            try:
                options["rig"] = sim_rig(str(options["rig"]))
            except CalibrationError as exc:
                raise SourceError(f"sim: {exc}") from None
        known = [k for k in inspect.signature(LiveStack).parameters if k not in ("seed", "config")]
        unknown = [k for k in options if k not in known]
        if unknown:
            raise SourceError(f"sim: unknown option {', '.join(unknown)} in the URL; known: "
                              f"{', '.join(['seed', *known, *SIM_TEST_OPTIONS])}")
        try:
            self.stack = LiveStack(seed=seed, **options)
        except (TypeError, ValueError) as exc:
            given = ", ".join(f"{k}={params[k]}" for k in options)
            raise SourceError(f"sim: bad option in the URL ({given}): {exc}") from None
        try:
            self.dropout_after = int(params.get("dropout_after", 0))
            self.dropout_s = float(params.get("dropout_s", 0.0))
        except ValueError:
            raise SourceError("sim: dropout_after and dropout_s must be numbers") from None
        self._reads = 0
        self._unplugged_until = 0.0

    def _check_plugged(self) -> None:
        if time.monotonic() < self._unplugged_until:
            raise SourceError("sim: virtual camera unplugged (dropout injected by the URL)")

    def open(self) -> None:
        """Refuse while the injected dropout lasts."""
        self._check_plugged()

    def eye_size(self) -> tuple[int, int]:
        """The rig's image size."""
        return self.stack.rig.image_size

    def read(self) -> tuple[np.ndarray, np.ndarray, float, Any]:
        """Render the stack as it is now."""
        self._reads += 1
        if self.dropout_after and self._reads == self.dropout_after + 1:
            self._unplugged_until = time.monotonic() + self.dropout_s
        self._check_plugged()
        left, right, truth = self.stack.frame()
        # Stamped on delivery, as a camera driver stamps a frame; the render counts as the capture stage.
        return left, right, time.monotonic(), truth


SIM_TEST_OPTIONS = ("dropout_after", "dropout_s")  # the virtual camera unplugged once, for tests


def _sim_options(params: dict[str, str]) -> dict[str, Any]:
    return {k: _number(v) for k, v in params.items() if k not in ("seed", *SIM_TEST_OPTIONS)}


def _number(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


def parse_source_url(url: str) -> tuple[str, str, dict[str, str]]:
    """'zed:/dev/video0?fps=15' -> ('zed', '/dev/video0', {'fps': '15'})."""
    head, _, query = url.partition("?")
    kind, sep, target = head.partition(":")
    if not sep:
        kind, target = head, ""
    return kind, target, dict(parse_qsl(query, keep_blank_values=True))


def make_backend(url: str, cfg: SourceConfig) -> Backend:
    """The backend for a source URL, with the config's size/fps/seed unless the URL says otherwise."""
    kind, target, params = parse_source_url(url)

    def number(key: str, default: Any, kind_: type = int) -> Any:
        try:
            return kind_(params.get(key, default))
        except ValueError:
            what = "an integer" if kind_ is int else "a number"
            raise SourceError(f"source {url!r}: {key}={params[key]!r} is not {what}") from None

    if kind == "sim":
        return SimBackend(number("seed", cfg.seed), params)
    if kind in ("zed", "v4l2"):
        if not target:
            raise SourceError(f"{url}: name the device, e.g. {kind}:/dev/video0")
        return UvcBackend(target, number("width", cfg.width), number("height", cfg.height),
                          number("fps", cfg.fps, float), zed=kind == "zed")
    if kind == "video":
        realtime = params.get("realtime", "1") not in ("0", "false", "no")
        return VideoBackend(target, realtime, loop=_flag(params, "loop", cfg.loop))
    if kind == "dir":
        return DirBackend(target, loop=_flag(params, "loop", cfg.loop))
    raise SourceError(f"unknown source {url!r}; use sim, zed:/dev/videoN, v4l2:/dev/videoN, video:FILE or dir:DIR")


def _flag(params: dict[str, str], key: str, default: bool) -> bool:
    return params[key] not in ("0", "false", "no") if key in params else default


@dataclass
class _Slot:
    frame: StereoFrame | None = None
    taken: bool = True
    ended: str = ""
    cond: threading.Condition = field(default_factory=threading.Condition)


class Capture:
    """The newest frame of a backend, with reopen-with-backoff; thread-safe `next_frame`."""

    def __init__(self, backend: Backend, cfg: SourceConfig, name: str = "source"):
        self.backend, self.cfg, self.name = backend, cfg, name
        self.stats = CaptureStats()
        self._seq = 0
        self._last_seq = -1
        self._opened = False
        self._failures_in_row = 0
        self._retry_at = 0.0
        self._slot = _Slot()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = False

    def start(self, require_open: bool = True) -> Capture:
        """Open the source and start the grab thread if live; a first failure raises unless not required."""
        self._started = True
        if not self._try_open() and require_open:
            raise SourceError(f"{self.name}: {self.stats.last_error}")
        if self.backend.live:
            self._thread = threading.Thread(target=self._grab_loop, name=f"grab:{self.name}", daemon=True)
            self._thread.start()
        return self

    def __enter__(self) -> Capture:
        return self if self._started else self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def next_frame(self, timeout_s: float) -> StereoFrame:
        """A frame newer than the last one returned and at most `max_frame_age_s` old.

        Raises FrameTimeout if none arrives within `timeout_s` (the source keeps being retried) and
        SourceEnded when a finite source is exhausted.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            frame = (self._wait_live(deadline, timeout_s) if self.backend.live
                     else self._read_on_demand(deadline, timeout_s))
            age_s = time.monotonic() - frame.t_capture
            if age_s <= self.cfg.max_frame_age_s:
                self._last_seq = frame.seq
                return frame
            self.stats.stale += 1
            log.warning("%s: frame %d is %.0f ms old (limit %.0f ms); waiting for a newer one",
                        self.name, frame.seq, age_s * 1e3, self.cfg.max_frame_age_s * 1e3)

    def close(self) -> None:
        """Stop the grab thread and release the source."""
        self._stop.set()
        with self._slot.cond:
            self._slot.cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=max(2.0, self.cfg.read_timeout_s + 1))
            self._thread = None
        self._close_backend()

    def _wait_live(self, deadline: float, timeout_s: float) -> StereoFrame:
        slot = self._slot
        with slot.cond:
            while True:
                if slot.frame is not None and not slot.taken:
                    slot.taken = True
                    return slot.frame
                if slot.ended:
                    raise SourceEnded(slot.ended)
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set():
                    raise FrameTimeout(f"{self.name}: no new frame for the last {self._timeout_text(timeout_s)}")
                slot.cond.wait(min(remaining, 0.1))

    def _read_on_demand(self, deadline: float, timeout_s: float) -> StereoFrame:
        while True:
            frame = self._read_once(deadline)
            if frame is not None:
                return frame
            if time.monotonic() >= deadline or self._stop.is_set():
                raise FrameTimeout(f"{self.name}: no new frame for the last {self._timeout_text(timeout_s)}")

    def _timeout_text(self, timeout_s: float) -> str:
        return (f"{timeout_s:g} s, while retrying ({self.stats.read_failures} read failures, last: "
                f"{self.stats.last_error or 'none'})")

    def _read_once(self, deadline: float) -> StereoFrame | None:
        """One attempt: wait out the backoff, (re)open, read. None after a counted failure."""
        if not self._opened:
            wait_s = self._retry_at - time.monotonic()
            if wait_s > 0:
                self._stop.wait(min(wait_s, max(0.0, deadline - time.monotonic())))
                if time.monotonic() < self._retry_at:
                    return None
            if not self._try_open():
                return None
        t0 = time.monotonic()
        try:
            left, right, t_capture, truth = self.backend.read()
        except SourceError as exc:
            self._fail(f"read failed: {exc}", read=True)
            return None
        read_s = time.monotonic() - t0
        if read_s > self.cfg.read_timeout_s:
            if self.backend.live:  # a camera that stalls this long is wedged: reopen it
                self._fail(f"read took {read_s:.2f} s (limit {self.cfg.read_timeout_s:.2f} s)", read=True)
                return None
            # An on-demand frame is made when asked for (the sim re-renders after a pick), so it is
            # still fresh: use it, but count it.
            self.stats.slow_reads += 1
            log.info("%s: read took %.2f s (limit %.2f s); frame used, it was made on demand",
                     self.name, read_s, self.cfg.read_timeout_s)
        self._failures_in_row = 0
        self._seq += 1
        self.stats.frames += 1
        return StereoFrame(left, right, t_capture, self._seq, truth)

    def _grab_loop(self) -> None:
        slot = self._slot
        while not self._stop.is_set():
            try:
                frame = self._read_once(deadline=time.monotonic() + self.cfg.read_timeout_s)
            except SourceEnded as exc:
                with slot.cond:
                    slot.ended = str(exc)
                    slot.cond.notify_all()
                return
            if frame is None:
                continue
            with slot.cond:
                if slot.frame is not None and not slot.taken:
                    self.stats.superseded += 1
                slot.frame, slot.taken = frame, False
                slot.cond.notify_all()

    def _try_open(self) -> bool:
        try:
            self.backend.open()
        except SourceError as exc:
            self._fail(f"open failed: {exc}", read=False)
            return False
        if self.stats.frames or self.stats.read_failures or self.stats.open_failures:
            self.stats.reopens += 1
            log.info("%s: reopened after %d failure(s) in a row", self.name, self._failures_in_row)
        self._opened = True
        return True

    def _fail(self, what: str, read: bool) -> None:
        """Count and log one failure, close the backend and schedule the next try with backoff."""
        if read:
            self.stats.read_failures += 1
        else:
            self.stats.open_failures += 1
        self.stats.last_error = what
        self._failures_in_row += 1
        delay_s = min(self.cfg.reopen_backoff_s * 2 ** (self._failures_in_row - 1), self.cfg.reopen_backoff_max_s)
        log.warning("%s: %s; retrying in %.2f s (failure %d in a row)", self.name, what, delay_s,
                    self._failures_in_row)
        self._close_backend()
        self._retry_at = time.monotonic() + delay_s

    def _close_backend(self) -> None:
        if self._opened:
            self.backend.close()
            self._opened = False


def open_capture(url: str, cfg: SourceConfig, require_open: bool = True) -> Capture:
    """A started Capture for a source URL (see the module docstring for the URL forms)."""
    return Capture(make_backend(url, cfg), cfg, name=url.partition("?")[0]).start(require_open)
