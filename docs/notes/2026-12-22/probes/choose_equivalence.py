"""Probe (2026-12-22, third session, issue 9): plan._choose in Python floats against the numpy one it replaced
(the version at git revision REV, default 1514cca), on random frames: the same target (index, points,
confidence, travel plane) and the same counters, every time.

    .venv/bin/python docs/notes/2026-12-22/probes/choose_equivalence.py [REV] [FRAMES]
"""

import dataclasses
import subprocess
import sys
import types

import numpy as np

import edge_runtime.plan as new
from edge_runtime.config import load_config

REV = sys.argv[1] if len(sys.argv) > 1 else "1514cca"
FRAMES = int(sys.argv[2]) if len(sys.argv) > 2 else 20000


def main() -> None:
    old = sys.modules["plan_old"] = types.ModuleType("plan_old")
    exec(compile(subprocess.run(["git", "show", f"{REV}:edge_runtime/plan.py"], capture_output=True, text=True,
                                check=True).stdout, "plan_old.py", "exec"), old.__dict__)
    cfg = load_config(None, {})
    ws, planner = cfg.workspace, cfg.planner
    rng = np.random.default_rng(0)
    lo, hi = np.array([ws.x_m[0], ws.y_m[0], ws.z_m[0]]), np.array([ws.x_m[1], ws.y_m[1], ws.z_m[1]])
    targets = 0
    for n in range(FRAMES):
        m = int(rng.integers(0, 16))
        xyz = rng.uniform(lo - 0.2, hi + 0.2, (m, 3))
        xyz[rng.random(m) < 0.1] = np.nan
        if m > 2 and n % 3 == 0:
            xyz[1, 2] = xyz[0, 2]  # two faces in one row
            xyz[2] = xyz[0]  # and two the same distance from the tool
        conf = rng.uniform(0, 1, m)
        ok = rng.random(m) < 0.85
        refined = rng.random(m) < 0.3 if n % 2 else None
        blocked = rng.random(m) < 0.2 if n % 4 else None
        tool = rng.uniform(lo, hi)
        skipped = [rng.uniform(lo, hi) for _ in range(int(rng.integers(0, 3)))]
        if m and n % 5 == 0:
            skipped.append(xyz[0] + 0.01)
        prefer = sorted(set(rng.integers(0, max(m, 1), int(rng.integers(0, 3))).tolist())) if m else []
        args = (xyz, conf, ok, tool, planner, ws, skipped, prefer, blocked, refined)
        a, b = new._choose(*args), old._choose(*args)
        fa = {k: v for k, v in dataclasses.asdict(a).items() if k != "target"}
        fb = {k: v for k, v in dataclasses.asdict(b).items() if k != "target"}
        assert fa == fb, (n, fa, fb)
        assert (a.target is None) == (b.target is None), n
        if a.target is not None:
            targets += 1
            ta, tb = a.target, b.target
            assert ta.index == tb.index and ta.confidence == tb.confidence and ta.travel_y_m == tb.travel_y_m, n
            for f in ("face_world_m", "standoff_world_m", "contact_world_m"):
                assert np.array_equal(getattr(ta, f), getattr(tb, f)), (n, f)
    print(f"{FRAMES} random frames: the same choice and counters every time ({targets} with a target)")


if __name__ == "__main__":
    main()
