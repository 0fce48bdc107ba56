"""``equigrasp data generate``: label procedural objects into an ACRONYM-format dataset;
``equigrasp data pack``: the compact benchmark of such a folder; ``equigrasp data robust``:
the labels of a compact benchmark that also hold under pose noise
(:mod:`equigrasp.sim.robustify`).

For every (split, category, index) an object is built with ``make_object(category, seed)``,
antipodal candidates are sampled and pre-filtered (:mod:`equigrasp.sim.antipodal`),
simulated (:mod:`equigrasp.sim.mujoco_sim`), and written as::

    OUT/grasps/<name>.h5            ACRONYM keys, all simulated candidates with labels
    OUT/meshes/<Category>/<name>.obj
    OUT/stats/<name>.json           per-object statistics (written last: "done" marker)
    OUT/splits/<category>.json      train/val/test names with >= min_successes successes
    OUT/splits/all.json
    OUT/manifest.json               settings + per-category statistics
    OUT/benchmark/                  (with --pack) the compact benchmark, see
                                    :mod:`equigrasp.data.benchmark`

Robust labels (``--robust-trials K``, off by default; the built-in benchmark v1 was made
without them): a candidate that succeeds is simulated again ``K`` times, each copy moved by
Gaussian noise (``--robust-position-mm`` per axis, ``--robust-rotation-deg`` per axis
about the grasp centre between the pads), and is labelled a success only if at least
``--robust-min`` of the copies succeed too. On thin objects the simulated outcome changes
under 1 mm (labelled pencil successes: 98% exact, 88% with 1 mm of noise; laptops, mugs
and bowls 95-97%), so a plain label marks grasps that only work at that exact pose. The
fraction of copies that held is stored per grasp under
``grasps/qualities/equigrasp/robustness`` (NaN where not tested: exact-pose failures);
``grasps/qualities/equigrasp/reason`` stays the exact pose's outcome.

Resumable: an object whose stats file exists is skipped; every file is written to a temp
file and renamed. ``equigrasp data pack OUT DEST`` builds the compact benchmark later.
Object seeds: ``seed * 100000 + i`` with ``i`` running over one category's objects, train
first, then val, then test (so names never collide across splits); with ``--only`` the
``i``-th seed from ``seed * 100000`` on whose generator-2 options match.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from equigrasp.data.names import CATEGORIES, SPLITS
from equigrasp.sim.settings import (
    DEFAULT_COUNTS,
    LABEL_CONE_DEG,
    RobustConfig,
    SimConfig,
    parse_sim_overrides,
)

__all__ = ["add_parser"]


def _counts(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from exc


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected i/n, got {text!r}") from exc
    return i, n


def _cmd_generate(args: argparse.Namespace) -> int:
    from equigrasp.sim.antipodal import AntipodalConfig
    from equigrasp.sim.generate import generate
    from equigrasp.sim.validate import check_generate_args

    check_generate_args(args)
    cats = tuple(c.strip() for c in args.categories.split(","))
    counts: dict[str, Sequence[int]] = {}
    for split in SPLITS:
        given = getattr(args, split)
        if given is not None:
            counts[split] = given
        elif args.per_split is not None:
            counts[split] = (args.per_split,) * len(cats)
        else:
            full = dict(zip(CATEGORIES, DEFAULT_COUNTS[split], strict=True))
            counts[split] = tuple(full.get(c, 0) for c in cats)
    sim = dataclasses.replace(SimConfig(), **parse_sim_overrides(args.sim_set or []))
    if args.gravity is not None:
        sim = dataclasses.replace(sim, gravity=args.gravity)
    antipodal = AntipodalConfig(cone_deg=args.cone_deg)
    splits = None if args.splits is None else tuple(x.strip() for x in args.splits.split(","))
    man = generate(
        args.out,
        counts,
        cats,
        args.candidates,
        args.min_successes,
        args.workers,
        args.seed,
        sim=sim,
        antipodal=antipodal,
        progress=not args.no_progress,
        pack_to=args.pack,
        splits=splits,
        shard=args.shard,
        robust=RobustConfig(
            trials=args.robust_trials,
            position_std=args.robust_position_mm / 1000.0,
            rotation_std_deg=args.robust_rotation_deg,
            min_fraction=args.robust_min,
        ),
        generator=args.generator,
        only=tuple(args.only or ()),
    )
    print(
        f"{man['objects']} objects ({man['objects_labelled_now']} labelled now, "
        f"{man['objects_skipped_as_done']} already done), {man['objects_kept']} kept "
        f"(>= {args.min_successes} successes), {man['wall_s_this_run']:.1f} s"
    )
    print(
        f"{'category':10s} {'objects':>7s} {'kept':>5s} {'cand. success':>13s} "
        f"{'succ/object':>11s} {'prefilter pass':>14s} {'CPU s':>8s}"
    )
    for cat, s in man["per_category"].items():
        print(
            f"{cat:10s} {s['objects']:7d} {s['objects_kept']:5d} "
            f"{100 * s['candidate_success_rate']:12.1f}% "
            f"{s['successes_per_object']['mean']:11.1f} "
            f"{100 * s['prefilter_pass_rate']:13.1f}% {s['cpu_s']:8.1f}"
        )
    print(f"manifest: {Path(args.out) / 'manifest.json'}")
    if args.pack:
        total = sum(man["pack"].values())
        print(f"compact benchmark: {args.pack} ({total / 1e6:.2f} MB)")
    return 0


def _cmd_pack(args: argparse.Namespace) -> int:
    from equigrasp.data.sources import benchmark_root
    from equigrasp.sim.generate import pack

    base = benchmark_root(args.base) if args.base else None
    sizes = pack(
        args.src, args.dest, args.min_successes, base=base, so_far=args.so_far, add=args.add
    )
    print(f"wrote {args.dest}: " + ", ".join(f"{k} {v / 1e6:.2f} MB" for k, v in sizes.items()))
    return 0


def _cmd_robust(args: argparse.Namespace) -> int:
    from equigrasp.data.sources import benchmark_root
    from equigrasp.sim.robustify import robustify_benchmark

    src = benchmark_root(args.src)
    sim = dataclasses.replace(SimConfig(), **parse_sim_overrides(args.sim_set or []))
    cats = tuple(c for c in args.categories.split(",") if c)
    splits = tuple(s for s in args.splits.split(",") if s)
    stats = robustify_benchmark(
        src,
        args.dest,
        args.work or str(Path(args.dest).with_name(Path(args.dest).name + "_work")),
        cats,
        splits,
        trials=args.trials,
        position_std=args.position_mm / 1000.0,
        rotation_std_deg=args.rotation_deg,
        min_successes=args.min_successes,
        workers=args.workers,
        base=benchmark_root(args.base) if args.base else None,
        sim=sim,
        progress=not args.no_progress,
    )
    for split in splits:
        for cat, st in stats[split].items():
            print(
                f"{split} {cat}: {st['labels']} of {st['labels_in']} labels kept "
                f"({st['objects']} of {st['objects_in']} objects), "
                f"{st['simulated']} copies simulated, {st['cpu_s']:.0f} CPU-s"
            )
    print(f"wrote {args.dest}")
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``data`` with the sub-commands ``generate``, ``pack`` and ``robust``."""
    data = subparsers.add_parser("data", help="build datasets (procedural benchmark labelling)")
    sub = data.add_subparsers(dest="data_command", metavar="<data command>")
    data.set_defaults(func=lambda a: (data.print_help(), 2)[1])

    g = sub.add_parser(
        "generate",
        help="label procedural objects by simulation (ACRONYM-format output)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g.add_argument("--out", required=True, help="output folder (resumable)")
    g.add_argument("--categories", default=",".join(CATEGORIES))
    for split in SPLITS:
        g.add_argument(
            f"--{split}",
            type=_counts,
            default=None,
            help=f"objects per category for {split} (comma-separated; default "
            f"{','.join(map(str, DEFAULT_COUNTS[split]))})",
        )
    g.add_argument(
        "--per-split",
        type=int,
        default=None,
        help="same number of objects for every category and split",
    )
    g.add_argument("--candidates", type=int, default=2000, help="simulated per object")
    g.add_argument(
        "--min-successes",
        type=int,
        default=100,
        help="objects with fewer successes are left out of the splits",
    )
    g.add_argument("--workers", type=int, default=1, help="processes (one per core)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument(
        "--generator",
        type=int,
        choices=(1, 2),
        default=1,
        help="object generator: 1 (the built-in benchmarks v1-v3) or 2 (wider shape "
        "ranges, equigrasp.data.objects_v2)",
    )
    g.add_argument(
        "--only",
        nargs="+",
        action="extend",
        metavar="OPTION=VALUE",
        help="generator 2: only objects whose sampled options take these values, e.g. "
        "handle=0 (mugs without a handle: cups); the i-th object gets the i-th matching "
        "seed, so the others keep the generator's distribution",
    )
    g.add_argument(
        "--gravity",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="simulate with gravity (default: SimConfig's, on)",
    )
    g.add_argument(
        "--sim-set",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        help="simulator settings other than SimConfig's defaults, e.g. timestep=0.002 (the "
        "step benchmarks v1 and v2 were labelled with)",
    )
    g.add_argument(
        "--cone-deg",
        type=float,
        default=LABEL_CONE_DEG,
        help="antipodal cone half-angle of the candidates (deg; default "
        f"{LABEL_CONE_DEG:g}: wide enough that labels discriminate)",
    )
    g.add_argument(
        "--shard",
        type=_shard,
        default=None,
        help="i/n: only every n-th object starting at i (parallel runs may share --out; "
        "each writes the splits and manifest of its own objects, so finish with one run "
        "without --shard, which labels nothing new and writes them for all)",
    )
    g.add_argument(
        "--splits",
        default=None,
        help="only these splits (comma-separated); names/seeds stay those of "
        "the full counts, and packing keeps the other splits already there",
    )
    g.add_argument(
        "--robust-trials",
        type=int,
        default=0,
        help="robust labels: perturbed copies simulated per success (0: off)",
    )
    g.add_argument("--robust-position-mm", type=float, default=1.0, help="noise per axis")
    g.add_argument("--robust-rotation-deg", type=float, default=1.0, help="noise per axis")
    g.add_argument(
        "--robust-min",
        type=float,
        default=1.0,
        help="share of the copies that must succeed for a success label",
    )
    g.add_argument("--pack", default=None, help="also write the compact benchmark here")
    g.add_argument("--no-progress", action="store_true")
    g.set_defaults(func=_cmd_generate)

    p = sub.add_parser("pack", help="compact benchmark from a generated folder")
    p.add_argument("src")
    p.add_argument("dest")
    p.add_argument("--min-successes", type=int, default=None)
    p.add_argument(
        "--base",
        default=None,
        help="an existing compact benchmark (a folder or a built-in name such as v6): write "
        "DEST as an overlay on it, in which the categories of SRC replace the base's (e.g. "
        "relabelled pencils)",
    )
    p.add_argument(
        "--add",
        action="store_true",
        help="with --base: add SRC's objects to the base's objects of the same categories "
        "and splits instead of replacing them (e.g. more training cups for the mugs)",
    )
    p.add_argument(
        "--so-far",
        action="store_true",
        help="pack every object labelled so far, while SRC is still labelling (e.g. to "
        "start training early); --min-successes defaults to 1 here",
    )
    p.set_defaults(func=_cmd_pack)

    r = sub.add_parser(
        "robust",
        help="keep the stored labels of a benchmark that also hold under pose noise",
        description="Re-simulate each stored success of SRC's CATEGORIES in SPLITS under "
        "noise, TRIALS copies one after another, and keep it only if every copy holds "
        "(equigrasp.sim.robustify). DEST is an overlay that replaces those categories. "
        "Resumable: per-object results go to --work.",
    )
    r.add_argument("src", help="a benchmark folder or a built-in name (v1, v2, ..., real)")
    r.add_argument("dest", help="the new benchmark folder")
    r.add_argument("--categories", required=True, help="comma-separated, e.g. mug")
    r.add_argument("--splits", default="train", help="splits to relabel (default: train)")
    r.add_argument("--trials", type=int, default=2, help="noisy copies each label must survive")
    r.add_argument("--position-mm", type=float, default=2.0, help="noise per axis (mm)")
    r.add_argument("--rotation-deg", type=float, default=2.0, help="noise per axis (degrees)")
    r.add_argument(
        "--sim-set",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        help="simulator settings of the copies other than SimConfig's defaults, e.g. "
        "density=300: keep the labels that also hold an object twice as heavy",
    )
    r.add_argument("--min-successes", type=int, default=50, help="drop objects with fewer")
    r.add_argument("--workers", type=int, default=1, help="processes (one per core)")
    r.add_argument("--base", default=None, help="overlay base (default: SRC's base)")
    r.add_argument("--work", default=None, help="work folder (default: DEST_work)")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=_cmd_robust)
