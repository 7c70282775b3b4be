"""Checkpoints: coldpick's own (state dict + config, loaded with torch's weights-only unpickler) and yolov5's.

    save_checkpoint("runs/best.pt", model, imgsz=416, data="sim-v1")          # atomic write
    ck = load_checkpoint("runs/best.pt")                                     # -> LoadedCheckpoint
    ck.model (eval mode, float32), ck.config.variant / scale / nc / names / imgsz / data, ck.sha256

A coldpick checkpoint is a plain dict, so loading it never runs code:
    {"format": "coldpick-checkpoint", "format_version": 1, "config": {...}, "model": state_dict,
     "coldpick_version": "...", "extra": {...}}      # extra: anything weights-only-loadable (epoch, EMA, ...)
A yolov5 checkpoint (a pickled model object) goes through models.yolov5_pickle's restricted unpickler.
"""

from __future__ import annotations

import hashlib
import logging
import pickle
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from models.atomic_file import atomic_output
from models.errors import CheckpointError
from models.variants import SCALES, VARIANTS, model_spec
from models.yolo import DetectionModel, build_model

log = logging.getLogger("coldpick.models")

FORMAT = "coldpick-checkpoint"
FORMAT_VERSION = 1
ZIP_MAGIC = b"PK\x03\x04"  # torch.save's default container
PICKLE_PROTO = 0x80  # first byte of a legacy (non-zip) torch.save pickle


@dataclass(frozen=True)
class CheckpointConfig:
    """What a checkpoint says about itself; export copies it into the ONNX metadata."""

    variant: str
    scale: str
    nc: int
    names: tuple[str, ...]
    imgsz: tuple[int, int]  # (H, W) the model was trained at
    data: str  # training-data tag, e.g. "sim-v1" or "yolov5:carton"

    @classmethod
    def from_dict(cls, d: dict, where: str) -> CheckpointConfig:
        """Validate a stored config dict; `where` names the file in errors."""
        try:
            variant, scale, nc = str(d["variant"]), str(d["scale"]), int(d["nc"])
            names = tuple(str(n) for n in d["names"])
            imgsz = d["imgsz"]
            imgsz = (int(imgsz), int(imgsz)) if isinstance(imgsz, int) else (int(imgsz[0]), int(imgsz[1]))
            data = str(d.get("data", "unknown"))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise CheckpointError(f"{where}: bad 'config' in checkpoint ({exc!r})") from None
        if variant not in VARIANTS or scale not in SCALES:
            raise CheckpointError(f"{where}: config names unknown model {variant}-{scale}")
        if len(names) != nc:
            raise CheckpointError(f"{where}: config has nc={nc} but {len(names)} names")
        return cls(variant, scale, nc, names, imgsz, data)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["names"], d["imgsz"] = list(self.names), list(self.imgsz)
        return d


@dataclass
class LoadedCheckpoint:
    model: DetectionModel  # eval mode, float32, on CPU
    config: CheckpointConfig
    source: str  # "coldpick" or "yolov5"
    path: Path
    sha256: str  # of the file as read
    extra: dict = field(default_factory=dict)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(
    path: str | Path, model: DetectionModel, *, imgsz: int | tuple[int, int], data: str, extra: dict | None = None,
    half: bool = False,
) -> Path:
    """Write model weights with their config; `half` stores float16 (half the size, loads back as float32)."""
    from edge_runtime import __version__

    imgsz = (imgsz, imgsz) if isinstance(imgsz, int) else tuple(imgsz)
    config = CheckpointConfig(model.spec.variant, model.spec.scale, model.nc, tuple(model.names), imgsz, data)
    state = {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).cpu().clone()
             for k, v in model.state_dict().items()}
    ckpt = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "config": config.to_dict(), "model": state,
        "coldpick_version": __version__, "extra": extra or {},
    }
    path = Path(path)
    with atomic_output(path) as tmp:
        torch.save(ckpt, tmp)
    return path


def load_checkpoint(
    path: str | Path, *, variant: str | None = None, scale: str | None = None, nc: int | None = None
) -> LoadedCheckpoint:
    """Load a coldpick or yolov5 checkpoint; variant/scale/nc, when given, must match what the file holds."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such weights file")
    with open(path, "rb") as f:
        head = f.read(4)
    if not (head.startswith(ZIP_MAGIC) or head[:1] == bytes([PICKLE_PROTO])):
        hint = " (that is an ONNX model; pass it to the runtime, not as --weights)" if path.suffix == ".onnx" else ""
        raise CheckpointError(f"{path}: wrong format, not a PyTorch checkpoint{hint}")
    sha = file_sha256(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        source = "coldpick"
    except pickle.UnpicklingError as exc:
        if "Weights only load failed" not in str(exc):
            raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({_first_line(exc)})") from None
        from models.yolov5_pickle import load_yolov5_pickle

        ckpt = _torch_load_or_raise(load_yolov5_pickle, path)
        source = "yolov5"
    except (RuntimeError, EOFError, ValueError, OSError) as exc:
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({_first_line(exc)})") from None

    if source == "coldpick":
        loaded = _from_coldpick(ckpt, path, sha)
    else:
        loaded = _from_yolov5(ckpt, path, sha, variant)
    _check_expected(loaded.config, path, variant, scale, nc, loaded.source)
    log.info("loaded %s checkpoint %s: %s-%s nc=%d (%s)", loaded.source, path, loaded.config.variant,
             loaded.config.scale, loaded.config.nc, ", ".join(loaded.config.names))
    return loaded


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]


def _torch_load_or_raise(loader, path: Path):
    try:
        return loader(path)
    except CheckpointError:
        raise
    except (RuntimeError, EOFError, ValueError, OSError, pickle.UnpicklingError, AttributeError, TypeError) as exc:
        raise CheckpointError(f"{path}: truncated or corrupt yolov5 checkpoint ({_first_line(exc)})") from None


def _from_coldpick(ckpt, path: Path, sha: str) -> LoadedCheckpoint:
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: wrong format, a torch file but not a coldpick or yolov5 checkpoint")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format_version {ckpt.get('format_version')}, "
                              f"this coldpick reads {FORMAT_VERSION}")
    config = CheckpointConfig.from_dict(ckpt.get("config") or {}, str(path))
    model = build_model(config.variant, config.scale, nc=config.nc, names=list(config.names))
    _load_state(model, ckpt.get("model"), path, f"{config.variant}-{config.scale} nc={config.nc}")
    return LoadedCheckpoint(model.eval(), config, "coldpick", path, sha, dict(ckpt.get("extra") or {}))


def _from_yolov5(ckpt: dict, path: Path, sha: str, variant: str | None) -> LoadedCheckpoint:
    from models.yolov5_pickle import yolov5_model_object

    obj = yolov5_model_object(ckpt)
    yaml = obj.__dict__.get("yaml")
    if not isinstance(yaml, dict):
        raise CheckpointError(f"{path}: yolov5 model carries no 'yaml' config")
    matches = match_yolov5_yaml(yaml)
    if not matches:
        raise CheckpointError(f"{path}: yolov5 architecture (depth {yaml.get('depth_multiple')}, width "
                              f"{yaml.get('width_multiple')}) matches no coldpick variant; see docs/model_variants.md")
    if variant is not None:
        chosen = [m for m in matches if m[0] == variant]
        if not chosen:
            raise CheckpointError(f"{path}: variant mismatch, the yolov5 weights are "
                                  f"{' / '.join(f'{v}-{s}' for v, s in matches)}, not {variant}")
    else:
        chosen = matches
    variant_, scale = chosen[0]
    state = {k: v.float() if v.is_floating_point() else v for k, v in obj.state_dict().items()}
    det_key = max((k for k in state if k.endswith(".m.0.weight") and k.count(".") == 4),
                  key=lambda k: int(k.split(".")[1]), default=None)
    if det_key is None:
        raise CheckpointError(f"{path}: yolov5 model has no Detect head weights")
    na = len(yaml["anchors"][0]) // 2 if isinstance(yaml["anchors"], list) else int(yaml["anchors"])
    nc = state[det_key].shape[0] // na - 5
    names = obj.__dict__.get("names")
    names = [names[i] for i in sorted(names)] if isinstance(names, dict) else list(names or [])
    if len(names) != nc:
        names = [f"class{i}" for i in range(nc)]
    model = build_model(variant_, scale, nc=nc, names=names)
    _load_state(model, state, path, f"{variant_}-{scale} nc={nc}")
    opt = ckpt.get("opt") if isinstance(ckpt.get("opt"), dict) else {}
    imgsz = opt.get("imgsz", opt.get("img_size", 640))
    imgsz = int(imgsz[0] if isinstance(imgsz, (list, tuple)) else imgsz)
    data = f"yolov5:{Path(str(opt['data'])).stem}" if opt.get("data") else "yolov5:unknown"
    config = CheckpointConfig(variant_, scale, nc, tuple(names), (imgsz, imgsz), data)
    extra = {"yolov5_epoch": ckpt.get("epoch"), "yolov5_date": ckpt.get("date")}
    return LoadedCheckpoint(model.eval(), config, "yolov5", path, sha, extra)


def _normalize_rows(rows) -> list[tuple]:
    out = []
    for f, n, m, args in rows:
        f = int(f) if isinstance(f, int) else tuple(int(x) for x in f)
        m = str(m).removeprefix("nn.")
        args = tuple(None if a == "None" else a for a in args)
        out.append((f, int(n), m, args))
    return out


def match_yolov5_yaml(yaml: dict) -> list[tuple[str, str]]:
    """(variant, scale) pairs whose architecture equals a yolov5 model dict (several: losses share one)."""
    try:
        rows = _normalize_rows(list(yaml["backbone"]) + list(yaml["head"]))
        gd, gw = float(yaml["depth_multiple"]), float(yaml["width_multiple"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"yolov5 model yaml is malformed ({exc!r})") from None
    found = []
    for v in VARIANTS:
        for s in SCALES:
            spec = model_spec(v, s)
            ours = _normalize_rows(spec.to_yolov5_dict(1)["backbone"] + spec.to_yolov5_dict(1)["head"])
            if (spec.depth_multiple, spec.width_multiple) == (gd, gw) and ours == rows:
                found.append((v, s))
    return found


def _load_state(model: DetectionModel, state, path: Path, what: str) -> None:
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: checkpoint has no 'model' state dict")
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    wrong = [f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}" for k in own
             if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or wrong:
        detail = "; ".join(filter(None, [
            f"missing {missing[:3]}" if missing else "", f"unexpected {unexpected[:3]}" if unexpected else "",
            f"shape {wrong[:2]}" if wrong else "",
        ]))
        raise CheckpointError(f"{path}: weights do not fit {what}: {detail}")
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})


def _check_expected(config: CheckpointConfig, path: Path, variant, scale, nc, source: str) -> None:
    if variant is not None and variant != config.variant and source == "coldpick":
        raise CheckpointError(f"{path}: variant mismatch, the weights are {config.variant}, not {variant}")
    if scale is not None and scale != config.scale:
        raise CheckpointError(f"{path}: scale mismatch, the weights are {config.variant}-{config.scale}, not {scale}")
    if nc is not None and nc != config.nc:
        raise CheckpointError(f"{path}: nc mismatch, the weights have nc={config.nc}, not {nc}")
