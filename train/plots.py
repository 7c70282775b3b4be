"""PNG figures: training curves (losses, mAP per epoch) and the precision-recall curve of an evaluation."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only; never a display
    import matplotlib.pyplot as plt

    return plt


def plot_training_curves(history: list[dict], path: Path) -> Path:
    """Box/objectness/class losses and validation mAP50, mAP50-95 against epoch."""
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator

    fig, (ax_loss, ax_map) = plt.subplots(1, 2, figsize=(10, 4))
    epochs = [h["epoch"] for h in history]
    for key, label in (("box_loss", "box"), ("obj_loss", "objectness"), ("cls_loss", "class")):
        values = [h[key] for h in history]
        if any(v for v in values):
            ax_loss.plot(epochs, values, marker=".", label=label)
    ax_loss.set(xlabel="epoch", ylabel="training loss (weighted)", title="losses")
    ax_loss.legend()
    for key, label in (("map50", "mAP50"), ("map50_95", "mAP50-95")):
        pts = [(h["epoch"], h[key]) for h in history if h.get(key) is not None and not math.isnan(h[key])]
        if pts:
            ax_map.plot(*zip(*pts), marker="o", label=label)
    ax_map.set(xlabel="epoch", ylabel="validation", title="mAP", ylim=(0, 1))
    for ax in (ax_loss, ax_map):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_map.grid(alpha=0.3)
    ax_map.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_pr_curve(recall: list[float], precision: list[list[float]], names: list[str], ap50: list[float],
                  path: Path, title: str) -> Path:
    """COCO-interpolated precision against recall at IoU 0.5, one line per class."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for name, prec, ap in zip(names, precision, ap50):
        ax.plot(recall, prec, label=f"{name}  AP50 {ap:.3f}")
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02))
    ax.set_title("\n".join(textwrap.wrap(title, 48)), fontsize=10)  # model and dataset names run long
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
