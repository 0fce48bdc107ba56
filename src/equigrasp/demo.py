"""The end-to-end demo behind ``make demo`` and ``equigrasp demo`` (its options and output
are described in :mod:`equigrasp.cli.demo`): :func:`run` and the equivariance check."""

from __future__ import annotations

import argparse
import html
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from equigrasp.data.names import pick_per_category
from equigrasp.pretrained import DEFAULT_MODEL_NAME, DEFAULT_PARTIAL_MODEL_NAME, MODELS_DIR

PACKAGE = Path(__file__).resolve().parent
DEFAULT_MODEL = MODELS_DIR / DEFAULT_MODEL_NAME
#: The model for the real camera captures (partial views).
DEFAULT_CAPTURE_MODEL = DEFAULT_PARTIAL_MODEL_NAME
#: The real captures of ``fixtures/realsense`` (a pickled dict each, trusted fixtures).
CAPTURES = ("blue_mug", "red_mug", "white_bowl")


def _fixtures(path: str | None) -> Path | None:
    """``path``, else the fixtures folder (:func:`equigrasp.data.real.fixtures_dir`), if it
    exists."""
    from equigrasp.data.real import fixtures_dir

    p = Path(path) if path else fixtures_dir()
    return p if p.is_dir() else None


def equivariance_check(model: Any, records: list[Any], grasps: int, seed: int) -> list[dict]:
    """Max and median deviation between ``sample(T'P, T'T0)`` and ``T' sample(P, T0)`` per object.

    In the model's precision (float32 for the demo), with the kNN graph of the unrotated cloud
    shared (see the model docstring). The draws (cloud, prior poses ``T0``, three motions
    ``T'``) are float32 whatever the precision, so a float64 copy of the model sees the same
    ones; in float64 their rotations are projected onto SO(3) (``roma.special_procrustes``)
    so that they are rotations to float64 rounding. ``max_abs_deviation`` is over all 4x4 entries of
    the ``grasps`` poses; ``median_grasp_deviation`` is the median over grasps of each
    grasp's largest entry deviation (worst of the three motions).
    """
    import roma

    from equigrasp.core.flow import sample_prior
    from equigrasp.core.lie import random_rotations, to_homogeneous
    from equigrasp.data.pointcloud import sample_surface

    dtype = next(model.parameters()).dtype

    def exact(R: torch.Tensor) -> torch.Tensor:
        R = R.to(dtype)
        return R if dtype == torch.float32 else roma.special_procrustes(R)

    out = []
    g = torch.Generator().manual_seed(seed)
    for rec in records:
        P = torch.as_tensor(sample_surface(rec.mesh, 1024, rng=seed), dtype=torch.float32)
        s = model.config.position_scale
        R0, x0 = sample_prior((grasps,), generator=g)
        T0 = to_homogeneous(exact(R0), (x0 / s + P.mean(0)).to(dtype))
        P = P.to(dtype)
        _, graphs = model.encode(P[None], return_graphs=True)
        base = model.sample(P, grasps, initial=T0, graphs=graphs)
        per_grasp = torch.zeros(grasps, dtype=dtype)
        for _ in range(3):
            R = exact(random_rotations(generator=g))
            t = (0.3 * torch.randn(3, generator=g)).to(dtype)
            Tp = to_homogeneous(R, t)
            moved = model.sample(P @ R.T + t, grasps, initial=Tp @ T0, graphs=graphs)
            dev = (moved - Tp @ base).abs().flatten(1).amax(1)
            per_grasp = torch.maximum(per_grasp, dev)
        out.append(
            {
                "name": rec.name,
                "category": rec.category,
                "max_abs_deviation": float(per_grasp.max()),
                "median_grasp_deviation": float(per_grasp.median()),
            }
        )
    return out


def real_captures(
    generator: Any, fixtures: Path, out: Path, grasps: int, seed: int
) -> list[dict[str, Any]]:
    """Grasps on the real RealSense captures (camera frame, metres), with pictures.

    ``generator`` is a :class:`~equigrasp.inference.GraspGenerator` (the partial-view model):
    each capture is checked and down-sampled by ``predict``, and the grasps colliding with
    the observed cloud are marked. A capture that ``predict`` refuses is reported with the
    reason instead of stopping the demo.
    """
    from equigrasp.data.pointcloud import load_point_cloud
    from equigrasp.evaluate.viz import save_html, save_png

    rows = []
    for name in CAPTURES:
        path = fixtures / "realsense" / f"{name}.npy"
        if not path.is_file():
            continue
        # A pickled dict: only ever loaded from these trusted fixtures.
        pts = load_point_cloud(path, key="smoothed_object_pc", allow_pickle=True)
        row: dict[str, Any] = {"name": name, "points_in_capture": len(pts), "grasps": grasps}
        t = time.perf_counter()
        try:
            res = generator.predict(  # one draw, its collisions marked
                pts,
                grasps,
                seed=seed,
                filter_collisions=True,
                keep_invalid=True,
                density_floor=None,
            )
        except ValueError as exc:
            rows.append({**row, "error": str(exc)})
            continue
        row["seconds"] = time.perf_counter() - t
        title = f"{len(res)} grasps ({generator.name}), real RealSense {name.replace('_', ' ')}"
        save_png(out / f"realsense_{name}.png", res.points, res.poses, title, list(res.valid))
        save_html(
            out / f"realsense_{name}.html",
            res.points,
            res.poses,
            title,
            list(res.valid),
            self_contained=False,
        )
        rows.append(
            {
                **row,
                "model": generator.name,
                "model_points": len(res.points),
                "returned": len(res),
                "collision_free": int(res.valid.sum()),
                "median_width_m": float(np.median(res.width)),
                "png": f"realsense_{name}.png",
                "html": f"realsense_{name}.html",
            }
        )
    return rows


def acronym_mug(
    model: Any, fixtures: Path, out: Path, grasps: int, sim_grasps: int, seed: int
) -> dict | None:
    """EMD against the real ACRONYM mug's successful grasps and simulated success."""
    from equigrasp.data.acronym import read_acronym
    from equigrasp.data.pointcloud import sample_surface
    from equigrasp.evaluate.viz import save_png
    from equigrasp.metrics import emd
    from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps

    h5 = next((fixtures / "acronym" / "grasps").glob("*.h5"), None)
    if h5 is None:
        return None
    rec = read_acronym(h5, fixtures / "acronym")
    cloud = sample_surface(rec.mesh, 1024, rng=seed)
    gen = (
        model.sample(
            torch.as_tensor(cloud, dtype=torch.float32),
            grasps,
            generator=torch.Generator().manual_seed(seed),
        )
        .double()
        .numpy()
    )
    res = evaluate_grasps(as_sim_object(rec.mesh), gen[:sim_grasps], SimConfig())
    save_png(
        out / "acronym_mug.png",
        cloud,
        gen[:sim_grasps],
        "real ACRONYM mug (green: held)",
        success=list(res.success),
    )
    return {
        "ground_truth_grasps": len(rec.grasps),
        "grasps": grasps,
        "emd": emd(gen, rec.grasps, seed=rec.name),
        "success": 100.0 * float(np.mean(res.success)),
        "png": "acronym_mug.png",
    }


def _table(rows: list[list[str]], head: list[str]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def write_report(res: dict[str, Any], out: Path) -> str:
    """``report.md``, ``report.html`` and ``results.json``; returns the Markdown."""
    cats = res["average"]["summary"]["per_category"]
    fmt = lambda v, d=4: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    md = [
        f"# EquiGrasp demo\n\nModel: `{res['model']}`; {res['rotations']} rotations per "
        f"object, {res['grasps']} grasps per object-rotation ({res['sim_grasps']} simulated)."
        f" Wall time {res['seconds']:.0f} s.\n",
        "## Benchmark test objects\n",
    ]
    md.append(
        _table(
            [[c, str(e["objects"]), fmt(e["emd"]), fmt(e["success"], 1)] for c, e in cats.items()],
            ["category", "objects", "EMD (rad+m, lower is better)", "simulated success %"],
        )
    )
    md.append("\n## Equivariance (float32, shared kNN graph)\n")
    md.append(
        "Three random rigid motions T' per object (rotation + up to ~0.3 m translation); the "
        "deviation is over all 4x4 pose entries (metres for positions), float32 rounding "
        "carried through 20 RKMK4 steps; a trained model can amplify it along single "
        "trajectories. `python benchmarks/equivariance_precision.py MODEL` runs the same "
        "check in float64, where it gives about 1e-12 or less.\n\n"
    )
    md.append(
        _table(
            [
                [e["name"], f"{e['max_abs_deviation']:.2e}", f"{e['median_grasp_deviation']:.2e}"]
                for e in res["equivariance"]
            ],
            [
                "object",
                "max abs. deviation of sample(T'P, T'T0) from T' sample(P, T0)",
                "median over grasps",
            ],
        )
    )
    if res.get("acronym_mug"):
        a = res["acronym_mug"]
        md.append(
            f"\n## Real ACRONYM mug (never seen in training)\n\nEMD {a['emd']:.4f} against "
            f"its {a['ground_truth_grasps']} successful grasps; simulated success "
            f"{a['success']:.1f}%.\n\n![ACRONYM mug]({a['png']})"
        )
    if res.get("realsense"):
        md.append(
            "\n## Real depth-camera captures (partial views)\n\nThe partial-view model on "
            "segmented RealSense captures (one camera's view), through "
            "`GraspGenerator.predict`; green: no observed point inside the open hand.\n"
        )
        for r in res["realsense"]:
            if "error" in r:
                md.append(f"- {r['name']}: refused: {r['error']}")
                continue
            md.append(
                f"- {r['name']}: {r['returned']} grasps from `{r['model']}` in "
                f"{r['seconds']:.2f} s ({r['points_in_capture']} points, down-sampled to "
                f"{r['model_points']}); {r['collision_free']} collision-free; median opening "
                f"{1000 * r['median_width_m']:.0f} mm"
            )
        md.append("")
        md += [f"![RealSense {r['name']}]({r['png']})" for r in res["realsense"] if "png" in r]
    md.append("\n## Pictures\n")
    md += [f"![{p}]({p})" for p in res["pictures"]]
    text = "\n".join(md) + "\n"
    (out / "report.md").write_text(text)
    body = []
    for line in text.splitlines():
        if line.startswith("!["):
            src = line[line.index("(") + 1 : -1]
            body.append(f'<p><img src="{html.escape(src)}" style="max-width:100%"></p>')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("|"):
            if set(line.replace("|", "").strip()) <= {"-"}:
                continue
            cells = [html.escape(c.strip()) for c in line.strip("|").split("|")]
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        elif line.strip():
            body.append(f"<p>{html.escape(line)}</p>")
    page, in_table = [], False
    for b in body:
        if b.startswith("<tr>") and not in_table:
            page.append('<table border="1" cellpadding="4">')
            in_table = True
        if not b.startswith("<tr>") and in_table:
            page.append("</table>")
            in_table = False
        page.append(b)
    if in_table:
        page.append("</table>")
    (out / "report.html").write_text(
        "<!doctype html><meta charset='utf-8'><title>EquiGrasp demo</title>\n" + "\n".join(page)
    )
    (out / "results.json").write_text(json.dumps(res, indent=2, default=float))
    return text


def run(args: argparse.Namespace) -> int:
    """Run the demo; returns the exit code."""
    from equigrasp.baselines import saved_model_type
    from equigrasp.core.model import EquiGraspFlow
    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.evaluate.experiments import EvalSettings, run_average
    from equigrasp.evaluate.viz import save_png
    from equigrasp.pretrained import PRETRAINED, resolve_model

    t0 = time.perf_counter()
    model_dir = resolve_model(args.model)
    if not (model_dir / "config.json").is_file():
        raise FileNotFoundError(
            f"no trained model at {model_dir} (config.json missing). Pass --model with a "
            "model folder (e.g. RUN/best of equigrasp train) or a shipped model's name: "
            + ", ".join(PRETRAINED)
        )
    kind = saved_model_type(model_dir)
    if kind != "equigraspflow":  # the equivariance check and the report are EquiGraspFlow's
        raise ValueError(
            f"--model {args.model}: the demo runs EquiGraspFlow models only, this is a {kind} "
            "baseline (equigrasp evaluate and equigrasp sample take baseline folders)"
        )
    from equigrasp.data.sources import benchmark_root

    bench = benchmark_root(args.benchmark)
    if not (bench / "index.json").is_file():
        raise FileNotFoundError(
            f"no built-in benchmark at {bench} (equigrasp data generate ... --pack DIR builds one)"
        )
    torch.manual_seed(args.seed)
    model = EquiGraspFlow.from_pretrained(model_dir).eval()
    records = pick_per_category(load_benchmark(bench, splits=("test",))["test"], args.objects)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = EvalSettings(grasps=args.grasps, sim_grasps=args.sim_grasps, seed=args.seed)
    avg = run_average(model, records, settings, rotations=args.rotations, progress=True)
    pictures = []
    from equigrasp.data.dataset import GraspDataset

    ds = GraspDataset(records, "test", num_rotations=args.rotations, seed=args.seed)
    shown: set[str] = set()
    for i in range(len(ds)):
        item = ds[i]
        if item["category"] in shown or item["rotation_index"] != 1:
            continue
        shown.add(item["category"])
        gen = model.sample(
            item["points"], args.sim_grasps, generator=torch.Generator().manual_seed(args.seed)
        ).numpy()
        name = f"{item['name']}_rot1.png"
        save_png(out / name, item["points"].numpy(), gen, f"{item['name']}, rotated")
        pictures.append(name)
    first = pick_per_category(records, 1)
    res: dict[str, Any] = {
        "model": str(model_dir),
        "rotations": args.rotations,
        "grasps": args.grasps,
        "sim_grasps": args.sim_grasps,
        "average": avg,
        "equivariance": equivariance_check(model, first, 32, args.seed),
        "pictures": pictures,
    }
    fx = _fixtures(args.fixtures)
    if fx is not None:
        from equigrasp.inference import GraspGenerator

        capture_gen = GraspGenerator.from_pretrained(args.capture_model)
        res["realsense"] = real_captures(capture_gen, fx, out, args.sim_grasps, args.seed)
        res["acronym_mug"] = acronym_mug(model, fx, out, args.grasps, args.sim_grasps, args.seed)
    res["seconds"] = time.perf_counter() - t0
    text = write_report(res, out)
    summary = text.split("## Equivariance")[0].split("## Benchmark test objects")[1]
    print("\nEquiGrasp demo: benchmark test objects" + summary)
    worst = max(e["max_abs_deviation"] for e in res["equivariance"])
    print(f"equivariance: max deviation {worst:.1e} over {len(res['equivariance'])} objects")
    if res.get("acronym_mug"):
        a = res["acronym_mug"]
        print(f"real ACRONYM mug: EMD {a['emd']:.4f}, simulated success {a['success']:.1f}%")
    print(f"report: {out / 'report.md'} and {out / 'report.html'} ({res['seconds']:.0f} s)")
    return 0
