#!/bin/bash
# per-frame instructions of one stage: (reps=3 - reps=1) / 16
cd "$(git rev-parse --show-toplevel)"
for what in "$@"; do for fast in 0 1; do
 a=$(PYTHONHASHSEED=0 valgrind --tool=callgrind --callgrind-out-file=/dev/null .venv/bin/python docs/notes/2026-12-21/probes/cgloc.py $fast 1 $what 2>&1 | grep "refs:" | tr -d ',' | awk '{print $NF}')
 b=$(PYTHONHASHSEED=0 valgrind --tool=callgrind --callgrind-out-file=/dev/null .venv/bin/python docs/notes/2026-12-21/probes/cgloc.py $fast 3 $what 2>&1 | grep "refs:" | tr -d ',' | awk '{print $NF}')
 echo "$what fast=$fast per frame: $(( (b - a) / 16 )) instr"
done; done
