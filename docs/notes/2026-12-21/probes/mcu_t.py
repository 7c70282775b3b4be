import sys, time, cProfile, pstats
sys.path.insert(0, ".")
import numpy as np
from firmware_protocol import codec
from firmware_protocol.mcu import Mcu
m = Mcu()
fp = codec.FrameParser()
def frames(msg):
    return fp.feed(codec.encode(msg))
m.handle_frame(frames(codec.build("HELLO", 1, proto_major=codec.PROTO_MAJOR, proto_minor=codec.PROTO_MINOR, host_nonce=5))[0])
T = []
seq = 2
for _ in range(500):
    f = frames(codec.build("GET_STATUS", seq))[0]; seq = seq % 250 + 1
    t = time.perf_counter(); m.handle_frame(f); T.append(time.perf_counter() - t)
print("handle GET_STATUS p50 us", round(np.median(T) * 1e6, 1))
pr = cProfile.Profile(); pr.enable()
for _ in range(500):
    f = frames(codec.build("GET_STATUS", seq))[0]; seq = seq % 250 + 1; m.handle_frame(f)
pr.disable(); pstats.Stats(pr).sort_stats("tottime").print_stats(12)
