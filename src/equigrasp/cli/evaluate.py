"""``equigrasp evaluate``: the paper's experiments on a trained model.

Examples::

    equigrasp evaluate --model full                                  # average (Table 1)
    equigrasp evaluate --model full --experiment consistency          # Fig. 5 / 9
    equigrasp evaluate --model partial --experiment partial           # Table 5
    equigrasp evaluate --model runs/mine/best --experiment timing     # Table 4
    equigrasp evaluate --model full --seeds 0,1,2                     # mean of 3 draws

The model is any saved model folder: EquiGraspFlow, or a baseline trained with
``equigrasp train`` (``model.type`` graspnet or se3dif). ``--guidance``, ``--steps`` and
``--solver`` are EquiGraspFlow's ODE options; the baselines sample with their own samplers
and refuse them.

The test objects come from the data section of the model's training config (saved in its
``config.json``), or from ``--config FILE`` / ``--set data.KEY=VALUE``. Each experiment
writes ``<experiment>.json``, ``.md`` (the paper's table layout, with the paper's numbers
next to ours) and ``.png`` into ``--out`` (default ``eval/<model folder>``).

``--compare LABEL=MODEL [LABEL=MODEL ...]`` (instead of ``--model``) evaluates several
models side by side: the average, consistency and timing experiments of each into
``OUT/models/<LABEL>/`` (default ``OUT``: ``eval/compare``), then ``OUT/compare.md`` /
``.json`` with the paper's Table 1 (EMD and success per category), Table 4 (ms per 100
grasps, with the machine's float32 matmul GFLOP/s measured in the same run) and Fig. 5
(``compare_fig5.png``: EMD over rotations). A model's average or consistency result already
in ``OUT/models/<LABEL>/`` with the same settings and the same model files is reused, so an
interrupted comparison resumes; the timing runs again every time. The consistency experiment
runs Fig. 5's rotations only (not the 2/4/6/8-rotation study of a one-model run), on
``--consistency-objects`` objects per category (default ``--objects``): a slow sampler's
largest cost. ``MODEL@bf16`` samples that model in bfloat16 (``@full``: at ``--dtype``),
whatever ``--precision`` sets for the others; Table 4 states each row's precision.
``--guidance``, ``--steps`` and ``--solver`` apply to the EquiGraspFlow models; every model
must take its test objects from the same data (align them with ``--set data.root=...``).

``--seeds 0,1,2`` (average and partial) repeats the experiment with each seed, into
``OUT/seed<S>/``, and writes ``OUT/<experiment>_seeds.json`` / ``.md``: per category the
value of every seed and their mean and standard deviation. A seed fixes the rotations, the
clouds and the prior samples, so two models evaluated with the same seeds see the same draws.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path
from typing import Any

from equigrasp.pretrained import BASELINES, PRETRAINED

# the most points `predict` checks (equigrasp.data.pointcloud.PRESAMPLE_POINTS; not imported
# here: the parser is built without trimesh)
MAX_FILTER_POINTS = 16384

__all__ = ["add_parser"]

EXPERIMENTS = ("average", "consistency", "partial", "timing")
#: ``--precision`` and ``MODEL@PRECISION`` values: those every model type samples with
#: (``fast32`` is EquiGraspFlow's alone, and pays only with compiled kernels, which
#: evaluation does not use).
SAMPLING_PRECISIONS = ("full", "bf16")
#: The most grasps ``--grasps`` / ``--sim-grasps`` may ask for per object-rotation.
MAX_GRASPS = 100_000


def _model_metadata(model_dir: Path) -> dict[str, Any]:
    path = model_dir / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    try:
        return json.loads(path.read_text()).get("metadata") or {}
    except json.JSONDecodeError as exc:
        raise ValueError(f"corrupt model config {path}: {exc}") from exc


def _provenance(meta: dict[str, Any], data: dict[str, Any], model: str) -> dict[str, Any]:
    """What the results were measured with: the model (``model``, as the user named it), its
    training steps over all stages (from its metadata ``meta``) and the test objects' source
    (``data.source``, and ``data.root`` for the built-in benchmark)."""
    steps = meta.get("total_steps", meta.get("step"))
    src = str(data.get("source", "benchmark"))
    return {
        "model_dir": model,
        "model_steps": None if steps is None else int(steps),
        "data_source": src,
        "data_root": str(data.get("root") or "v1") if src == "benchmark" else None,
    }


def _references(
    model: Any, records: list[Any], settings: Any, used: dict[str, Any], progress: bool
) -> dict[str, Any]:
    """Reference rows: the same model without guidance (EquiGraspFlow only), an untrained
    model of the same class and architecture, and the object's own held-out successful
    grasps (the EMD floor and the simulator's ceiling)."""
    import dataclasses

    import torch

    from equigrasp.evaluate.experiments import is_flow_model, run_average

    kw = {"cloud": used["cloud"], "rotations": used["rotations"], "views": used["views"]}
    if used["cloud"] == "partial":
        kw["num_points"] = None
    out = {}
    if is_flow_model(model):
        plain = dataclasses.replace(settings, guidance=1.0)
        out["no guidance (beta = 1)"] = run_average(model, records, plain, progress=progress, **kw)
    ref = next(model.parameters())
    torch.manual_seed(settings.seed)
    fresh = type(model)(model.config).to(device=ref.device, dtype=ref.dtype).eval()
    out["untrained (same architecture)"] = run_average(
        fresh, records, settings, progress=progress, **kw
    )
    out["ground truth (held-out successful grasps)"] = run_average(
        model, records, settings, progress=progress, oracle=True, **kw
    )
    return {k: v["summary"] for k, v in out.items()}


def _out_dir(args: argparse.Namespace, model_dir: Path) -> Path:
    """``--out``, or ``eval/<model folder's parent>/<model folder>``."""
    return Path(args.out) if args.out else Path("eval") / model_dir.parent.name / model_dir.name


def _label(args: argparse.Namespace, model_dir: Path, kind: str = "equigraspflow") -> str:
    """``--label``, or ``ours (<parent>/<model folder>)`` (a baseline: ``<type> (...)``):
    the model's name in the tables."""
    who = "ours" if kind == "equigraspflow" else kind
    return args.label or f"{who} ({model_dir.parent.name}/{model_dir.name})"


def _check_sampler_args(args: argparse.Namespace, kind: str) -> None:
    """EquiGraspFlow's ODE options given for a baseline (``kind``): a one-line error."""
    if kind == "equigraspflow":
        return
    given = [
        f"--{name}" for name in ("guidance", "steps", "solver") if getattr(args, name) is not None
    ]
    if given:
        raise ValueError(
            f"{', '.join(given)}: EquiGraspFlow's sampler options; the {kind} model in "
            f"{args.model} samples with its own sampler (leave them out)"
        )


def _parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]``; a clear error for anything else."""
    try:
        seeds = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ValueError(f"--seeds takes comma-separated integers, got {text!r}") from None
    if not seeds:
        raise ValueError("--seeds needs at least one seed")
    if min(seeds) < 0:
        raise ValueError(f"--seeds takes integers >= 0, got {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds repeats a seed: {text!r}")
    return seeds


def _check_args(args: argparse.Namespace) -> None:
    """Refuse bad options before anything is loaded: a one-line ``ValueError`` naming the
    option, its value and what is allowed."""
    import math

    from equigrasp.config import check_device

    for name, lo in (
        ("objects", 1),
        ("consistency_objects", 1),
        ("rotations", 1),
        ("views", 1),
        ("steps", 1),
        ("repeats", 1),
        ("threads", 1),
        ("seed", 0),
    ):
        value = getattr(args, name, None)
        if value is not None and value < lo:
            option = name.replace("_", "-")
            raise ValueError(f"--{option} must be an integer >= {lo}, got {value}")
    for name in ("grasps", "sim_grasps"):
        value = getattr(args, name)
        if value is not None and not 1 <= value <= MAX_GRASPS:
            option = "--" + name.replace("_", "-")
            raise ValueError(f"{option} must be an integer from 1 to {MAX_GRASPS}, got {value}")
    if args.guidance is not None and not math.isfinite(args.guidance):
        raise ValueError(f"--guidance must be a finite number, got {args.guidance}")
    if getattr(args, "precision", "full") == "bf16" and args.dtype != "float32":
        raise ValueError(f"--precision bf16 needs --dtype float32, got --dtype {args.dtype}")
    if args.seeds:
        _parse_seeds(args.seeds)
    if args.device is not None:
        check_device(args.device, "--device", auto=False)
    if args.references and args.experiment not in ("average", "partial", "all"):
        raise ValueError(
            f"--references is for the average and partial experiments, not {args.experiment!r}"
        )
    for item in args.set or []:
        key = item.split("=", 1)[0].strip()
        if not key.startswith("data."):
            raise ValueError(
                "evaluate --set takes data.KEY=VALUE (where the test objects come from; "
                f"training settings do not apply here), not {key!r}"
            )
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a file, not a folder")
    margin, draws = getattr(args, "collision_margin", None), getattr(args, "filter_draws", None)
    if margin is not None and not (math.isfinite(margin) and abs(margin) < 0.05):
        raise ValueError(f"--collision-margin must be in (-0.05, 0.05) metres, got {margin}")
    if draws is not None and draws < 1:
        raise ValueError(f"--filter-draws must be an integer >= 1, got {draws}")
    extra = getattr(args, "filter_points", None)
    if extra is not None and not 0 <= extra <= MAX_FILTER_POINTS:
        raise ValueError(
            f"--filter-points must be an integer in [0, {MAX_FILTER_POINTS}] (the most points "
            f"`predict` checks), got {extra}"
        )
    hidden = getattr(args, "hidden_limit", None)
    if hidden is not None and not (math.isfinite(hidden) and 0.0 <= hidden <= 1.0):
        raise ValueError(f"--hidden-limit must be a share in [0, 1], got {hidden}")
    if hidden is not None and args.experiment != "partial":
        raise ValueError("--hidden-limit needs a camera: it is for --experiment partial")
    floor = getattr(args, "density_floor", None)
    if floor is not None and not (math.isfinite(floor) and 0.0 < floor <= 1.0):
        raise ValueError(f"--density-floor must be a share in (0, 1], got {floor}")
    rank = getattr(args, "rank_pool", None)
    if rank is not None and not 2 <= rank <= 10:
        raise ValueError(f"--rank-pool must be an integer in [2, 10], got {rank}")
    score = getattr(args, "min_score", None)
    if score is not None and not (math.isfinite(score) and 0.0 <= score <= 1.0):
        raise ValueError(f"--min-score must be a probability in [0, 1], got {score}")
    if score is not None and rank is not None:
        raise ValueError("--min-score and --rank-pool both select by the evaluator: pass one")
    spacings = getattr(args, "palm_spacings", None)
    if spacings is not None and not (math.isfinite(spacings) and 0.0 <= spacings <= 10.0):
        raise ValueError(f"--palm-spacings must be in [0, 10], got {spacings}")
    refine = getattr(args, "refine", None)
    if refine is not None and not 1 <= refine <= 20:
        raise ValueError(f"--refine must be an integer in [1, 20], got {refine}")
    if not getattr(args, "collision_filter", False):
        for option, given in (
            ("--collision-margin", margin),
            ("--filter-draws", draws),
            ("--fixed-draws", getattr(args, "fixed_draws", None)),
            ("--filter-points", extra),
            ("--hidden-limit", hidden),
            ("--density-floor", floor),
            ("--rank-pool", rank),
            ("--min-score", score),
            ("--refine", refine),
            ("--palm-spacings", spacings),
        ):
            if given is not None:
                raise ValueError(f"{option} needs --collision-filter")
    elif args.experiment not in ("average", "partial"):
        raise ValueError(
            "--collision-filter is for the average and partial experiments (run --experiment "
            f"average or partial), not {args.experiment!r}"
        )
    elif args.seeds:
        raise ValueError("--seeds does not combine --collision-filter runs: run one --seed each")


def _config(args: argparse.Namespace, saved: dict[str, Any] | None) -> dict[str, Any]:
    """The config whose data section names the test objects: ``--config`` or the model's
    training config, with the ``--set data.*`` overrides; the data section validated."""
    from equigrasp.config import DEFAULTS, apply_overrides, load_config, merge, validate

    if args.config:
        return load_config(args.config, args.set or [])
    cfg = apply_overrides(merge(copy.deepcopy(DEFAULTS), saved or {}), args.set or [])
    return validate(cfg, ["data"])


def _run_seeds(args: argparse.Namespace, model_dir: Path) -> int:
    """``--seeds``: the experiment once per seed into ``OUT/seed<S>``, then the summary."""
    from equigrasp.baselines import saved_model_type
    from equigrasp.evaluate.report import combine_seeds, write_seeds_report

    if args.experiment not in ("average", "partial"):
        raise ValueError(
            f"--seeds is for the average and partial experiments, not {args.experiment!r}"
        )
    seeds = _parse_seeds(args.seeds)
    out = _out_dir(args, model_dir)
    results = {}
    for seed in seeds:
        sub = out / f"seed{seed}"
        _run(argparse.Namespace(**{**vars(args), "seeds": None, "seed": seed, "out": str(sub)}))
        results[seed] = json.loads((sub / f"{args.experiment}.json").read_text())
    label = _label(args, model_dir, saved_model_type(model_dir))
    paths = write_seeds_report(combine_seeds(results), out, label)
    print(paths["md"].read_text())
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _check_compare_args(args: argparse.Namespace) -> None:
    """Options of a one-model evaluation given with ``--compare``: a one-line error."""
    if args.model:
        raise ValueError("--compare names every model: leave out --model")
    n_consistency = getattr(args, "consistency_objects", None)
    if n_consistency is not None and args.objects is not None and n_consistency > args.objects:
        raise ValueError(
            f"--consistency-objects {n_consistency} is more than --objects {args.objects}"
        )
    if args.experiment != "average":
        raise ValueError(
            "--compare runs the average, consistency and timing experiments: leave out "
            f"--experiment {args.experiment}"
        )
    for option, given in (
        ("--seeds", args.seeds),
        ("--references", args.references),
        ("--label", args.label),
        ("--collision-filter", getattr(args, "collision_filter", False)),
        ("--collision-margin", getattr(args, "collision_margin", None) is not None),
        ("--filter-draws", getattr(args, "filter_draws", None) is not None),
        ("--fixed-draws", getattr(args, "fixed_draws", None) is not None),
        ("--filter-points", getattr(args, "filter_points", None) is not None),
        ("--hidden-limit", getattr(args, "hidden_limit", None) is not None),
        ("--density-floor", getattr(args, "density_floor", None) is not None),
        ("--rank-pool", getattr(args, "rank_pool", None) is not None),
        ("--min-score", getattr(args, "min_score", None) is not None),
        ("--refine", getattr(args, "refine", None) is not None),
        ("--palm-spacings", getattr(args, "palm_spacings", None) is not None),
    ):
        if given:
            raise ValueError(f"{option} is for one model (--model), not for --compare")


def _objects_key(data: dict[str, Any]) -> dict[str, Any]:
    """The keys of a data section that pick the test objects (not how they are sampled)."""
    src = str(data.get("source", "benchmark"))
    key: dict[str, Any] = {"source": src, "categories": data.get("categories")}
    if src == "benchmark":
        key["root"] = str(data.get("root") or "v1")
    else:
        key[src] = data.get(src)
    return key


def _compare_plan(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Check everything ``--compare`` needs before any work: the ``LABEL=MODEL`` items, the
    options, each model's folder, type and data section, and that all models are tested on
    the same objects. Returns one entry per model (label, model, folder, type, ...)."""
    from equigrasp.baselines import saved_model_type
    from equigrasp.evaluate.compare import (
        augmentation_of,
        model_digest,
        parse_compare,
        split_precision,
    )
    from equigrasp.evaluate.experiments import _sim_config
    from equigrasp.pretrained import resolve_model
    from equigrasp.sim.mujoco_sim import parse_sim_overrides

    _check_compare_args(args)
    pairs = parse_compare(args.compare)
    _check_args(args)
    _sim_config(args.sim_gravity, parse_sim_overrides(args.sim_set or []))
    plan = []
    for label, spec in pairs:
        try:
            name, own = split_precision(spec, SAMPLING_PRECISIONS)
        except ValueError as exc:
            raise ValueError(f"--compare {label}={spec}: {exc}") from None
        precision = own or getattr(args, "precision", "full")
        if precision == "bf16" and args.dtype != "float32":
            raise ValueError(
                f"--compare {label}={spec}: bf16 needs --dtype float32, got --dtype {args.dtype}"
            )
        try:
            model_dir = resolve_model(name)
            meta = _model_metadata(model_dir)
            kind = saved_model_type(model_dir)
            cfg = _config(args, meta.get("train_config"))
        except (ValueError, FileNotFoundError) as exc:
            raise type(exc)(f"--compare {label}={name}: {exc}") from None
        saved = json.loads((model_dir / "config.json").read_text())
        steps = meta.get("total_steps", meta.get("step"))
        plan.append(
            {
                "label": label,
                "model": name,
                "model_dir": str(model_dir),
                "type": kind,
                "augmentation": augmentation_of(saved),
                "model_steps": None if steps is None else int(steps),
                "digest": model_digest(model_dir),
                "data": cfg["data"],
                "precision": precision,
            }
        )
    given = [f"--{n}" for n in ("guidance", "steps", "solver") if getattr(args, n) is not None]
    if given and all(e["type"] != "equigraspflow" for e in plan):
        raise ValueError(
            f"{', '.join(given)}: EquiGraspFlow's sampler options, and no --compare model is "
            "EquiGraspFlow (leave them out)"
        )
    first = plan[0]
    for e in plan[1:]:
        a, b = _objects_key(first["data"]), _objects_key(e["data"])
        if a != b:
            diff = ", ".join(
                f"data.{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in a if a[k] != b.get(k)
            )
            raise ValueError(
                f"--compare: {first['label']} and {e['label']} are tested on different objects "
                f"({diff}); choose one with --set data.KEY=VALUE"
            )
    return plan


def _compare_request(args: argparse.Namespace, exp: str, entry: dict[str, Any]) -> dict[str, Any]:
    """Everything a ``--compare`` result of ``exp`` depends on (as JSON reads it back): the
    model's files, the test objects, the sampling and simulation settings."""
    from equigrasp.sim.mujoco_sim import parse_sim_overrides

    flow = entry["type"] == "equigraspflow"
    req = {
        "experiment": exp,
        "model_sha256": entry["digest"],
        "data": entry["data"],
        "split": args.split,
        "objects": _compare_objects(args, exp),
        "rotations": args.rotations,
        "grasps": args.grasps,
        "sim": args.sim,
        "sim_grasps": args.sim_grasps,
        "sim_gravity": args.sim_gravity,
        "sim_overrides": parse_sim_overrides(args.sim_set or []),
        "seed": args.seed,
        "dtype": args.dtype,
        "precision": entry["precision"],
        "device": args.device,
        **{n: getattr(args, n) if flow else None for n in ("guidance", "steps", "solver")},
    }
    if exp == "consistency":
        req["study"] = []  # Fig. 5 only: no rotation-count study (Fig. 9)
    return json.loads(json.dumps(req))


def _compare_objects(args: argparse.Namespace, exp: str) -> int | None:
    """Objects per category of a ``--compare`` experiment: ``--consistency-objects`` for
    the consistency experiment when given, else ``--objects``."""
    if exp == "consistency" and getattr(args, "consistency_objects", None) is not None:
        return args.consistency_objects
    return args.objects


def _run_compare(args: argparse.Namespace) -> int:
    """``--compare``: every model's average, then every model's consistency (each reused
    where already written with the same request), the timing of every model one after
    another and the matmul speed, then ``OUT/compare.md`` / ``.json`` / ``_fig5.png``."""
    import torch

    from equigrasp.evaluate.compare import matmul_gflops, reusable, write_comparison

    plan = _compare_plan(args)
    out = Path(args.out or Path("eval") / "compare")
    if args.threads:
        torch.set_num_threads(args.threads)

    def one(entry: dict[str, Any], exp: str) -> Path:
        sub = out / "models" / entry["label"]
        request = _compare_request(args, exp, entry)
        path = sub / f"{exp}.json"
        if exp != "timing" and reusable(path, request):
            print(f"{entry['label']}: {exp} reused from {path} (same model and settings)")
            return path
        flow = entry["type"] == "equigraspflow"
        _run(
            argparse.Namespace(
                **{
                    **vars(args),
                    "compare": None,
                    "model": entry["model"],
                    "experiment": exp,
                    "out": str(sub),
                    "label": entry["label"],
                    "request": request,
                    **({} if flow else {"guidance": None, "steps": None, "solver": None}),
                    **({"grasps": None} if exp == "timing" else {}),  # Table 4: 100 grasps
                    "objects": _compare_objects(args, exp),
                    "precision": entry["precision"],
                    "consistency_objects": None,  # applied: it is "objects" above
                    "study": (),  # Fig. 5 needs the 10 rotations only
                }
            )
        )
        return path

    # every model's average first: an interrupted comparison then has Table 1's inputs
    paths: dict[str, dict[str, Path]] = {e["label"]: {} for e in plan}
    for exp in ("average", "consistency"):
        for e in plan:
            paths[e["label"]][exp] = one(e, exp)
    for e in plan:  # the timings together, one model after another
        paths[e["label"]]["timing"] = one(e, "timing")
    matmul = matmul_gflops(repeats=args.repeats, device=args.device)
    models = [
        {
            **{k: e[k] for k in ("label", "model", "model_dir", "type", "augmentation")},
            "model_steps": e["model_steps"],
            **{exp: json.loads(p.read_text()) for exp, p in paths[e["label"]].items()},
        }
        for e in plan
    ]
    written = write_comparison(models, matmul, out)
    print(written["md"].read_text())
    print("wrote " + ", ".join(str(p) for p in written.values()))
    return 0


def _run(args: argparse.Namespace) -> int:
    import torch

    from equigrasp.baselines import load_model, saved_model_type
    from equigrasp.data.names import pick_per_category
    from equigrasp.data.sources import load_records
    from equigrasp.evaluate.experiments import (
        EvalSettings,
        _sim_config,
        run_average,
        run_consistency,
        run_timing,
    )
    from equigrasp.evaluate.report import write_report
    from equigrasp.pretrained import resolve_model
    from equigrasp.sim.mujoco_sim import parse_sim_overrides

    if getattr(args, "compare", None):
        return _run_compare(args)
    if not args.model:
        raise ValueError("evaluate needs --model MODEL (or --compare LABEL=MODEL ...)")
    if getattr(args, "consistency_objects", None) is not None:
        raise ValueError("--consistency-objects is for --compare (one model: --objects)")
    model_dir = resolve_model(args.model)
    _check_args(args)
    sim_overrides = parse_sim_overrides(args.sim_set or [])
    _sim_config(args.sim_gravity, sim_overrides)  # bad settings fail before the model loads
    meta = _model_metadata(model_dir)
    kind = saved_model_type(model_dir)
    _check_sampler_args(args, kind)  # ODE options for a baseline fail before it loads
    saved = meta.get("train_config")
    cfg = _config(args, saved)  # bad data settings fail before any experiment runs
    if args.seeds:
        return _run_seeds(args, model_dir)
    if args.experiment == "all":
        partial = bool(saved) and saved.get("data", {}).get("cloud") == "partial"
        for exp in ("partial" if partial else "average", "consistency", "timing"):
            _run(argparse.Namespace(**{**vars(args), "experiment": exp}))
        return 0
    evaluator = None
    needs = [
        o
        for o, a in (
            ("--rank-pool", "rank_pool"),
            ("--min-score", "min_score"),
            ("--refine", "refine"),
        )
        if getattr(args, a, None) is not None
    ]
    if needs:
        from equigrasp.core.evaluator import GraspEvaluator, has_evaluator

        if not has_evaluator(model_dir):
            raise ValueError(
                f"{needs[0]} needs a grasp evaluator beside the model; {model_dir} has none "
                "(the shipped full and partial models have one: docs/notes/grasp_evaluator.md)"
            )
        evaluator = GraspEvaluator.from_pretrained(model_dir)
    dtype = torch.float64 if args.dtype == "float64" else torch.float32
    model = load_model(model_dir, device=args.device, dtype=dtype)
    model.eval()
    if args.threads:
        torch.set_num_threads(args.threads)
    exp = args.experiment
    d = cfg["data"]
    aug = d["augmentation"] if saved else "so3"
    paper_key = f"{'partial' if exp == 'partial' else 'full'}_{aug}"
    label = _label(args, model_dir, kind)
    defaults = {
        "average": (100, 100, 2.0),
        "partial": (100, 100, 2.0),
        "consistency": (100, 25, 2.5),
        "timing": (100, 0, 2.0),
    }[exp]
    flow = kind == "equigraspflow"  # ODE options: EquiGraspFlow only (None for baselines)
    settings = EvalSettings(
        grasps=args.grasps or defaults[0],
        sim_grasps=min(args.sim_grasps or defaults[1], args.grasps or defaults[0]),
        guidance=(defaults[2] if args.guidance is None else args.guidance) if flow else None,
        steps=(args.steps or 20) if flow else None,
        solver=(args.solver or "rkmk4") if flow else None,
        sim=args.sim and exp != "timing",
        seed=args.seed,
        sim_gravity=args.sim_gravity,
        sim_overrides=sim_overrides,
        precision=getattr(args, "precision", "full"),
        collision_filter=getattr(args, "collision_filter", False),
        collision_margin=_collision_margin(args),
        filter_draws=int(getattr(args, "filter_draws", None) or 4),
        fixed_draws=bool(getattr(args, "fixed_draws", None)),
        filter_points=int(getattr(args, "filter_points", None) or 0),
        hidden_limit=getattr(args, "hidden_limit", None),
        density_floor=getattr(args, "density_floor", None),
        rank_pool=int(getattr(args, "rank_pool", None) or 0),
        min_score=getattr(args, "min_score", None),
        refine_steps=int(getattr(args, "refine", None) or 0),
        palm_spacings=getattr(args, "palm_spacings", None),
    )
    progress = not args.no_progress
    num_points = d.get("num_points")
    if exp == "timing":
        import numpy as np

        from equigrasp.data.pointcloud import sample_surface

        rec = load_records(d, [args.split])[args.split][0]
        pts = sample_surface(rec.mesh, 1024, np.random.default_rng(args.seed))
        res = run_timing(model, pts, settings, repeats=args.repeats, progress=progress)
    else:
        records = pick_per_category(load_records(d, [args.split])[args.split], args.objects)
        if exp == "consistency":
            res = run_consistency(
                model,
                records,
                settings,
                num_points=num_points,
                rotations=args.rotations or 10,
                study=getattr(args, "study", (2, 4, 6, 8)),
                progress=progress,
            )
        elif exp == "partial":
            if d["cloud"] != "partial" and saved:
                print("note: this model was trained on full clouds; evaluating on partial ones")
            pn = num_points if d["cloud"] == "partial" else None
            res = run_average(
                model,
                records,
                settings,
                cloud="partial",
                num_points=pn,
                rotations=args.rotations or 3,
                views=args.views,
                progress=progress,
                evaluator=evaluator,
            )
        else:
            res = run_average(
                model,
                records,
                settings,
                cloud="full",
                num_points=num_points,
                rotations=args.rotations or 3,
                progress=progress,
                evaluator=evaluator,
            )
        if args.references and exp in ("average", "partial"):
            res["references"] = _references(model, records, settings, res["settings"], progress)
    res["split"] = args.split
    res["provenance"] = _provenance(meta, d, str(args.model))
    if getattr(args, "request", None) is not None:
        res["request"] = args.request  # what --compare asked for: it reuses equal requests
    paths = write_report(res, _out_dir(args, model_dir), label, paper_key)
    if args.experiment in ("average", "partial") and all(
        str(r.source).startswith("real:") for r in records
    ):  # a real-object set: one row per object too
        from equigrasp.data.real import per_object_table

        per = paths["md"].with_name(f"{paths['md'].stem}_per_object.md")
        per.write_text(per_object_table(json.loads(paths["json"].read_text())))
        paths["per_object"] = per
    print(paths["md"].read_text())
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _collision_margin(args: argparse.Namespace) -> float:
    """``--collision-margin``, by default ``predict``'s margin when filtering, else 0."""
    from equigrasp.inference import COLLISION_MARGIN

    margin = getattr(args, "collision_margin", None)
    if margin is not None:
        return float(margin)
    return COLLISION_MARGIN if getattr(args, "collision_filter", False) else 0.0


def add_parser(subparsers: Any) -> None:
    """Register ``evaluate``."""
    p = subparsers.add_parser(
        "evaluate",
        help="the paper's experiments (EMD, success, consistency, timing)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--model",
        default=None,
        help="model folder (save_pretrained) or a shipped model: "
        + ", ".join(PRETRAINED + BASELINES),
    )
    p.add_argument(
        "--compare",
        nargs="+",
        default=None,
        metavar="LABEL=MODEL",
        help="instead of --model: several models side by side (Table 1, Table 4, Fig. 5) "
        "into OUT/compare.md; MODEL as for --model, with @bf16 or @full for that model's own "
        "sampling precision (default --precision)",
    )
    p.add_argument(
        "--experiment",
        default="average",
        choices=(*EXPERIMENTS, "all"),
        help="all = average (partial for a partial-cloud model), consistency and timing",
    )
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument(
        "--out", default=None, help="output folder (default eval/<model>; --compare: eval/compare)"
    )
    p.add_argument("--objects", type=int, default=None, help="at most N objects per category")
    p.add_argument(
        "--consistency-objects",
        type=int,
        default=None,
        help="--compare only: at most N objects per category in the consistency experiment "
        "(default: --objects; 10 rotations each, a slow sampler's largest cost)",
    )
    p.add_argument(
        "--grasps",
        type=int,
        default=None,
        help=f"generated grasps per object-rotation (default 100; at most {MAX_GRASPS})",
    )
    p.add_argument(
        "--sim-grasps",
        type=int,
        default=None,
        help="simulated grasps per object-rotation (default 100, consistency 25; at most "
        f"{MAX_GRASPS})",
    )
    p.add_argument(
        "--sim",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="simulate grasp success (MuJoCo)",
    )
    p.add_argument(
        "--sim-gravity",
        default="object",
        choices=("object", "world", "off"),
        help="object: gravity turns with the object (as when the benchmark was labelled); "
        "world: world -z at the rotated pose; off: no gravity (SE(3)-invariant test)",
    )
    p.add_argument(
        "--sim-set",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        help="simulator settings other than SimConfig's defaults, e.g. --sim-set timestep=0.002 "
        "(the timestep benchmarks v1 and v2 were labelled with)",
    )
    p.add_argument(
        "--rotations",
        type=int,
        default=None,
        help="rotations per object (default 3; consistency 10)",
    )
    p.add_argument("--views", type=int, default=3, help="viewpoints per rotation (partial)")
    p.add_argument(
        "--guidance",
        type=float,
        default=None,
        help="guidance weight (default 2.0; consistency 2.5; EquiGraspFlow only)",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="ODE steps (default 20, the paper's protocol; predict and sample default to 12)",
    )
    p.add_argument(
        "--solver", default=None, choices=("rkmk4", "euler"), help="ODE solver (default rkmk4)"
    )
    p.add_argument("--repeats", type=int, default=5, help="timing repeats")
    seed = p.add_mutually_exclusive_group()
    seed.add_argument("--seed", type=int, default=0)
    seed.add_argument(
        "--seeds",
        default=None,
        metavar="S,S,...",
        help="average/partial: one run per seed (into OUT/seed<S>) and their mean and std",
    )
    p.add_argument("--config", default=None, help="training config to take the data from")
    p.add_argument(
        "--set",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        help="data overrides (only data.* keys: where the test objects come from), e.g. "
        "--set data.source=synthetic",
    )
    p.add_argument(
        "--references",
        action="store_true",
        help="average/partial: also evaluate without guidance, an untrained model and held-out "
        "ground-truth grasps",
    )
    p.add_argument("--label", default=None, help="model name in the tables")
    p.add_argument("--device", default=None)
    p.add_argument(
        "--dtype", default="float32", choices=("float32", "float64"), help="model precision"
    )
    p.add_argument(
        "--precision",
        default="full",
        choices=SAMPLING_PRECISIONS,
        help="sampling precision of every model: full (--dtype throughout, the reference) or "
        "bf16 (each model's bfloat16 fast path; needs --dtype float32)",
    )
    p.add_argument(
        "--collision-filter",
        action="store_true",
        help="average/partial, one --model: keep only grasps whose open hand holds no point of "
        "the cloud given to the model (and of --filter-points more points of its view), drawing "
        "again until --grasps pass (predict's collision filter, which also drops isolated "
        "draws: --density-floor 0.22; a set still short after --filter-draws is filled with "
        "the grasps holding fewest points)",
    )
    p.add_argument(
        "--collision-margin",
        type=float,
        default=None,
        help="--collision-filter: grow the hand's boxes by this much (metres; default 0.003, "
        "predict's)",
    )
    p.add_argument(
        "--filter-draws",
        type=int,
        default=None,
        help="--collision-filter: at most this many draws (default 4), the first of --grasps "
        "(times --rank-pool), each later one sized as predict's: the shortfall at the pass "
        "rate so far, with a quarter to spare, at most 4 times the first",
    )
    p.add_argument(
        "--fixed-draws",
        action="store_true",
        default=None,
        help="--collision-filter: every draw the size of the first (how the results that "
        "benchmarks/evaluate_shipped.sh runs with --fixed-draws were drawn)",
    )
    p.add_argument(
        "--filter-points",
        type=int,
        default=None,
        help="--collision-filter: the filter also sees this many more points of the same "
        "view (partial: a denser render from the same camera, as a depth capture has; full: "
        f"more surface samples); default 0, the model's cloud only; at most {MAX_FILTER_POINTS}",
    )
    p.add_argument(
        "--hidden-limit",
        type=float,
        default=None,
        help="--collision-filter, partial experiment: also drop grasps with more than this "
        "share (0-1) of the open hand behind the surface the view's camera saw; default none "
        "(on v4's partial val views it removes most unseen-surface collisions but does not "
        "raise success: docs/notes/partial_failures.md)",
    )
    p.add_argument(
        "--density-floor",
        type=float,
        default=None,
        help="--collision-filter: also drop grasps whose density among all drawn grasps is "
        "below this share (0-1] of their median (equigrasp.gripper.relative_density: the "
        "isolated draws, which fail more often); default none",
    )
    p.add_argument(
        "--rank-pool",
        type=int,
        default=None,
        help="--collision-filter: fill this many times --grasps through the filter and keep "
        "the --grasps that the model's grasp evaluator scores highest (2-10; the model folder "
        "must hold evaluator.safetensors, as the shipped partial model's does); default none",
    )
    p.add_argument(
        "--min-score",
        type=float,
        default=None,
        help="--collision-filter: also drop grasps that the model's grasp evaluator gives a "
        "success probability under this (0-1), drawing again; if too few pass, the best "
        "scored of them fill in (predict's min_score); default none",
    )
    p.add_argument(
        "--refine",
        type=int,
        default=None,
        help="--collision-filter: move the kept grasps this many steps (1-20; 1 mm and 1 "
        "degree each) uphill on the model's grasp evaluator's score; default none",
    )
    p.add_argument(
        "--palm-spacings",
        type=float,
        default=None,
        help="--collision-filter: also drop grasps whose palm is nearer the cloud in front of "
        "it than this many (0-10) of the cloud's median point spacings (predict's "
        "palm_spacings); default none",
    )
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)
