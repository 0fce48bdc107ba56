"""Several models side by side: the paper's Table 1 (EMD and simulated success per
category), Table 4 (sampling time) and Fig. 5 (EMD over rotations).

``equigrasp evaluate --compare LABEL=MODEL ...`` (:mod:`equigrasp.cli.evaluate`) runs the
``average``, ``consistency`` and ``timing`` experiments of every model into
``OUT/models/<LABEL>/`` and then calls :func:`write_comparison`, which reads those results
and writes ``OUT/compare.json``, ``compare.md`` and ``compare_fig5.png``. This module holds
what does not run an experiment: the ``LABEL=MODEL`` syntax, the identity of a saved model
(its files' digest, the augmentation it was trained with), whether a result already written
can be reused, the machine's matmul speed and the comparison's tables and picture.
"""

from __future__ import annotations

import hashlib
import json
import re
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from equigrasp.evaluate.experiments import PAPER, PAPER_TIMING_MS
from equigrasp.evaluate.report import _fmt, _sampler

__all__ = [
    "MATMUL_SHAPE",
    "augmentation_of",
    "matmul_gflops",
    "model_digest",
    "parse_compare",
    "reusable",
    "split_precision",
    "write_comparison",
]

#: ``(m, k, n)`` of the float32 matmul whose speed Table 4 reports: ``(m, k) @ (k, n)``, the
#: shape of ``benchmarks/bench_core.py``'s matmul scenario.
MATMUL_SHAPE = (4096, 2048, 2048)
_LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*\Z")


def parse_compare(specs: Sequence[str]) -> list[tuple[str, str]]:
    """``["ours=full", "gn=runs/gn/best"]`` -> ``[("ours", "full"), ("gn", "runs/gn/best")]``.

    A label names the model's row and its results folder: letters, digits, ``.``, ``_``,
    ``+`` and ``-``, starting with a letter or digit.

    Raises:
        ValueError: (one line) an item without ``=``, an empty or unsafe label, an empty
            model, a label given twice, or no item at all.
    """
    if not specs:
        raise ValueError("--compare needs at least one LABEL=MODEL")
    out: list[tuple[str, str]] = []
    for spec in specs:
        label, sep, model = spec.partition("=")
        label, model = label.strip(), model.strip()
        if not sep or not model:
            raise ValueError(f"--compare takes LABEL=MODEL items, got {spec!r}")
        if not _LABEL.match(label):
            raise ValueError(
                f"--compare {spec!r}: the label must be letters, digits, '.', '_', '+' or '-' "
                "(starting with a letter or digit)"
            )
        if any(label == seen for seen, _ in out):
            raise ValueError(f"--compare: the label {label!r} is given twice")
        out.append((label, model))
    return out


def split_precision(model: str, precisions: Sequence[str]) -> tuple[str, str | None]:
    """``"se3dif_so3@bf16"`` -> ``("se3dif_so3", "bf16")``: a ``--compare`` model with its own
    sampling precision (one of ``precisions``); ``(model, None)`` without an ``@`` suffix.

    Raises:
        ValueError: (one line) an ``@`` suffix that is not one of ``precisions``.
    """
    base, sep, precision = model.rpartition("@")
    if not sep:
        return model, None
    if precision not in precisions or not base:
        raise ValueError(f"the part after '@' must be a precision, one of {tuple(precisions)}")
    return base, precision


def model_digest(model_dir: str | Path) -> str:
    """SHA-256 of a saved model: its ``model.safetensors`` and its ``config.json`` without the
    ``card`` (the weights and the config that builds them). Equal digests, the same model;
    editing the card (its description and results) leaves the digest, and so the results
    recorded under it, as they are."""
    h = hashlib.sha256()
    for name in ("config.json", "model.safetensors"):
        path = Path(model_dir) / name
        h.update(name.encode() + b"\0")
        if not path.is_file():
            continue
        if name == "config.json":
            saved = json.loads(path.read_text())
            saved.pop("card", None)
            h.update(json.dumps(saved, sort_keys=True, separators=(",", ":")).encode())
            continue
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def augmentation_of(saved: dict[str, Any]) -> str:
    """The training augmentation (``so3`` / ``none``) of a model's ``config.json`` content
    ``saved``: ``metadata.train_config.data.augmentation``, else the first word of the
    card's ``augmentation``; ``"?"`` when neither says."""
    meta = saved.get("metadata") or {}
    data = (meta.get("train_config") or {}).get("data") or {}
    if data.get("augmentation"):
        return str(data["augmentation"])
    card = saved.get("card") or {}
    word = re.match(r"\s*([A-Za-z0-9]+)", str(card.get("augmentation") or ""))
    return word.group(1) if word else "?"


def reusable(path: str | Path, request: dict[str, Any]) -> bool:
    """Whether the result JSON ``path`` was written for exactly ``request`` (its
    ``"request"`` entry; see :mod:`equigrasp.cli.evaluate`); a missing or unreadable file is
    not."""
    p = Path(path)
    if not p.is_file():
        return False
    try:
        return json.loads(p.read_text()).get("request") == request
    except (json.JSONDecodeError, AttributeError, OSError):
        return False


def matmul_gflops(
    repeats: int = 5,
    device: Any = None,
    shape: tuple[int, int, int] | None = None,
    dtype: Any = None,
) -> dict[str, Any]:
    """The matmul speed of ``device`` (default CPU) in ``dtype`` (default float32):
    ``(m, k) @ (k, n)`` of ``shape`` (default :data:`MATMUL_SHAPE`), one warm-up, then the
    median of ``repeats``.

    Returns ``{"gflops", "seconds", "shape", "repeats", "device", "threads"}``.
    """
    import torch

    m, k, n = shape or MATMUL_SHAPE
    dev = torch.device(device or "cpu")
    g = torch.Generator().manual_seed(0)
    dt = dtype or torch.float32
    a = torch.randn(m, k, generator=g).to(dev, dt)
    b = torch.randn(k, n, generator=g).to(dev, dt)

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    a @ b
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        sync()
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    return {
        "gflops": 2.0 * m * k * n / t / 1e9,
        "seconds": t,
        "shape": [m, k, n],
        "repeats": repeats,
        "device": str(dev) if dev.type != "cuda" else torch.cuda.get_device_name(dev),
        "threads": torch.get_num_threads(),
    }


def _categories(results: dict[str, dict[str, Any]], experiment: str) -> list[str]:
    """The categories of every model's ``experiment`` result, in the first model's order."""
    cats: list[str] = []
    for res in results.values():
        r = res[experiment]
        per = r["summary"]["per_category"] if experiment == "average" else r["stats"]["emd"]
        cats += [c for c in per if c not in cats]
    return cats


def _rotation_spread(res: dict[str, Any]) -> dict[str, dict[str, list[float]]]:
    """Per category, a consistency result's EMD of every row (``emd``) and each object's
    std over its rotations (``object_std``)."""
    import numpy as np

    by: dict[tuple[str, str], list[float]] = {}
    for r in res["rows"]:
        if r.get("emd") is not None:
            by.setdefault((r["category"], r["name"]), []).append(float(r["emd"]))
    out: dict[str, dict[str, list[float]]] = {}
    for (cat, _), vals in by.items():
        e = out.setdefault(cat, {"emd": [], "object_std": []})
        e["emd"] += vals
        e["object_std"].append(float(np.std(vals)))
    return out


def _comparison(models: list[dict[str, Any]], matmul: dict[str, Any]) -> dict[str, Any]:
    """The content of ``compare.json`` from the models' entries (label, model, type,
    augmentation, and their ``average``, ``consistency`` and ``timing`` result JSONs)."""
    results = {m["label"]: m for m in models}
    first = models[0]
    table1 = {}
    fig5 = {}
    table4 = {}
    for label, m in results.items():
        avg, cons, tim = m["average"], m["consistency"], m["timing"]
        table1[label] = {
            "per_category": {
                c: {k: v.get(k) for k in ("emd", "success", "objects")}
                for c, v in avg["summary"]["per_category"].items()
            },
            "mean": avg["summary"]["mean"],
        }
        fig5[label] = {
            "emd": cons["stats"]["emd"],
            "max_emd_std": cons["max_emd_std"],
            "per_category": _rotation_spread(cons),
        }
        table4[label] = {
            "sample_ms_median": tim["sample_ms_median"],
            "encoder_ms_median": tim.get("encoder_ms_median"),
            "grasps": tim["settings"]["grasps"],
            "points": tim["settings"]["points"],
            "repeats": tim["settings"]["repeats"],
            "device": tim["device"],
            "threads": tim["threads"],
            "precision": tim["settings"].get("precision", "full"),
        }
    return {
        "format": "equigrasp-compare-v1",
        "models": [
            {
                k: m[k]
                for k in ("label", "model", "model_dir", "type", "augmentation", "model_steps")
            }
            for m in models
        ],
        "settings": {
            "split": first["average"].get("split"),
            "data_source": (first["average"].get("provenance") or {}).get("data_source"),
            "data_root": (first["average"].get("provenance") or {}).get("data_root"),
            "average": {label: m["average"]["settings"] for label, m in results.items()},
            "consistency": {label: m["consistency"]["settings"] for label, m in results.items()},
        },
        "table1": table1,
        "table4": {"models": table4, "matmul_float32": matmul, "paper_ms": PAPER_TIMING_MS},
        "fig5": fig5,
    }


def _table1_md(comp: dict[str, Any], cats: list[str]) -> list[str]:
    t1 = comp["table1"]
    sim = any(
        e["per_category"].get(c, {}).get("success") is not None for e in t1.values() for c in cats
    )
    keys = [("emd", "EMD", 4)] + ([("success", "succ. %", 2)] if sim else [])
    head = ["model", "type", "train aug"]
    head += [f"{c.capitalize()} {name}" for c in cats for _, name, _ in keys]
    head += [f"mean {name}" for _, name, _ in keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in comp["models"]:
        e = t1[m["label"]]
        cells = [m["label"], m["type"], m["augmentation"]]
        cells += [_fmt(e["per_category"].get(c, {}).get(k), d) for c in cats for k, _, d in keys]
        cells += [_fmt(e["mean"].get(k), d) for k, _, d in keys]
        lines.append("| " + " | ".join(cells) + " |")
    for aug in dict.fromkeys(m["augmentation"] for m in comp["models"]):
        ref = PAPER.get(f"full_{aug}")
        if ref is None:
            continue
        cells = ["EquiGraspFlow (paper, ACRONYM)", "equigraspflow", aug]
        cells += [_fmt(ref[k].get(c), d) for c in cats for k, _, d in keys]
        for k, _, d in keys:
            vals = [ref[k][c] for c in cats if c in ref[k]]
            cells.append(_fmt(sum(vals) / len(vals) if vals else None, d))
        lines.append("| " + " | ".join(cells) + " |")
    if not sim:
        lines += ["", "Not simulated (--no-sim): EMD only."]
    return lines


def _objects_per_category(rows: list[dict[str, Any]]) -> dict[str, int]:
    """``{category: number of distinct objects}`` of an experiment's rows."""
    names: dict[str, set[str]] = {}
    for r in rows:
        names.setdefault(r["category"], set()).add(r["name"])
    return {c: len(v) for c, v in names.items()}


def _settings_line(res: dict[str, Any]) -> str:
    s = res["settings"]
    sim = f"{s['sim_grasps']} simulated" if s.get("sim") else "not simulated"
    return f"{s['grasps']} grasps per object-rotation, {sim}"


def _markdown(comp: dict[str, Any], models: list[dict[str, Any]], png_name: str) -> str:
    by = {m["label"]: m for m in models}
    first = models[0]
    cats1 = _categories(by, "average")
    cats5 = _categories(by, "consistency")
    s = comp["settings"]
    data = (s["data_source"] or "?") + (f" {s['data_root']}" if s.get("data_root") else "")
    objects = {c: v["objects"] for c, v in first["average"]["summary"]["per_category"].items()}
    samplers = "; ".join(f"{m['label']}: {_sampler(m['average']['settings'])}" for m in models)
    lines = [
        "# Comparison: Table 1, Table 4 and Fig. 5",
        "",
        f"Test objects: {data}, split {s['split']}, objects per category {objects}. "
        f"Samplers: {samplers}. Per-model results in models/<label>/.",
        "",
        f"## Table 1: EMD (lower is better) and simulated success rate "
        f"({first['average']['settings']['rotations']} rotations per object)",
        "",
        f"{_settings_line(first['average'])}.",
        "",
        *_table1_md(comp, cats1),
        "",
    ]
    t4 = comp["table4"]
    mm = t4["matmul_float32"]
    m_, k_, n_ = mm["shape"]
    some = next(iter(t4["models"].values()))
    lines += [
        f"## Table 4: sampling time ({some['grasps']} grasps from one {some['points']}-point "
        "cloud, median of "
        f"{some['repeats']} runs, the models one after another in one process)",
        "",
        "| model | type | precision | ms per 100 grasps | encoder ms | device | threads | "
        "float32 matmul GFLOP/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in comp["models"]:
        e = t4["models"][m["label"]]
        per100 = e["sample_ms_median"] * 100.0 / e["grasps"]
        lines.append(
            f"| {m['label']} | {m['type']} | {e.get('precision', 'full')} | {per100:.2f} "
            f"| {_fmt(e['encoder_ms_median'], 2)} "
            f"| {e['device']} | {e['threads']} | {mm['gflops']:.1f} |"
        )
    for name, ms in t4["paper_ms"].items():
        lines.append(f"| {name} (paper) | - | - | {ms:.2f} | - | RTX 3090 | - | - |")
    lines += [
        "",
        f"Matmul: float32 ({m_}x{k_}) @ ({k_}x{n_}) on "
        f"{mm['device']}, {mm['threads']} threads, median of {mm['repeats']}, measured in this "
        "run (the machine's speed, to set these times against other machines).",
        "",
        f"## Fig. 5: EMD over {first['consistency']['settings']['rotations']} rotations "
        "(same random draws at every rotation)",
        "",
        f"Objects per category {_objects_per_category(first['consistency']['rows'])}; "
        f"{_settings_line(first['consistency'])}.",
        "",
        f"![EMD over rotations]({png_name})",
        "",
        "| model | "
        + " | ".join(f"{c.capitalize()} mean ± std" for c in cats5)
        + " | largest per-object EMD std |",
        "|" + "---|" * (len(cats5) + 2),
    ]
    for m in comp["models"]:
        e = comp["fig5"][m["label"]]
        cells = [
            f"{_fmt(e['emd'][c]['mean'], 4)} ± {e['emd'][c]['std']:.2e}" if c in e["emd"] else "-"
            for c in cats5
        ]
        lines.append(f"| {m['label']} | " + " | ".join(cells) + f" | {e['max_emd_std']:.3e} |")
    lines += [
        "",
        "std: over an object's rotations, averaged over the category's objects; an exactly "
        "equivariant model has 0 up to rounding.",
    ]
    return "\n".join(lines) + "\n"


def _fig5_png(comp: dict[str, Any], path: Path) -> None:
    """Per category: each model's EMD at every rotation of every object (box + points), and
    below it each object's EMD std over its rotations (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    labels = [m["label"] for m in comp["models"]]
    cats: list[str] = []
    for e in comp["fig5"].values():
        cats += [c for c in e["per_category"] if c not in cats]
    fig, axes = plt.subplots(
        2, len(cats), figsize=(max(3.2 * len(cats), 4.0), 6.0), squeeze=False, sharex=True
    )
    rng = np.random.default_rng(0)
    x = np.arange(1, len(labels) + 1)
    for j, c in enumerate(cats):
        top, bottom = axes[0, j], axes[1, j]
        data = [comp["fig5"][lab]["per_category"].get(c, {}).get("emd", []) for lab in labels]
        top.boxplot(data, positions=x, widths=0.5, showfliers=False)
        for i, vals in enumerate(data):
            top.scatter(
                x[i] + rng.uniform(-0.15, 0.15, len(vals)), vals, s=6, alpha=0.6, color=f"C{i}"
            )
            s = comp["fig5"][labels[i]]["per_category"].get(c, {}).get("object_std", [])
            bottom.scatter(
                x[i] + rng.uniform(-0.15, 0.15, len(s)),
                np.maximum(s, 1e-9),
                s=10,
                alpha=0.8,
                color=f"C{i}",
            )
        top.set_title(c.capitalize())
        bottom.set_yscale("log")
        bottom.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
        if j == 0:
            top.set_ylabel("EMD at each rotation")
            bottom.set_ylabel("per-object EMD std\nover rotations")
    fig.suptitle("EMD over rotations (Fig. 5 layout)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_comparison(
    models: list[dict[str, Any]], matmul: dict[str, Any], out_dir: str | Path
) -> dict[str, Path]:
    """Write ``compare.json``, ``compare.md`` and ``compare_fig5.png`` into ``out_dir``.

    ``models``: one entry per model, in table order, with ``label``, ``model`` (as named),
    ``model_dir``, ``type``, ``augmentation``, ``model_steps`` and the result JSONs
    ``average``, ``consistency`` and ``timing`` (as :func:`~equigrasp.evaluate.report.write_report`
    writes them); ``matmul``: :func:`matmul_gflops` of the run. Returns the paths.
    """
    from equigrasp._io import atomic_write, atomic_write_bytes

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    comp = _comparison(models, matmul)
    paths = {
        "json": out / "compare.json",
        "md": out / "compare.md",
        "png": out / "compare_fig5.png",
    }
    atomic_write(paths["png"], lambda p: _fig5_png(comp, p))
    atomic_write_bytes(paths["json"], json.dumps(comp, indent=1).encode())
    atomic_write_bytes(paths["md"], _markdown(comp, models, paths["png"].name).encode())
    return paths
