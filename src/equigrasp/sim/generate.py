"""Labelling of procedural objects into an ACRONYM-format dataset: the library behind
``equigrasp data generate`` and ``equigrasp data pack`` (:mod:`equigrasp.cli.data`, whose
docstring describes the output layout, robust labels and resuming)."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from equigrasp._io import remove_stale_temps
from equigrasp.data.benchmark import write_benchmark
from equigrasp.data.names import CATEGORIES, SPLITS
from equigrasp.sim.antipodal import AntipodalConfig
from equigrasp.sim.label import Job, _atomic, _stats_path, label_object, perturb_grasps
from equigrasp.sim.settings import (
    DEFAULT_COUNTS,
    REASONS,
    RobustConfig,
    SimConfig,
)

__all__ = [
    "DEFAULT_COUNTS",
    "Job",
    "RobustConfig",
    "generate",
    "label_object",
    "make_jobs",
    "pack",
    "perturb_grasps",
]


def make_jobs(
    out: str | Path,
    counts: dict[str, Sequence[int]],
    categories: Sequence[str] = CATEGORIES,
    candidates: int = 2000,
    seed: int = 0,
    sim: SimConfig | None = None,
    antipodal: AntipodalConfig | None = None,
    robust: RobustConfig | None = None,
    generator: int = 1,
    only: Sequence[str] = (),
) -> list[Job]:
    """All jobs: ``counts[split][k]`` objects of ``categories[k]`` per split, built by
    object generator ``generator`` (1 or 2, :func:`equigrasp.data.objects.make_object`).

    Object ``i`` of a category has seed ``seed * 100000 + i``. With ``only`` (generator 2;
    e.g. ``["handle=0"]``) it has the ``i``-th seed from ``seed * 100000`` on whose
    parameters take those options (:func:`equigrasp.data.objects_v2.matching_seeds_v2`).
    """
    from equigrasp.data.objects_v2 import matching_seeds_v2, parse_only

    if only and generator != 2:
        raise ValueError("--only selects generator-2 options; add --generator 2")
    jobs = []
    for k, cat in enumerate(categories):
        total = [int(counts[split][k]) for split in SPLITS]
        if min(total) < 0:
            raise ValueError("object counts must be >= 0")
        if only:
            seeds = matching_seeds_v2(cat, seed * 100000, sum(total), parse_only(cat, only))
        else:
            seeds = [seed * 100000 + i for i in range(sum(total))]
        i = 0
        for split, n in zip(SPLITS, total, strict=True):
            for _ in range(n):
                jobs.append(
                    Job(
                        split,
                        cat,
                        i,
                        seeds[i],
                        candidates,
                        str(out),
                        sim or SimConfig(),
                        antipodal or AntipodalConfig(),
                        robust or RobustConfig(),
                        generator,
                    )
                )
                i += 1
    return jobs


def _summarise(all_stats: list[dict[str, Any]], min_successes: int) -> dict[str, Any]:
    per_cat: dict[str, Any] = {}
    for cat in sorted({s["category"] for s in all_stats}):
        ss = [s for s in all_stats if s["category"] == cat]
        succ = np.array([s["successes"] for s in ss])
        cand = np.array([s["candidates"] for s in ss])
        cpu = np.array([s["cpu_s"]["total"] for s in ss])
        sim_cpu = np.array([s["cpu_s"]["simulate"] for s in ss])
        raw = sum(s["sampling"]["raw_candidates"] for s in ss)
        rej = sum(s["sampling"]["prefilter_rejected"] for s in ss)
        reasons = {r: int(sum(s["reasons"][r] for s in ss)) for r in REASONS}
        per_cat[cat] = {
            "objects": len(ss),
            "objects_per_split": {sp: sum(1 for s in ss if s["split"] == sp) for sp in SPLITS},
            "objects_kept": int((succ >= min_successes).sum()),
            "candidates": int(cand.sum()),
            "successes": int(succ.sum()),
            "candidate_success_rate": float(succ.sum() / max(cand.sum(), 1)),
            "successes_per_object": {
                "mean": float(succ.mean()),
                "min": int(succ.min()),
                "median": float(np.median(succ)),
                "max": int(succ.max()),
            },
            "reasons": reasons,
            "prefilter_pass_rate": float(1 - rej / raw) if raw else float("nan"),
            "cpu_s": float(cpu.sum()),
            "cpu_s_per_object": float(cpu.mean()),
            "simulated_grasps_per_cpu_s": float(cand.sum() / max(sim_cpu.sum(), 1e-9)),
        }
    return per_cat


def _load_stats(out: Path, jobs: Sequence[Job]) -> list[dict[str, Any]]:
    stats = []
    for j in jobs:
        p = _stats_path(out, j.name)
        if p.is_file():
            stats.append(json.loads(p.read_text()))
    return stats


def _done(out: Path, job: Job) -> bool:
    return _stats_path(out, job.name).is_file() and (out / "grasps" / f"{job.name}.h5").is_file()


def interleave(jobs: Sequence[Job]) -> list[Job]:
    """The jobs in an order that mixes categories and splits in proportion to their counts,
    so that an interrupted run has labelled a representative share of every (category,
    split) stream. Each stream keeps its own order."""
    streams: dict[tuple[str, str], list[Job]] = {}
    for j in jobs:
        streams.setdefault((j.category, j.split), []).append(j)
    keyed = [
        ((k + 0.5) / len(stream), n, k, j)
        for n, stream in enumerate(streams.values())
        for k, j in enumerate(stream)
    ]
    return [j for *_, j in sorted(keyed, key=lambda t: t[:3])]


def _check_generator(out: Path, generator: int, only: Sequence[str] = ()) -> None:
    """Record the object generator (and ``only``) in ``OUT/generator.json``, or refuse to
    resume a folder made by another generator or selection (its objects would differ)."""
    path = out / "generator.json"
    if path.is_file():
        rec = json.loads(path.read_text())
        theirs = int(rec["generator"])
        if theirs != generator:
            raise ValueError(
                f"{out} holds objects of generator {theirs}; resume with --generator "
                f"{theirs} or use a new --out"
            )
        if list(rec.get("only", [])) != list(only):
            theirs_only = " ".join(rec.get("only", [])) or "(none)"
            raise ValueError(
                f"{out} holds objects selected with --only {theirs_only}; "
                "resume with the same --only or use a new --out"
            )
        return
    if generator != 1 and (out / "stats").is_dir() and any((out / "stats").iterdir()):
        raise ValueError(f"{out} holds objects of generator 1; use a new --out")
    out.mkdir(parents=True, exist_ok=True)
    rec = {"generator": generator, **({"only": list(only)} if only else {})}
    _atomic(path, lambda p: p.write_text(json.dumps(rec)))


def _check_sim_settings(out: Path, sim: SimConfig) -> None:
    """Record the simulator settings in ``OUT/sim.json``, or, when resuming, refuse to mix
    labels from other settings (e.g. a folder labelled at the 2 ms timestep of old)."""
    path = out / "sim.json"
    mine = json.loads(json.dumps(dataclasses.asdict(sim)))  # tuples -> lists, as stored
    if path.is_file():
        theirs = json.loads(path.read_text())
        keys = (set(mine) | set(theirs)) - {"batch_size"}  # batching does not change labels
        diff = sorted(k for k in keys if mine.get(k) != theirs.get(k))
        if diff:
            shown = ", ".join(f"{k} {theirs.get(k)} (now {mine.get(k)})" for k in diff)
            raise ValueError(
                f"{out} was labelled with other simulator settings: {shown}; resume with "
                "the same settings (--sim-set KEY=VALUE) or use a new --out"
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    _atomic(path, lambda p: p.write_text(json.dumps(mine, indent=2)))


def generate(
    out: str | Path,
    counts: dict[str, Sequence[int]] | None = None,
    categories: Sequence[str] = CATEGORIES,
    candidates: int = 2000,
    min_successes: int = 100,
    workers: int = 1,
    seed: int = 0,
    sim: SimConfig | None = None,
    antipodal: AntipodalConfig | None = None,
    progress: bool = True,
    pack_to: str | Path | None = None,
    splits: Sequence[str] | None = None,
    shard: tuple[int, int] | None = None,
    robust: RobustConfig | None = None,
    generator: int = 1,
    only: Sequence[str] = (),
) -> dict[str, Any]:
    """Label objects (see the module docstring); returns the manifest dict.

    ``splits`` restricts the work to some splits; object names and seeds are those of the
    full ``counts`` (so a benchmark can be built split by split, in several runs).
    ``only`` (generator 2) keeps the objects whose parameters take the given options, e.g.
    ``["handle=0"]`` (see :func:`make_jobs`).
    """
    from equigrasp.data.acronym import write_split

    out = Path(out)
    counts = counts or DEFAULT_COUNTS
    for split in SPLITS:
        if len(counts[split]) != len(categories):
            raise ValueError(
                f"{split}: {len(counts[split])} counts for {len(categories)} categories"
            )
    if candidates < 1 or workers < 1:
        raise ValueError("candidates and workers must be >= 1")
    robust = robust or RobustConfig()
    robust.validate()
    if generator not in (1, 2):
        raise ValueError(f"unknown object generator {generator!r}; expected 1 or 2")
    only = tuple(only)
    jobs = make_jobs(
        out, counts, categories, candidates, seed, sim, antipodal, robust, generator, only
    )
    if splits is not None:
        unknown = set(splits) - set(SPLITS)
        if unknown:
            raise ValueError(f"unknown splits {sorted(unknown)}; expected some of {SPLITS}")
        jobs = [j for j in jobs if j.split in splits]
    if shard is not None:
        i, n = shard
        if not 0 <= i < n:
            raise ValueError(f"shard must be i/n with 0 <= i < n, got {i}/{n}")
        jobs = jobs[i::n]
    _check_sim_settings(out, sim or SimConfig())
    _check_generator(out, generator, only)
    remove_stale_temps(out)
    todo = interleave([j for j in jobs if not _done(out, j)])
    skipped = len(jobs) - len(todo)
    t0 = time.perf_counter()
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc="labelling", unit="obj", disable=not progress)
    try:
        if workers == 1:
            for j in todo:
                s = label_object(j)
                bar.set_postfix_str(f"{s['name']} {s['successes']}/{s['candidates']}")
                bar.update()
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Pool(workers) as pool:
                for s in pool.imap_unordered(label_object, todo):
                    bar.set_postfix_str(f"{s['name']} {s['successes']}/{s['candidates']}")
                    bar.update()
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    stats = _load_stats(out, jobs)
    kept = {s["name"] for s in stats if s["successes"] >= min_successes}
    all_split: dict[str, list[str]] = {sp: [] for sp in SPLITS}
    for cat in categories:
        split = {
            sp: [j.name for j in jobs if j.category == cat and j.split == sp and j.name in kept]
            for sp in SPLITS
        }
        for sp in SPLITS:
            all_split[sp] += split[sp]
        _atomic(out / "splits" / f"{cat}.json", lambda p, s=split: write_split(p, s))
    _atomic(out / "splits" / "all.json", lambda p: write_split(p, all_split))
    manifest = {
        "format": "equigrasp-generated",
        "version": 1,
        "settings": {
            "counts": {k: list(v) for k, v in counts.items()},
            "categories": list(categories),
            "candidates": candidates,
            "min_successes": min_successes,
            "seed": seed,
            "splits": list(splits) if splits is not None else list(SPLITS),
            "sim": dataclasses.asdict(sim or SimConfig()),
            "antipodal": dataclasses.asdict(antipodal or AntipodalConfig()),
            "robust": dataclasses.asdict(robust),
            "generator": generator,
            "only": list(only),
        },
        "objects": len(jobs),
        "objects_labelled_now": len(todo),
        "objects_skipped_as_done": skipped,
        "objects_kept": len(kept),
        "wall_s_this_run": wall,
        "per_category": _summarise(stats, min_successes),
    }
    _atomic(out / "manifest.json", lambda p: p.write_text(json.dumps(manifest, indent=2)))
    if pack_to is not None:
        manifest["pack"] = pack(out, pack_to, min_successes)
    return manifest


def pack(
    src: str | Path,
    dest: str | Path,
    min_successes: int | None = None,
    base: str | Path | None = None,
    so_far: bool = False,
    add: bool = False,
) -> dict[str, int]:
    """Build the compact benchmark (:mod:`equigrasp.data.benchmark`) from a generated folder.

    Objects in the folder's split files are packed; ``min_successes`` can filter further.
    With ``so_far`` the folder may still be labelling: every object whose stats file is
    written is packed, in name order, into the split its stats name (``min_successes``
    defaults to 1 there, as no manifest holds the setting).
    With ``base`` (a compact benchmark folder) ``dest`` becomes an overlay: loading it gives
    ``base`` with the categories generated in ``src`` replaced. A split that ``src`` did not
    label (``data generate --splits``) keeps ``dest``'s packed file if there is one, and
    otherwise takes the base's own objects of those categories (labels as stored there, to
    float32 rounding), so that relabelling only the training objects leaves validation and
    test as they were. With ``add`` (needs ``base``) the objects of ``src`` are added to the
    base's objects of the same categories and splits instead of replacing them (base's
    first), e.g. more objects of one kind for a category's training split.
    Returns ``{file: bytes}``.
    """
    from equigrasp.data.acronym import read_acronym_grasps, read_split

    src = Path(src)
    if add and base is None:
        raise ValueError("adding objects to a benchmark needs its folder: give --base")
    if so_far:
        return _pack_so_far(src, dest, min_successes, base, add)
    if not (src / "manifest.json").is_file():
        raise FileNotFoundError(
            f"{src}: no manifest.json (the labelling has not finished); pack the objects "
            "labelled so far with --so-far"
        )
    if base is not None and not (Path(base) / "index.json").is_file():
        raise ValueError(f"overlay base {base}: no benchmark index.json there")
    table = read_split(src / "splits" / "all.json")
    manifest = json.loads((src / "manifest.json").read_text())
    ms = int(min_successes if min_successes is not None else manifest["settings"]["min_successes"])
    objects: dict[str, list[dict[str, Any]] | None] = {}
    info = {"settings": manifest["settings"], "per_category": manifest["per_category"]}
    infos: dict[str, Any] = {}
    for split in SPLITS:
        if not table[split] and (Path(dest) / f"{split}.npz").is_file():
            objects[split] = None  # not generated here: keep the packed split already there
            continue
        if not table[split] and base is not None:
            objects[split], infos[split] = _from_base(base, split, manifest["settings"])
            continue
        infos[split] = info
        objects[split] = []
        for name in table[split]:
            st = json.loads(_stats_path(src, name).read_text())
            tf, ok = read_acronym_grasps(src / "grasps" / f"{name}.h5")
            if ok.sum() >= ms:
                objects[split].append(_packed(st, tf, ok))
        if add:
            below, rec = _from_base(base, split, manifest["settings"])  # type: ignore[arg-type]
            objects[split] = below + objects[split]
            infos[split] = {**info, "added_to": rec}
    return write_benchmark(dest, objects, infos, base=base)


def _from_base(
    base: str | Path, split: str, settings: dict[str, Any]
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The packed objects of ``split`` in the benchmark ``base`` whose categories are
    ``settings["categories"]``, and their labelling record (the base's, marked as such)."""
    from equigrasp.data.benchmark import load_benchmark

    cats = tuple(settings["categories"])
    records = load_benchmark(base, splits=(split,), categories=cats)[split]
    objs = [
        {
            "category": r.category,
            "seed": r.meta["seed"],
            "params": r.meta["params"],
            "grasps": r.grasps,
            "num_candidates": r.meta["num_candidates"],
        }
        for r in records
    ]
    index = json.loads((Path(base) / "index.json").read_text())
    rec = {"from_base": str(base), **index.get("labelling", {}).get(split, {})}
    return objs, rec


def _packed(st: dict[str, Any], tf: np.ndarray, ok: np.ndarray) -> dict[str, Any]:
    """One object of :func:`~equigrasp.data.benchmark.write_benchmark` from its stats and
    its labelled candidates (``tf (C, 4, 4)``, ``ok (C,)``): the successes only."""
    return {
        "category": st["category"],
        "seed": st["seed"],
        "params": st["params"],
        "grasps": tf[ok],
        "num_candidates": len(tf),
    }


def _pack_so_far(
    src: Path,
    dest: str | Path,
    min_successes: int | None,
    base: str | Path | None,
    add: bool = False,
) -> dict[str, int]:
    """:func:`pack` of the objects labelled so far (see there)."""
    from equigrasp.data.acronym import read_acronym_grasps

    if not (src / "stats").is_dir():
        raise FileNotFoundError(f"{src}: no stats/ folder, so no object is labelled yet")
    ms = 1 if min_successes is None else int(min_successes)
    objects: dict[str, list[dict[str, Any]] | None] = {s: [] for s in SPLITS}
    for path in sorted((src / "stats").glob("*.json")):
        st = json.loads(path.read_text())
        h5 = src / "grasps" / f"{st['name']}.h5"
        if not h5.is_file() or int(st["successes"]) < ms:
            continue
        tf, ok = read_acronym_grasps(h5)
        objects[st["split"]].append(_packed(st, tf, ok))  # type: ignore[union-attr]
    info: dict[str, Any] = {"labelled_so_far": True, "min_successes": ms}
    for name in ("generator.json", "sim.json"):
        if (src / name).is_file():
            info[name.removesuffix(".json")] = json.loads((src / name).read_text())
    infos = {s: info for s in SPLITS}
    if add:
        cats = sorted({o["category"] for objs in objects.values() for o in objs or []})
        if not cats:  # an empty selection would take every category of the base
            raise ValueError(f"{src}: no object with >= {ms} successes labelled yet to add")
        for split in SPLITS:
            below, rec = _from_base(base, split, {"categories": cats})  # type: ignore[arg-type]
            objects[split] = below + (objects[split] or [])
            infos[split] = {**info, "added_to": rec}
    return write_benchmark(dest, objects, infos, base=base)
