"""Grasp quality of the shipped default model against the ODE solver, step count and precision.

Runs ``equigrasp evaluate``'s average experiment (EMD and simulated success, test split,
Super-Fibonacci rotations) once per ``(precision, solver, steps)`` setting, all with the same
seed (so every setting sees the same clouds, rotations and prior samples: the comparison is
paired), and writes into ``--out``:

* ``results.json``: every setting's per-(object, rotation) rows and summary; settings
  already there are skipped, so an interrupted sweep resumes;
* ``results.md``: per setting the mean EMD and success, their differences from the
  reference (``full`` precision, ``rkmk4``, 20 steps) and the paired standard error of
  those differences over (object, rotation) rows.

Usage (the full check of docs/speed.md; the reduced one uses ``--objects 2``)::

    python benchmarks/solver_steps.py --objects 5 --seed 0 \\
        --solvers rkmk4,euler --steps 20,12,10,8,6,4 --precisions full,bf16 \\
        --out docs/results/solver_steps/objects5_seed0
    python benchmarks/solver_steps.py --combine docs/results/solver_steps/objects5_seed{0,1,2} \\
        --out docs/results/solver_steps/objects5.md
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

REFERENCE = ("full", "rkmk4", 20)
SUCCESS_BAR = 0.5  # points of simulated success a faster default may lose, on every seed
EMD_BAR = 0.005  # EMD it may gain


def _default_model() -> str:
    from equigrasp.pretrained import MODELS_DIR

    for name in ("full", "full_so3_moments"):
        if (MODELS_DIR / name / "config.json").is_file():
            return str(MODELS_DIR / name)
    raise FileNotFoundError(f"no shipped default model (full or full_so3_moments) in {MODELS_DIR}")


def _ints(text: str, name: str) -> list[int]:
    try:
        vals = [int(s) for s in text.split(",") if s.strip()]
    except ValueError as exc:
        raise ValueError(f"{name} must be comma-separated integers, got {text!r}") from exc
    if not vals or min(vals) < 1:
        raise ValueError(f"{name} must list positive integers, got {text!r}")
    return vals


def _key(precision: str, solver: str, steps: int) -> str:
    return f"{precision}/{solver}/{steps}"


def _field_evals(key: str) -> int:
    """Field evaluations of one setting ``precision/solver/steps`` (RKMK4: 4 per step)."""
    _, solver, steps = key.split("/")
    return int(steps) * (4 if solver == "rkmk4" else 1)


def _paired(rows: list[dict[str, Any]], ref: list[dict[str, Any]], key: str) -> tuple[float, float]:
    """Mean and standard error of ``row[key] - ref[key]`` over matching (name, rotation) rows."""
    base = {(r["name"], r["rotation_index"], r["view_index"]): r[key] for r in ref}
    diffs = [
        float(r[key]) - float(base[(r["name"], r["rotation_index"], r["view_index"])])
        for r in rows
        if r.get(key) is not None
    ]
    if not diffs:
        return math.nan, math.nan
    d = np.asarray(diffs)
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
    return float(d.mean()), se


def write_markdown(results: dict[str, Any], path: Path) -> None:
    """The sweep's table (see the module docstring)."""
    ref = results["runs"].get(_key(*REFERENCE))
    lines = [
        "# Grasp quality against solver, steps and precision",
        "",
        f"Model `{results['model']}`; {results['objects']} test objects per category of "
        f"benchmark {results['data_root']}, {results['rotations']} rotations"
        + (
            f" x {results['views']} rendered partial views"
            if results.get("cloud") == "partial"
            else ""
        )
        + ", seed "
        f"{results['seed']}, {results['grasps']} grasps per object-rotation (all simulated), "
        f"guidance {results['guidance']}. Differences are paired (same clouds, rotations and "
        "prior samples) against full precision, rkmk4, 20 steps; +- is the standard error "
        "of the mean difference over (object, rotation) rows.",
        "",
        "| precision | solver | steps | field evals | EMD | d EMD | success % | d success |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, run in results["runs"].items():
        precision, solver, steps = key.split("/")
        evals = _field_evals(key)
        mean = run["summary"]["mean"]
        if ref is not None:
            de, se_e = _paired(run["rows"], ref["rows"], "emd")
            ds, se_s = _paired(run["rows"], ref["rows"], "success")
            d_emd, d_succ = f"{de:+.4f} +- {se_e:.4f}", f"{ds:+.2f} +- {se_s:.2f}"
        else:
            d_emd = d_succ = "n/a"
        lines.append(
            f"| {precision} | {solver} | {steps} | {evals} | {mean['emd']:.4f} | {d_emd} | "
            f"{mean['success']:.2f} | {d_succ} |"
        )
    lines += ["", "Per category (EMD / success %):", ""]
    cats = list(next(iter(results["runs"].values()))["summary"]["per_category"])
    lines.append("| setting | " + " | ".join(cats) + " |")
    lines.append("|---|" + "---|" * len(cats))
    for key, run in results["runs"].items():
        pc = run["summary"]["per_category"]
        cells = [f"{pc[c]['emd']:.4f} / {pc[c]['success']:.2f}" for c in cats]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def combine_markdown(dirs: list[Path], path: Path) -> dict[str, Any]:
    """One table over several seeds' sweeps (``results.json`` in each of ``dirs``).

    Per setting and seed: the paired differences from the reference and their standard
    errors; the setting passes when on every seed its success is at most ``SUCCESS_BAR``
    points below the reference and its EMD at most ``EMD_BAR`` above. Returns
    ``{setting: {"seeds": [...], "passes": bool}}``.
    """
    sweeps = [json.loads((d / "results.json").read_text()) for d in dirs]
    for d, sw in zip(dirs, sweeps, strict=True):
        if _key(*REFERENCE) not in sw["runs"]:
            raise ValueError(f"{d}: no reference run {_key(*REFERENCE)} to compare with")
    keys = [k for k in sweeps[0]["runs"] if all(k in sw["runs"] for sw in sweeps)]
    first = sweeps[0]
    lines = [
        "# Grasp quality against solver and steps, over seeds",
        "",
        f"Model `{first['model']}`; {first['objects']} test objects per category of benchmark "
        f"{first['data_root']}, {first['rotations']} rotations, {first['grasps']} grasps per "
        f"object-rotation (all simulated), guidance {first['guidance']}; seeds "
        + ", ".join(str(sw["seed"]) for sw in sweeps)
        + ". Each cell: the paired difference from full precision, rkmk4, 20 steps at that "
        "seed, +- its standard error over (object, rotation) rows. A setting passes when on "
        f"every seed success is at most {SUCCESS_BAR} points below the reference and EMD at "
        f"most {EMD_BAR} above.",
        "",
        "| setting | field evals | "
        + " | ".join(f"seed {sw['seed']}: d success / d EMD" for sw in sweeps)
        + " | mean d success | mean d EMD | passes |",
        "|---|---|" + "---|" * len(sweeps) + "---|---|---|",
    ]
    verdicts: dict[str, Any] = {}
    for key in keys:
        evals = _field_evals(key)
        cells, per_seed = [], []
        for sw in sweeps:
            ref = sw["runs"][_key(*REFERENCE)]["rows"]
            ds, se_s = _paired(sw["runs"][key]["rows"], ref, "success")
            de, se_e = _paired(sw["runs"][key]["rows"], ref, "emd")
            per_seed.append(
                {
                    "seed": sw["seed"],
                    "d_success": ds,
                    "se_success": se_s,
                    "d_emd": de,
                    "se_emd": se_e,
                }
            )
            cells.append(f"{ds:+.2f} +- {se_s:.2f} / {de:+.4f} +- {se_e:.4f}")
        ok = all(r["d_success"] >= -SUCCESS_BAR and r["d_emd"] <= EMD_BAR for r in per_seed)
        verdicts[key] = {"seeds": per_seed, "passes": ok}
        mean_s = float(np.mean([r["d_success"] for r in per_seed]))
        mean_e = float(np.mean([r["d_emd"] for r in per_seed]))
        lines.append(
            f"| {key} | {evals} | "
            + " | ".join(cells)
            + f" | {mean_s:+.2f} | {mean_e:+.4f} | {'yes' if ok else 'no'} |"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return verdicts


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", help="model folder (default: the shipped full-cloud model)")
    ap.add_argument("--objects", type=int, default=2, help="test objects per category")
    ap.add_argument("--rotations", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solvers", default="rkmk4,euler")
    ap.add_argument("--steps", default="20,12,10,8,6,4")
    ap.add_argument("--precisions", default="full", help="comma-separated: full, bf16")
    ap.add_argument("--guidance", type=float, default=2.0)
    ap.add_argument("--grasps", type=int, default=100)
    ap.add_argument("--data-root", default="v1", help="benchmark version of the test labels")
    ap.add_argument(
        "--cloud",
        choices=("full", "partial"),
        default="full",
        help="full clouds, or rendered partial views (--views per rotation; for `partial`)",
    )
    ap.add_argument("--views", type=int, default=3, help="partial views per rotation")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument(
        "--combine",
        type=Path,
        nargs="+",
        metavar="DIR",
        help="instead of sweeping: one table over these sweeps' folders (seeds), to --out (.md)",
    )
    args = ap.parse_args(argv)
    if args.combine:
        for d in args.combine:
            if not (d / "results.json").is_file():
                raise FileNotFoundError(f"--combine: no results.json in {d}")
        combine_markdown(list(args.combine), args.out)
        return

    solvers = [s for s in args.solvers.split(",") if s]
    precisions = [s for s in args.precisions.split(",") if s]
    steps = _ints(args.steps, "--steps")
    if args.objects < 1:
        raise ValueError(f"--objects must be positive, got {args.objects}")
    for s in solvers:
        if s not in ("rkmk4", "euler"):
            raise ValueError(f"--solvers: unknown solver {s!r} (rkmk4, euler)")
    for p in precisions:
        if p not in ("full", "bf16"):
            raise ValueError(f"--precisions: unknown precision {p!r} (full, bf16)")

    import torch

    from equigrasp.cli.evaluate import _model_metadata
    from equigrasp.config import DEFAULTS, apply_overrides, merge
    from equigrasp.core.model import EquiGraspFlow
    from equigrasp.data.names import pick_per_category
    from equigrasp.data.sources import load_records
    from equigrasp.evaluate.experiments import EvalSettings, run_average

    torch.set_num_threads(args.threads)
    model_dir = Path(args.model) if args.model else Path(_default_model())
    saved = _model_metadata(model_dir).get("train_config") or {}
    cfg = apply_overrides(merge(copy.deepcopy(DEFAULTS), saved), [f"data.root={args.data_root}"])
    d = cfg["data"]
    records = pick_per_category(load_records(d, ["test"])["test"], args.objects)
    model = EquiGraspFlow.from_pretrained(model_dir).eval()

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "results.json"
    results: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {}
    results.update(
        model=str(model_dir.name),
        objects=args.objects,
        rotations=args.rotations,
        seed=args.seed,
        guidance=args.guidance,
        grasps=args.grasps,
        data_root=args.data_root,
        views=args.views,
    )
    if results.get("runs") and results.get("cloud", "full") != args.cloud:
        raise ValueError(f"{path} holds a sweep on {results['cloud']} clouds, not {args.cloud}")
    results["cloud"] = args.cloud
    results.setdefault("runs", {})
    plan = [(p, s, n) for p in precisions for s in solvers for n in steps]
    if REFERENCE not in plan and _key(*REFERENCE) not in results["runs"]:
        plan.insert(0, REFERENCE)
    for precision, solver, n in plan:
        key = _key(precision, solver, n)
        if key in results["runs"]:
            continue
        settings = EvalSettings(
            grasps=args.grasps,
            sim_grasps=args.grasps,
            guidance=args.guidance,
            steps=n,
            solver=solver,
            seed=args.seed,
        )
        model.precision = precision
        t = time.perf_counter()
        res = run_average(
            model,
            records,
            settings,
            cloud=args.cloud,
            num_points=d.get("num_points"),
            rotations=args.rotations,
            views=args.views,
            progress=False,
        )
        keep = ("name", "category", "rotation_index", "view_index", "emd", "success")
        rows = [{k: r[k] for k in keep} for r in res["rows"]]
        summary = {k: res["summary"][k] for k in ("per_category", "mean")}
        results["runs"][key] = {"rows": rows, "summary": summary}
        mean = res["summary"]["mean"]
        print(
            f"{key}: EMD {mean['emd']:.4f} success {mean['success']:.2f} "
            f"({time.perf_counter() - t:.0f} s)",
            flush=True,
        )
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(path)
        write_markdown(results, args.out / "results.md")


if __name__ == "__main__":
    main()
