"""Start to first command, in a fresh process: `python -m bench.first_command --model M --frames-file F.npy`.

Measured from the kernel's start time of this process (so interpreter start-up and imports count) to the
ACK of the first command the loop sends for a frame, with the parts opened as `coldpick run` opens them:
model (ONNX Runtime session + warm-up), calibration, emulator link + handshake, homing (1000x fast
mechanics, so homing costs ~ms rather than the real axes' seconds). It then runs --frames more frames and
reports its peak RSS: the memory the loop process needs. Prints one JSON line.
"""

import time

T_MAIN = time.monotonic()  # before the heavy imports

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
from pathlib import Path  # noqa: E402


def process_age_s() -> float:
    """Seconds since the kernel started this process (/proc/self/stat starttime vs CLOCK_BOOTTIME)."""
    fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
    start_ticks = int(fields[19])  # field 22 of stat(5); [0] here is field 3
    return time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf("SC_CLK_TCK")


def peak_rss_mb() -> float:
    """This process's peak RSS (VmHWM), MB.

    Not getrusage's ru_maxrss: Linux carries that across fork and exec, so a child of a big bench process
    would report the parent's peak (1342 MB where the loop itself peaks at about 250 MB).
    """
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return round(int(line.split()[1]) / 1024, 1)
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def main() -> None:
    age_at_main = process_age_s()
    t0 = time.monotonic()
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", required=True)
    parser.add_argument("--frames-file", required=True)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    from bench.frames import load_frames, replay_capture
    from bench.pipeline import build_stages, run_frames
    from bench.run import pin_cores

    pin_cores(args.threads)
    t_imports = time.monotonic()
    frames = load_frames(Path(args.frames_file))
    t_frames = time.monotonic()
    stages = build_stages(Path(args.model), args.threads)
    capture = replay_capture(frames)
    try:
        first = run_frames(stages, capture, 1)
        t_first = time.monotonic()
        more = run_frames(stages, capture, args.frames)
    finally:
        capture.close()
        stages.close()
    frames_load_s = t_frames - t_imports  # reading the .npy stands in for a camera, so it is not counted
    start_offset = age_at_main - (t0 - T_MAIN)  # process start -> this module's first line
    print(json.dumps({
        "first_command_s": round(start_offset + (t_first - T_MAIN) - frames_load_s, 3),
        "breakdown_s": {
            "interpreter_and_imports": round(start_offset + (t_imports - T_MAIN), 3),
            **{k: round(v, 3) for k, v in stages.open_s.items()},
            "first_frame": round(first.e2e_ms[0] / 1e3, 3),
        },
        "frames": more.frames,
        "rss_mb": peak_rss_mb(),
    }))


if __name__ == "__main__":
    main()
