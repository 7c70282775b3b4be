"""Which implementation of the loop's per-frame kernels runs: the compiled one (edge_runtime._fastpath) or
the numpy/OpenCV reference each module keeps.

The kernels are the letterbox into the model's input blob (letterbox.BlobWriter), the yolov5 decode and NMS
(nms.non_max_suppression), the boxes back to source pixels (letterbox.Letterbox.boxes_to_source), the coarse
stereo search of each box (locate.Locator) and how the boxes lie to each other (plan.box_relations). The reference code is
the definition; the compiled twin does the same work in one pass each, without the per-call overhead of a
dozen numpy and OpenCV calls on small arrays, which on the 2-core box was most of what the loop cost beyond
inference. tests/edge_runtime/test_fastpath.py holds each pair to the same results.

    from edge_runtime import fastpath
    fastpath.kernels         # the compiled module, or None where it was not built (or COLDPICK_FASTPATH=0)
    fastpath.use(None)       # what a component does with its `fast=` argument: True/False/None (= if built)

COLDPICK_FASTPATH=0 in the environment makes every component use the reference (for an A/B run of the bench).
"""

from __future__ import annotations

import os
from types import ModuleType

from edge_runtime.errors import ConfigError

ENV = "COLDPICK_FASTPATH"


def _load() -> tuple[ModuleType | None, str]:
    if os.environ.get(ENV, "1").strip() == "0":
        return None, f"reference (numpy/OpenCV): {ENV}=0"
    try:
        from edge_runtime import _fastpath
    except ImportError as exc:
        return None, f"reference (numpy/OpenCV): the compiled kernels are not built ({exc})"
    return _fastpath, "compiled (edge_runtime._fastpath)"


kernels, description = _load()


def use(fast: bool | None) -> ModuleType | None:
    """The kernels a component should call: the compiled module, or None for its reference path.

    fast None: the compiled kernels where they are built; False: the reference; True: compiled or an error.
    """
    if fast is None:
        return kernels
    if not fast:
        return None
    if kernels is None:
        raise ConfigError(f"the compiled kernels were asked for but are unavailable: {description}")
    return kernels
