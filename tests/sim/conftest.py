"""The sim tests share two helpers in this folder (handmade scenes, the stereo matcher); make them importable."""

import sys
from pathlib import Path

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)
