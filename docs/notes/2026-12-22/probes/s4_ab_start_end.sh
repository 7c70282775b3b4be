#!/bin/bash
# Probe (fourth session): the loop-only bench, alternating two builds in the same minutes.
# NEW = /work/main; OLD = /tmp/old, a worktree of the session's start, run on main's venv and compiled .so:
#   git worktree add /tmp/old 9fffb69 && cp edge_runtime/_fastpath.*.so /tmp/old/edge_runtime/
#   docs/notes/2026-12-22/probes/s4_ab_start_end.sh [ROUNDS]        (CAL=' ' includes the calibrated loop)
#   git worktree remove --force /tmp/old
for i in $(seq 1 ${1:-2}); do for v in NEW OLD; do
  if [ $v = OLD ]; then D=/tmp/old; else D=/work/main; fi
  (cd $D && PYTHONPATH=$D /work/main/.venv/bin/python -m edge_runtime.cli bench --frames 200 --no-variants --no-overlap --no-first-command ${CAL:---no-calibrated} --json 2>/dev/null > /tmp/coldpick_ab.out)
  python3 - "$v" <<'PY'
import json, sys, re
lines = open("/tmp/coldpick_ab.out").read().splitlines()
r = json.loads(lines[-1]); st = [l for l in lines if "stage p50" in l][0]
e, b, w = r['e2e_ms']['p50'], r['bare_infer_ms']['p50'], r['to_write_ms']['p50']
cal = r.get("calibrated") or {}
print(sys.argv[1], f"e2e {e:.2f} bare {b:.2f} over {e-b:.3f} tw-over {w-b:.3f} ratio {r['overhead_ratio']:.3f} tw {r['overhead_ratio_to_write']:.3f}",
      f"cal {cal.get('overhead_ratio')}" if cal else "", st.split(':',1)[1].strip())
PY
done; done
