"""The README's results table from the JSON files of ``make results``.

Usage: ``python benchmarks/results_table.py [docs/results]`` prints Markdown:

1. simulated success per category, mean success and mean EMD of every shipped model on the
   test split of the built-in benchmark (``<root>/<model>/average.json``, or ``partial.json``
   for the partial-view model), the paper's rows and the reference rows (ground truth, no
   guidance, untrained), and a row pointing to the real-object set;
2. the EMD per category for the same rows;
3. one line each for the evaluation seeds, consistency, timing and the real ACRONYM mug.

A model whose results are missing is left out.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from equigrasp.evaluate.experiments import PAPER, PAPER_TIMING_MS
from equigrasp.sim.mujoco_sim import SimConfig

CATS = ("laptop", "mug", "bowl", "pencil")
#: (folder under the results root, experiment, description) of each shipped model.
MODELS: tuple[tuple[str, str, str], ...] = (
    ("full", "average", "moment channels, SO(3) aug. (default)"),
    ("full/filtered", "average", "3 mm collision filter (`predict`'s default)"),
    ("full_noaug", "average", "moment channels, no aug."),
    ("partial", "partial", "partial clouds, moment channels, no aug."),
    ("paper_so3", "average", "paper architecture, SO(3) aug."),
    ("paper_noaug", "average", "paper architecture, no aug."),
)
#: (key of ``PAPER``, label) of the paper's rows (its ACRONYM numbers, Isaac Gym success).
PAPER_ROWS: tuple[tuple[str, str], ...] = (
    ("full_so3", "paper: full cloud, SO(3) aug."),
    ("full_none", "paper: full cloud, no aug."),
    ("partial_none", "paper: partial cloud, no aug."),
)
#: (model folder, reference name in its ``average.json``, label) of the reference rows.
REFERENCE_ROWS: tuple[tuple[str, str, str], ...] = (
    ("full", "ground truth (held-out successful grasps)", "ground truth: held-out labels"),
    ("full", "no guidance (beta = 1)", "`full` without guidance"),
    ("paper_so3", "no guidance (beta = 1)", "`paper_so3` without guidance"),
    ("full", "untrained (same architecture)", "untrained model"),
)
REAL_SET_ROW = "| real-object set | see [docs/results/real](docs/results/real/) | | | | | | |"


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _sim_tag(res: dict[str, Any] | None) -> str:
    """`` [sim 2 ms]`` for results simulated at another timestep than ``SimConfig``'s default."""
    dt = ((res or {}).get("settings") or {}).get("sim_timestep", 0.002)
    return "" if dt == SimConfig().timestep else f" [sim {1000 * dt:g} ms]"


def _value(per_cat: dict[str, Any], cat: str, key: str) -> float | None:
    v = per_cat.get(cat)
    return v.get(key) if isinstance(v, dict) else v


def _mean(per_cat: dict[str, Any], key: str) -> float | None:
    vals = [v for c in CATS if (v := _value(per_cat, c, key)) is not None]
    return sum(vals) / len(vals) if vals else None


def _fmt(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _shipped_steps(name: str) -> int | None:
    """The shipped model's training steps over all its runs (its card), if it is shipped."""
    cfg = Path(__file__).resolve().parents[1] / "src/equigrasp/assets/models" / name / "config.json"
    if not cfg.is_file():
        return None
    return json.loads(cfg.read_text()).get("card", {}).get("training_steps")


def _rows(root: Path) -> list[tuple[str, str, dict[str, Any], dict[str, Any] | None]]:
    """``(label, steps, per-category summary, result)`` of every row, in table order."""
    rows: list[tuple[str, str, dict[str, Any], dict[str, Any] | None]] = []
    for folder, exp, desc in MODELS:
        res = _load(root / folder / f"{exp}.json")
        if res is not None:
            steps = str(
                _shipped_steps(folder) or (res.get("provenance") or {}).get("model_steps") or "-"
            )
            label = f"`{folder}`: {desc}{_sim_tag(res)}"
            rows.append((label, steps, res["summary"]["per_category"], res))
    for key, label in PAPER_ROWS:
        if key in PAPER:
            per_cat = {c: {k: PAPER[key][k].get(c) for k in ("emd", "success")} for c in CATS}
            rows.append((f"{label} (ACRONYM)", "100000", per_cat, None))
    for folder, name, label in REFERENCE_ROWS:
        res = _load(root / folder / "average.json")
        ref = ((res or {}).get("references") or {}).get(name)
        if ref is not None:
            rows.append((f"reference: {label}{_sim_tag(res)}", "", ref["per_category"], res))
    return rows


def main(root: str = "docs/results") -> int:
    r = Path(root)
    rows = _rows(r)
    lines = [
        "| model | training steps | Laptop | Mug | Bowl | Pencil | mean success (%) | mean EMD |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, steps, per_cat, _ in rows:
        cells = [_fmt(_value(per_cat, c, "success"), ".1f") for c in CATS]
        mean_s, mean_e = _fmt(_mean(per_cat, "success"), ".1f"), _fmt(_mean(per_cat, "emd"), ".3f")
        lines.append(f"| {label} | {steps} | " + " | ".join(cells) + f" | {mean_s} | {mean_e} |")
    lines += [REAL_SET_ROW, ""]
    full = _load(r / "full" / "average.json")
    if full:
        s = full["settings"]
        n = {c: v["objects"] for c, v in full["summary"]["per_category"].items()}
        lines += [
            f"Simulated success (%) per category. Test split, objects per category {n}, "
            f"{s['rotations']} rotations each; {s['grasps']} grasps per object-rotation for the "
            f"EMD, {s['sim_grasps']} of them simulated; guidance {s['guidance']}, {s['steps']} "
            f"{s['solver']} steps; simulator timestep {1000 * s.get('sim_timestep', 0.002):g} ms.",
            "",
        ]
    lines += [
        "**EMD per category (lower is better)**",
        "",
        "| model | Laptop | Mug | Bowl | Pencil | mean |",
        "|---|---|---|---|---|---|",
    ]
    for label, _, per_cat, _ in rows:
        cells = [_fmt(_value(per_cat, c, "emd"), ".3f") for c in CATS]
        lines.append(
            f"| {label} | " + " | ".join(cells) + f" | {_fmt(_mean(per_cat, 'emd'), '.3f')} |"
        )
    lines.append("")
    for sub in ("three_seeds", "five_seeds"):
        comb = _load(r / "full" / "seeds" / sub / "average_seeds.json")
        if comb:
            pc = comb["summary"]["per_category"]
            cells = ", ".join(f"{c} {pc[c]['success']['mean']:.1f}" for c in CATS if c in pc)
            seeds = ", ".join(str(x) for x in comb["seeds"])
            lines.append(f"- `full`, success (%) averaged over seeds {seeds}: {cells}")
    for folder, _, _ in MODELS:
        c = _load(r / folder / "consistency.json")
        if c:
            st = c["stats"]
            line = (
                f"- consistency (`{folder}`{_sim_tag(c)}, {len(c['rows'])} object-rotations, "
                f"guidance {c['settings']['guidance']}): largest per-object EMD std over "
                f"rotations {c['max_emd_std']:.1e} (target <= 1e-4)"
            )
            if "success" in st:
                sm = max(v["max_std"] for v in st["success"].values())
                line += f"; largest per-object success std {sm:.1e} points"
            lines.append(line)
    for folder, _, _ in MODELS:
        t = _load(r / folder / "timing.json")
        if t:
            lines.append(
                f"- timing (`{folder}`): {t['sample_ms_median']:.0f} ms per 100 grasps from 1024 "
                f"points (median of {t['settings']['repeats']}, encoder "
                f"{t['encoder_ms_median']:.0f} ms; {t['device']}, {t['threads']} threads); paper "
                f"{PAPER_TIMING_MS['EquiGraspFlow']} ms on an RTX 3090"
            )
    for folder, _, _ in MODELS:
        a = _load(r / folder / "acronym_mug" / "average.json")
        if a:
            m = a["summary"]["per_category"]["mug"]
            lines.append(
                f"- real ACRONYM mug (`{folder}`{_sim_tag(a)}; not in training, 3 rotations): "
                f"EMD {m['emd']:.3f}, simulated success {m['success']:.1f}%"
            )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(*sys.argv[1:]))
