"""Frame sources: URL parsing, side-by-side splitting, the newest-frame rule, end of stream, reopen with backoff."""

import logging
import time

import cv2
import numpy as np
import pytest

from edge_runtime.capture import (
    Capture, DirBackend, FrameTimeout, SourceEnded, SourceError, StereoFrame, make_backend, open_capture,
    parse_source_url, split_side_by_side,
)
from edge_runtime.config import load_config

BAR_STEP_PX = 4


def source_cfg(**values):
    return load_config().replace("source", **values).source


def bar_frame(i: int, width: int = 640, height: int = 48) -> np.ndarray:
    """A side-by-side frame whose left eye carries a white bar at x = i * BAR_STEP_PX (survives MJPEG)."""
    frame = np.zeros((height, width, 3), np.uint8)
    x = i * BAR_STEP_PX
    frame[:, x: x + 3] = 255
    frame[:, width // 2:] = 80
    return frame


def bar_index(left: np.ndarray) -> int:
    return int(round(np.argmax(left[:, :, 1].mean(axis=0)) / BAR_STEP_PX))


def write_video(path, n: int, fps: float) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (640, 48))
    assert writer.isOpened()
    for i in range(n):
        writer.write(bar_frame(i))
    writer.release()


def test_parse_source_url():
    assert parse_source_url("sim") == ("sim", "", {})
    assert parse_source_url("sim?seed=3") == ("sim", "", {"seed": "3"})
    assert parse_source_url("zed:/dev/video2?fps=15&width=1344") == ("zed", "/dev/video2", {"fps": "15", "width": "1344"})
    assert parse_source_url("video:/tmp/a b.mp4") == ("video", "/tmp/a b.mp4", {})


def test_split_side_by_side_gives_each_eye():
    frame = np.zeros((4, 10, 3), np.uint8)
    frame[:, 5:] = 7
    left, right = split_side_by_side(frame)
    assert left.shape == right.shape == (4, 5, 3)
    assert (left == 0).all() and (right == 7).all()
    assert np.shares_memory(left, frame) and np.shares_memory(right, frame)  # views: no copy per frame
    with pytest.raises(SourceError, match="odd width"):
        split_side_by_side(np.zeros((4, 11, 3), np.uint8))


def test_bad_urls_and_modes_are_refused_with_a_clear_error():
    cfg = source_cfg()
    with pytest.raises(SourceError, match="unknown source"):
        make_backend("webcam:0", cfg)
    with pytest.raises(SourceError, match="not a ZED 2i side-by-side mode"):
        make_backend("zed:/dev/video0?width=1280&height=720", cfg)
    with pytest.raises(SourceError, match="name the device"):
        make_backend("v4l2:", cfg)
    with pytest.raises(SourceError, match="no camera at /dev/video97"):
        open_capture("zed:/dev/video97", cfg)
    with pytest.raises(SourceError, match="no such file"):
        open_capture("video:/nonexistent/stack.mp4", cfg)
    # A URL option is named with what is wrong with it, not a Python error about a constructor.
    with pytest.raises(SourceError, match=r"seed='abc' is not an integer"):
        make_backend("sim?seed=abc", cfg)
    with pytest.raises(SourceError, match=r"fps='x' is not a number"):
        make_backend("zed:/dev/video0?fps=x", cfg)
    with pytest.raises(SourceError, match=r"unknown option bogus in the URL; known: seed, conditions, width"):
        make_backend("sim?bogus=1", cfg)
    with pytest.raises(SourceError, match=r"bad option in the URL \(width=abc\)"):
        make_backend("sim?width=abc", cfg)


def test_live_source_hands_over_the_newest_frame_and_counts_the_superseded(tmp_path):
    fps = 50.0
    video = tmp_path / "sbs.avi"
    write_video(video, 75, fps)
    with open_capture(f"video:{video}", source_cfg(max_frame_age_s=0.5)) as cap:
        first = cap.next_frame(timeout_s=2.0)
        time.sleep(0.5)  # the loop is busy (a pick): 25 frames arrive meanwhile
        newest = cap.next_frame(timeout_s=2.0)
        age_s = time.monotonic() - newest.t_capture
        superseded = cap.stats.superseded
    assert isinstance(newest, StereoFrame) and newest.left.shape == (48, 320, 3)
    # A FIFO would give first+1; the newest is about 25 frames later (allow for a loaded CI machine).
    assert bar_index(newest.left) - bar_index(first.left) >= 15
    assert newest.seq - first.seq >= 15
    assert superseded >= 13
    assert age_s < 3 / fps + 0.05


def test_live_source_never_returns_the_same_frame_twice(tmp_path):
    video = tmp_path / "sbs.avi"
    write_video(video, 40, 20.0)
    with open_capture(f"video:{video}", source_cfg()) as cap:
        seqs = [cap.next_frame(timeout_s=2.0).seq for _ in range(5)]
    assert seqs == sorted(set(seqs))


def test_unpaced_video_gives_every_frame_then_ends(tmp_path):
    video = tmp_path / "sbs.avi"
    write_video(video, 6, 30.0)
    with open_capture(f"video:{video}?realtime=0", source_cfg()) as cap:
        got = [bar_index(cap.next_frame(timeout_s=1.0).left) for _ in range(6)]
        with pytest.raises(SourceEnded):
            cap.next_frame(timeout_s=1.0)
    assert got == list(range(6))


def write_pairs(folder, n: int, layout: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        sbs = bar_frame(i)
        left, right = sbs[:, :320], sbs[:, 320:]
        if layout == "folders":
            (folder / "left").mkdir(exist_ok=True)
            (folder / "right").mkdir(exist_ok=True)
            cv2.imwrite(str(folder / "left" / f"{i:04d}.png"), left)
            cv2.imwrite(str(folder / "right" / f"{i:04d}.png"), right)
        elif layout == "suffix":
            cv2.imwrite(str(folder / f"{i:04d}_left.png"), left)
            cv2.imwrite(str(folder / f"{i:04d}_right.png"), right)
        else:
            cv2.imwrite(str(folder / f"{i:04d}.png"), sbs)


@pytest.mark.parametrize("layout", ["folders", "suffix", "side_by_side"])
def test_dir_source_reads_every_layout_in_order(tmp_path, layout):
    write_pairs(tmp_path / "frames", 3, layout)
    with open_capture(f"dir:{tmp_path / 'frames'}", source_cfg()) as cap:
        frames = [cap.next_frame(timeout_s=1.0) for _ in range(3)]
        with pytest.raises(SourceEnded):
            cap.next_frame(timeout_s=1.0)
    assert [bar_index(f.left) for f in frames] == [0, 1, 2]
    assert all(f.left.shape == f.right.shape == (48, 320, 3) for f in frames)
    assert all(int(f.right.mean()) == 80 for f in frames)


def test_dir_source_loops_when_asked(tmp_path):
    write_pairs(tmp_path / "frames", 2, "suffix")
    with open_capture(f"dir:{tmp_path / 'frames'}?loop=1", source_cfg()) as cap:
        got = [bar_index(cap.next_frame(timeout_s=1.0).left) for _ in range(5)]
    assert got == [0, 1, 0, 1, 0]


def test_empty_folder_is_refused(tmp_path):
    with pytest.raises(SourceError, match="no images"):
        open_capture(f"dir:{tmp_path}", source_cfg())


def test_source_that_disappears_is_reopened_with_backoff_and_counted(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="coldpick.capture")
    frames = tmp_path / "frames"
    write_pairs(frames, 50, "suffix")
    cfg = source_cfg(reopen_backoff_s=0.05, reopen_backoff_max_s=0.2)
    cap = Capture(DirBackend(str(frames), loop=True), cfg, name="dir").start()
    try:
        cap.next_frame(timeout_s=1.0)
        unplugged = tmp_path / "unplugged"
        frames.rename(unplugged)  # the camera goes away
        with pytest.raises(FrameTimeout, match=r"dir: no new frame for the last 0\.6 s, while retrying"):
            cap.next_frame(timeout_s=0.6)
        failures = cap.stats.read_failures + cap.stats.open_failures
        # backoff doubles up to 0.2 s, so 0.6 s holds a handful of tries, not hundreds
        assert 2 <= failures <= 8
        unplugged.rename(frames)  # and comes back
        frame = cap.next_frame(timeout_s=2.0)
    finally:
        cap.close()
    assert frame.left.shape == (48, 320, 3)
    assert cap.stats.reopens == 1
    assert cap.stats.read_failures >= 1
    assert "retrying in" in caplog.text and "reopened" in caplog.text


def test_a_slow_on_demand_read_is_counted_and_its_frame_used():
    # The sim renders when asked (after a pick it re-renders the stack), so a slow read is still a fresh frame;
    # only a live camera that stalls is treated as failed and reopened.
    cfg = source_cfg(read_timeout_s=0.05)
    with open_capture("sim?width=320&height=180", cfg) as cap:
        frame = cap.next_frame(timeout_s=30.0)
        age_s = time.monotonic() - frame.t_capture
    assert frame.left.shape == (180, 320, 3) and frame.truth is not None
    assert cap.stats.slow_reads >= 1 and cap.stats.read_failures == 0 and cap.stats.reopens == 0
    assert age_s < cfg.max_frame_age_s
