"""The README's results table from the JSON files of ``benchmarks/evaluate_shipped.sh``.

Usage: ``python benchmarks/results_table.py [docs/results]`` prints Markdown: EMD and
simulated success per category for the shipped models (the moment-channel ones and earlier
training stages too, when their folders are there: ``EXTRA_ROWS``), their reference rows and
the paper's numbers, then consistency, timing and the real ACRONYM mug.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from equigrasp.evaluate.experiments import PAPER, PAPER_TIMING_MS
from equigrasp.sim.mujoco_sim import SimConfig

CATS = ("laptop", "mug", "bowl", "pencil")
#: (folder, label, training steps): the steps are read from the results' ``provenance``
#: (written by ``equigrasp evaluate``); the number here is used for results that predate it.
EXTRA_ROWS: tuple[tuple[str, str, int], ...] = (
    ("full_so3_moments", "full cloud, so3 aug., moment channels", 29150),
    ("full_so3_moments_stage7", "full cloud, so3 aug., moment channels, stage 7", 24650),
    ("full_so3_moments_stage6", "full cloud, so3 aug., moment channels, stage 6", 20150),
    ("sim_2ms/full_so3_moments", "full cloud, so3 aug., moment channels, stage 6", 20150),
    ("full_so3_moments_stage5", "full cloud, so3 aug., moment channels, stage 5", 15650),
    ("full_so3_moments_stage4", "full cloud, so3 aug., moment channels, stage 4", 11150),
    ("full_so3_moments_stage3_1ms", "full cloud, so3 aug., moment channels, stage 3", 6650),
    ("full_so3_moments_stage3", "full cloud, so3 aug., moment channels, stage 3", 6650),
    ("full_so3_moments_stage2", "full cloud, so3 aug., moment channels, stage 2", 2650),
    ("full_none_moments", "full cloud, no aug., moment channels", 6650),
    ("sim_2ms/full_none_moments", "full cloud, no aug., moment channels", 6650),
    ("full_none_moments_stage2", "full cloud, no aug., moment channels, stage 2", 2650),
    ("partial_none_moments", "partial cloud, no aug., moment channels", 2900),
)


def _sim_tag(res: dict[str, Any] | None) -> str:
    """`` [sim 2 ms]`` for results simulated at another timestep than ``SimConfig``'s
    default (results written before the timestep was recorded were simulated at 2 ms)."""
    dt = ((res or {}).get("settings") or {}).get("sim_timestep", 0.002)
    return "" if dt == SimConfig().timestep else f" [sim {1000 * dt:g} ms]"


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _row(label: str, per_cat: dict[str, Any], key: str, fmt: str) -> str:
    vals = [
        per_cat.get(c, {}).get(key) if isinstance(per_cat.get(c), dict) else per_cat.get(c)
        for c in CATS
    ]
    cells = [format(v, fmt) if v is not None else "-" for v in vals]
    present = [v for v in vals if v is not None]
    mean = format(sum(present) / len(present), fmt) if present else "-"
    return f"| {label} | " + " | ".join(cells) + f" | {mean} |"


def main(root: str = "docs/results") -> int:
    r = Path(root)
    so3, none = _load(r / "full_so3" / "average.json"), _load(r / "full_none" / "average.json")
    part = _load(r / "partial_none" / "partial.json")
    moments = _load(r / "full_so3_moments" / "average.json")
    # not in the paper (no paper rows): moment channels, and earlier stages kept for A/Bs
    extra = [
        (
            f"{label} ({(res.get('provenance') or {}).get('model_steps') or steps} steps)",
            res,
            folder,
        )
        for folder, label, steps in EXTRA_ROWS
        if (res := _load(r / folder / "average.json") or _load(r / folder / "partial.json"))
        is not None
    ]
    lines: list[str] = []
    for key, fmt, title in (
        ("emd", ".3f", "EMD (lower is better)"),
        ("success", ".1f", "simulated success (%)"),
    ):
        # the EMD does not depend on the simulator: no tags, no rows that differ only in it
        def tag(res: dict[str, Any] | None, key: str = key) -> str:
            return _sim_tag(res) if key == "success" else ""

        lines += [
            f"**{title}**",
            "",
            "| model | Laptop | Mug | Bowl | Pencil | mean |",
            "|---|---|---|---|---|---|",
        ]
        for label, res, paper in (
            ("full cloud, so3 aug.", so3, "full_so3"),
            ("full cloud, no aug.", none, "full_none"),
            ("partial cloud, no aug.", part, "partial_none"),
        ):
            if res is None:
                continue
            lines.append(_row(f"ours: {label}{tag(res)}", res["summary"]["per_category"], key, fmt))
            lines.append(_row(f"paper: {label} (ACRONYM)", PAPER[paper][key], key, fmt))
        for label, res, folder in extra:
            if key == "emd" and (folder.startswith("sim_2ms/") or folder.endswith("_1ms")):
                continue  # the same model and draws as another row: the same EMD
            lines.append(_row(f"ours: {label}{tag(res)}", res["summary"]["per_category"], key, fmt))
        for model, res in (("full so3", so3), ("full so3 moments", moments)):
            for name, summ in ((res or {}).get("references") or {}).items():
                label = f"reference, {model}: {name}{tag(res)}"
                lines.append(_row(label, summ["per_category"], key, fmt))
        lines.append("")
    if so3:
        s = so3["settings"]
        n = {c: v["objects"] for c, v in so3["summary"]["per_category"].items()}
        lines.append(
            f"Test split, objects per category {n}, {s['rotations']} rotations each; "
            f"{s['grasps']} grasps per object-rotation for the EMD, {s['sim_grasps']} of them "
            f"simulated; guidance {s['guidance']}, {s['steps']} {s['solver']} steps; "
            f"simulator timestep {1000 * s.get('sim_timestep', 0.002):g} ms unless a row says "
            "otherwise."
        )
        lines.append("")
    for name in ("full_so3", "full_none", "full_so3_moments"):
        c = _load(r / name / "consistency.json")
        if c:
            st = c["stats"]
            emd_means = ", ".join(f"{k} {v['mean']:.3f}" for k, v in st["emd"].items())
            line = (
                f"- consistency ({name}{_sim_tag(c)}, {len(c['rows'])} object-rotations, guidance "
                f"{c['settings']['guidance']}): EMD mean per category {emd_means}; largest "
                f"per-object EMD std over rotations {c['max_emd_std']:.1e} (target <= 1e-4)"
            )
            if "success" in st:
                sm = max(v["max_std"] for v in st["success"].values())
                line += f"; largest per-object success std {sm:.1e} points"
            lines.append(line)
    t = _load(r / "full_so3" / "timing.json")
    if t:
        lines.append(
            f"- timing: {t['sample_ms_median']:.0f} ms per 100 grasps from 1024 points (median "
            f"of {t['settings']['repeats']}, encoder {t['encoder_ms_median']:.0f} ms; "
            f"{t['device']}, {t['threads']} threads); paper "
            f"{PAPER_TIMING_MS['EquiGraspFlow']} ms on an RTX 3090"
        )
    for folder, model in (
        ("acronym_mug", "full_so3"),
        ("sim_2ms/acronym_mug", "full_so3"),
        ("acronym_mug_moments_stage2", "full_so3_moments after stage 2"),
        ("acronym_mug_moments_stage3", "full_so3_moments after stage 3"),
        ("acronym_mug_moments_stage4", "full_so3_moments after stage 4"),
        ("acronym_mug_moments_stage5", "full_so3_moments after stage 5"),
        ("sim_2ms/acronym_mug_moments", "full_so3_moments after stage 6"),
        ("acronym_mug_moments_stage6", "full_so3_moments after stage 6"),
        ("acronym_mug_moments_stage7", "full_so3_moments after stage 7"),
        ("acronym_mug_moments", "full_so3_moments"),
    ):
        a = _load(r / folder / "average.json")
        if a:
            m = a["summary"]["per_category"]["mug"]
            lines.append(
                f"- real ACRONYM mug ({model}{_sim_tag(a)}; not in training, 3 rotations): EMD "
                f"{m['emd']:.3f}, simulated success {m['success']:.1f}%"
            )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(*sys.argv[1:]))
