"""The video encoder thread: annotate and JPEG-encode the newest frame, only while a browser watches.

It runs off the loop thread, at most `fps` encodes per second, and sleeps when nobody has asked for
video for VIEWER_IDLE_S. cv2.resize and cv2.imencode release the GIL, so the loop keeps running.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from console.bridge import ConsoleBridge, Snapshot
from edge_runtime.rectify import eye_image

log = logging.getLogger("coldpick.console.video")

VIEWER_IDLE_S = 2.0  # stop encoding this long after the last video request
RATE_SLACK = 0.9  # a loop running at exactly the cap must not lose every other frame to jitter

# BGR colours: located, locate failed, the pick target.
COLOUR_OK = (80, 220, 80)
COLOUR_NO_XYZ = (0, 160, 255)
COLOUR_TARGET = (255, 220, 0)
FONT, FONT_SCALE = cv2.FONT_HERSHEY_SIMPLEX, 0.42


@dataclass(frozen=True)
class EncodedFrame:
    """One JPEG ready to send, with what the page needs to time it and to map clicks back."""

    seq: int
    t_capture: float  # monotonic s at capture
    t_encoded: float  # monotonic s when the JPEG was ready
    jpeg: bytes
    width_px: int  # of the original (unscaled) left rectified frame
    height_px: int


def annotate(snapshot: Snapshot, width_px: int) -> np.ndarray:
    """A downscaled copy of the frame with every detection drawn and numbered; (h, width_px, 3) uint8."""
    frame = snapshot.frame_bgr  # an array, or a lazy eye (a real calibration), rectified here at the size shown
    h, w = frame.shape[:2]
    scale = min(1.0, width_px / w)
    if scale < 1.0:
        # LINEAR, not AREA: at a 0.75 scale it looks the same and costs about half (4 vs 8 ms here). A lazy eye
        # is remapped straight at this size from its raw image, not whole and then resized.
        img = eye_image(frame, (round(w * scale), round(h * scale)))
    else:
        img = eye_image(frame).copy()
    dets = snapshot.dets if snapshot.dets is not None else np.zeros((0, 6), np.float32)
    xyz = snapshot.xyz_world_m
    target_det = (snapshot.target or {}).get("det")
    for i, (x1, y1, x2, y2, conf, _cls) in enumerate(dets):
        p1 = (int(x1 * scale), int(y1 * scale))
        p2 = (int(x2 * scale), int(y2 * scale))
        located = xyz is not None and i < len(xyz) and bool(np.isfinite(xyz[i]).all())
        colour = COLOUR_TARGET if i == target_det else (COLOUR_OK if located else COLOUR_NO_XYZ)
        cv2.rectangle(img, p1, p2, colour, 3 if i == target_det else 2, cv2.LINE_AA)
        # Two short lines inside the box's top-left corner: in a stacked wall a label above the box would
        # cover the carton above it. The table beside the video has the full XYZ.
        lines = (f"#{i} {conf:.2f}", f"{xyz[i][1]:.2f} m" if located else "no xyz")
        ty = p1[1] + 2
        for line in lines:
            (tw, th), _ = cv2.getTextSize(line, FONT, FONT_SCALE, 1)
            cv2.rectangle(img, (p1[0] + 2, ty), (p1[0] + tw + 6, ty + th + 5), colour, -1)
            cv2.putText(img, line, (p1[0] + 4, ty + th + 2), FONT, FONT_SCALE, (0, 0, 0), 1, cv2.LINE_AA)
            ty += th + 5
    return img


class VideoEncoder:
    """A daemon thread turning the bridge's newest frame into an EncodedFrame, lazily and at a capped rate."""

    def __init__(self, bridge: ConsoleBridge, *, fps: float, width_px: int, quality: int):
        self.bridge = bridge
        self.period_s = 1.0 / fps
        self.width_px = width_px
        self.quality = quality
        self._latest: EncodedFrame | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="console-video", daemon=True)
        self.encoded = 0
        self.encode_ms_total = 0.0
        self.errors = 0

    def start(self) -> None:
        """Start the thread."""
        self._thread.start()

    def close(self) -> None:
        """Stop the thread and wait for it."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=2.0)

    def wait_newer(self, seq: int, timeout_s: float) -> EncodedFrame | None:
        """Block until a JPEG newer than seq exists (marks a viewer as watching); None on timeout."""
        self.bridge.touch_viewer()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._cond.notify_all()  # wake the encoder if it was idle
            while self._latest is None or self._latest.seq <= seq:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(min(left, 0.25))
                self.bridge.touch_viewer()
            return self._latest

    def _watched(self) -> bool:
        return time.monotonic() - self.bridge.t_last_viewer < VIEWER_IDLE_S

    def _run(self) -> None:
        last_seq = -1
        t_next = 0.0
        while not self._stop.is_set():
            if not self._watched():
                with self._cond:
                    self._cond.wait(0.5)
                continue
            snap = self.bridge.wait_newer(last_seq, 0.5)
            if snap is None:
                continue
            last_seq = snap.seq
            # The cap skips frames published too soon, and encodes the first one after its slot at once:
            # sleeping out the slot instead would send frames up to one period stale.
            if snap.t_published < t_next:
                continue
            t_next = time.monotonic() + RATE_SLACK * self.period_s
            frame = self._encode(snap)
            if frame is not None:
                with self._cond:
                    self._latest = frame
                    self._cond.notify_all()

    def _encode(self, snap: Snapshot) -> EncodedFrame | None:
        t0 = time.monotonic()
        if snap.jpeg is not None:
            jpeg, (h, w) = snap.jpeg, (0, 0)
        elif snap.frame_bgr is not None:
            h, w = snap.frame_bgr.shape[:2]
            ok, buf = cv2.imencode(".jpg", annotate(snap, self.width_px), [cv2.IMWRITE_JPEG_QUALITY, self.quality])
            if not ok:
                self.errors += 1
                log.warning("JPEG encode failed for frame %d (%d so far)", snap.seq, self.errors)
                return None
            jpeg = buf.tobytes()
        else:
            return None
        t1 = time.monotonic()
        self.encoded += 1
        self.encode_ms_total += (t1 - t0) * 1e3
        return EncodedFrame(snap.seq, snap.t_capture, t1, jpeg, w, h)
