"""Training-state files: one safetensors file, written atomically, never pickle.

``state.safetensors`` holds the model weights (``model/<name>``), the optimizer tensors
(``optim/<param index>/<name>``), the torch CPU RNG state (``rng/torch``), the CUDA RNG
states (``rng/cuda/<i>``) and the numpy MT19937 key (``rng/numpy``); everything else
(step, config, optimizer hyper-parameters, python ``random`` state, numpy position,
best validation EMD, dataset counters) is JSON in the file's metadata under ``"state"``.
It is written with :func:`equigrasp._io.atomic_write_bytes` (a temporary file in the same
folder, flushed and moved into place with ``os.replace``, mode from the umask), so a killed
run leaves either the old or the new file, never half of one.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save

from equigrasp._io import atomic_write_bytes

__all__ = ["STATE_NAME", "capture_rng", "load_state", "restore_rng", "save_state"]

STATE_NAME = "state.safetensors"
_FORMAT = "equigrasp-train-state-v1"


def capture_rng() -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Global RNG states: tensors (torch, cuda, numpy key) and JSON (python, numpy rest)."""
    tensors = {"rng/torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng/cuda/{i}"] = s
    kind, key, pos, has_gauss, gauss = np.random.get_state()
    tensors["rng/numpy"] = torch.from_numpy(np.asarray(key, dtype=np.uint32).astype(np.int64))
    py = random.getstate()
    meta = {
        "numpy": {"kind": kind, "pos": int(pos), "has_gauss": int(has_gauss), "gauss": gauss},
        "python": [py[0], list(py[1]), py[2]],
    }
    return tensors, meta


def restore_rng(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    torch.set_rng_state(tensors["rng/torch"])
    if torch.cuda.is_available():
        states = [tensors[k] for k in sorted(k for k in tensors if k.startswith("rng/cuda/"))]
        if len(states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(states)
    n = meta["numpy"]
    key = tensors["rng/numpy"].numpy().astype(np.uint32)
    np.random.set_state((n["kind"], key, n["pos"], n["has_gauss"], n["gauss"]))
    py = meta["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))


def save_state(
    path: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    meta: dict[str, Any],
) -> Path:
    """Write model + optimizer + global RNG states + ``meta`` (JSON) to ``path`` atomically."""
    path = Path(path)
    tensors: dict[str, torch.Tensor] = {
        f"model/{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()
    }
    osd = optimizer.state_dict()
    optim_json: dict[str, Any] = {"param_groups": osd["param_groups"], "state": {}}
    for idx, st in osd["state"].items():
        extra = {}
        for name, val in st.items():
            if isinstance(val, torch.Tensor):
                tensors[f"optim/{idx}/{name}"] = val.detach().cpu().contiguous().clone()
            else:
                extra[name] = val
        optim_json["state"][str(idx)] = extra
    rng_t, rng_meta = capture_rng()
    tensors.update({k: v.contiguous() for k, v in rng_t.items()})
    full = {"format": _FORMAT, "meta": meta, "optimizer": optim_json, "rng": rng_meta}
    return atomic_write_bytes(path, save(tensors, metadata={"state": json.dumps(full)}))


def load_state(
    path: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    restore_global_rng: bool = True,
) -> dict[str, Any]:
    """Load a state written by :func:`save_state` into ``model``/``optimizer``; returns meta."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no training state at {path} (nothing to resume)")
    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    except (SafetensorError, OSError) as exc:
        raise ValueError(f"corrupt training state {path}: {exc}") from exc
    try:
        full = json.loads(header["state"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not an EquiGrasp training state") from exc
    if full.get("format") != _FORMAT:
        raise ValueError(f"{path}: unsupported training-state format {full.get('format')!r}")
    ref = next(model.parameters())
    msd = {
        k[len("model/") :]: v.to(ref.device) for k, v in tensors.items() if k.startswith("model/")
    }
    try:
        model.load_state_dict(msd, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path}: the saved model does not match the config: {exc}") from exc
    if optimizer is not None:
        oj = full["optimizer"]
        state: dict[int, dict[str, Any]] = {}
        for idx, extra in oj["state"].items():
            st = dict(extra)
            prefix = f"optim/{idx}/"
            for k, v in tensors.items():
                if k.startswith(prefix):
                    st[k[len(prefix) :]] = v
            state[int(idx)] = st
        optimizer.load_state_dict({"state": state, "param_groups": oj["param_groups"]})
    if restore_global_rng:
        restore_rng({k: v for k, v in tensors.items() if k.startswith("rng/")}, full["rng"])
    return full["meta"]
