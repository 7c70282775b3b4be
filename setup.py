"""The one compiled part: edge_runtime._fastpath (the loop's letterbox, NMS and coarse stereo search).

Everything else about the package is in pyproject.toml. The extension is optional: where it cannot be built
(no C compiler or Python headers), the install goes on and the runtime uses the numpy/OpenCV reference of each
kernel, and says so when it starts (`edge_runtime.fastpath`).
"""
from setuptools import Extension, setup

setup(ext_modules=[Extension("edge_runtime._fastpath", ["edge_runtime/_fastpath.c"], optional=True,
                             extra_compile_args=["-O3", "-std=c11", "-Wall", "-Wno-unknown-pragmas"])])
