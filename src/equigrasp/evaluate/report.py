"""Reports of the evaluation experiments: JSON + Markdown table + PNG per experiment."""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any

from equigrasp.evaluate.experiments import PAPER

__all__ = ["combine_seeds", "write_report", "write_seeds_report"]


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}f}"


def _sampler(settings: dict[str, Any]) -> str:
    """``guidance g, n solver steps`` (EquiGraspFlow's ODE options), or ``the model's own
    sampler`` (a baseline: the options are ``None``); then ``, bf16`` (any precision but
    ``full``, by its name)."""
    precision = settings.get("precision", "full")
    tag = f", {precision}" if precision != "full" else ""
    if settings.get("steps") is None:
        return "the model's own sampler" + tag
    return f"guidance {settings['guidance']}, {settings['steps']} {settings['solver']} steps{tag}"


def _cats(per_category: dict[str, Any]) -> list[str]:
    return list(per_category)


def _average_md(res: dict[str, Any], label: str, paper_key: str | None) -> str:
    summ = res["summary"]["per_category"]
    cats = _cats(summ)
    head = "| train aug | model | " + " | ".join(c.capitalize() for c in cats) + " | mean |"
    sep = "|" + "---|" * (len(cats) + 3)
    aug = paper_key.split("_")[1] if paper_key else "?"
    lines = [
        f"# {res['experiment']} ({res['settings']['cloud']} cloud, "
        f"{res['settings']['rotations']} rotations"
        + (f" x {res['settings']['views']} views" if res["settings"]["views"] > 1 else "")
        + ")",
        "",
    ]
    for key, title, digits in (
        ("emd", "EMD (lower is better)", 4),
        ("success", "Simulated success rate (%)", 2),
    ):
        if all(summ[c][key] is None for c in cats):
            continue
        lines += [f"## {title}", "", head, sep]
        lines.append(
            f"| {aug} | {label} | "
            + " | ".join(_fmt(summ[c][key], digits) for c in cats)
            + f" | {_fmt(res['summary']['mean'][key], digits)} |"
        )
        for name, summ_ref in res.get("references", {}).items():
            rc = summ_ref["per_category"]
            lines.append(
                f"| {aug} | {label}: {name} | "
                + " | ".join(_fmt(rc.get(c, {}).get(key), digits) for c in cats)
                + f" | {_fmt(summ_ref['mean'][key], digits)} |"
            )
        if paper_key in PAPER:
            ref = PAPER[paper_key][key]
            vals = [ref.get(c) for c in cats]
            known = [v for v in vals if v is not None]
            mean = sum(known) / len(known) if known else None
            lines.append(
                f"| {aug} | EquiGraspFlow (paper, ACRONYM) | "
                + " | ".join(_fmt(v, digits) for v in vals)
                + f" | {_fmt(mean, digits)} |"
            )
        lines.append("")
    n_obj = {c: summ[c]["objects"] for c in cats}
    lines.append(
        f"Objects per category: {n_obj}. Grasps per object-rotation: "
        f"{res['settings']['grasps']} (EMD), {res['settings']['sim_grasps']} simulated; "
        f"{_sampler(res['settings'])}.{_filter_note(res)}{_sim_note(res['settings'])}"
    )
    return "\n".join(lines) + "\n"


def _filter_note(res: dict[str, Any]) -> str:
    """`` Collision filter: ...`` for the Markdown when the grasps went through it."""
    s = res["settings"]
    if not s.get("collision_filter"):
        return ""
    rows = [r for r in res.get("rows", []) if "filter_pass" in r]
    drawn = sum(float(r["filter_draws"]) for r in rows)  # draws of `grasps` grasps each
    passed = sum(float(r["filter_pass"]) * float(r["filter_draws"]) for r in rows)
    short = sum(int(r.get("filter_short", 0)) for r in rows)
    refs = " The held-out labelled grasps are not filtered." if res.get("references") else ""
    extra = int(s.get("filter_points") or 0)
    seen = (
        f"the cloud given to the model and {extra} more points of the same view"
        if extra
        else "the cloud given to the model"
    )
    limit = s.get("hidden_limit")
    hidden = (
        f", at most {100 * float(limit):g}% of the hand behind the seen surface"
        if limit is not None
        else ""
    )
    floor = s.get("density_floor")
    dense = (
        f", dropping grasps under {float(floor):g} of the drawn grasps' median density"
        if floor is not None
        else ""
    )
    pool = int(s.get("rank_pool") or 0)
    if pool:
        dense += (
            f"; {pool * int(s['grasps'])} grasps filled through it, of which the"
            f" {s['grasps']} the grasp evaluator scores highest are kept"
        )
    if s.get("min_score") is not None:
        dense += (
            ", and those the grasp evaluator gives a success probability under "
            f"{float(s['min_score']):g}"
        )
    spacings = s.get("palm_spacings")
    if spacings is not None:
        dense += (
            f", and those whose palm is nearer the cloud in front of it than {float(spacings):g}"
            " of its median point spacings"
        )
    refine = int(s.get("refine_steps") or 0)
    if refine:
        dense += (
            f"; the kept grasps refined {refine} step{'s' * (refine > 1)} on the grasp "
            "evaluator's score (1 mm and 1 degree a step)"
        )
    return (
        f" Collision filter on {seen} (hand boxes grown by "
        f"{1000 * float(s['collision_margin']):g} mm{hidden}, up to {s['filter_draws']} draws"
        # a result file without fixed_draws was drawn with fixed sizes
        + ("" if s.get("fixed_draws", True) else ", each later one sized to the shortfall")
        + ")"
        f"{dense}: "
        f"{_fmt(passed / drawn if drawn else None, 1)}% of all drawn grasps passed"
        + (f"; {short} grasps filled in from failing ones." if short else ".")
        + refs
    )


def _sim_note(settings: dict[str, Any]) -> str:
    """`` Simulator: ...`` for the Markdown: the timestep and any other overridden settings
    (empty for results written before the timestep was recorded)."""
    dt = settings.get("sim_timestep")
    if dt is None:
        return ""
    other = {k: v for k, v in (settings.get("sim_overrides") or {}).items() if k != "timestep"}
    extra = "".join(f", {k}={v}" for k, v in other.items())
    return f" Simulator timestep {1000 * float(dt):g} ms{extra}."


def _consistency_md(res: dict[str, Any], label: str) -> str:
    st = res["stats"]
    cats = list(st["emd"])
    fixed = (
        "the same latents"
        if res["settings"].get("fixed_draws") == "latent"
        else "prior samples rotated with the object"
    )
    guidance = res["settings"]["guidance"]
    lines = [
        f"# consistency ({res['settings']['rotations']} rotations, {fixed}"
        + (f", guidance {guidance})" if guidance is not None else ")"),
        "",
        "| model | metric | " + " | ".join(c.capitalize() for c in cats) + " |",
        "|" + "---|" * (len(cats) + 2),
    ]
    for key, digits in (("emd", 4), ("success", 2)):
        if key not in st:
            continue
        lines.append(
            f"| {label} | {key} mean ± std over rotations | "
            + " | ".join(
                f"{_fmt(st[key][c]['mean'], digits)} ± {st[key][c]['std']:.2e}" for c in cats
            )
            + " |"
        )
    lines += [
        "",
        f"Largest per-object EMD std over rotations: {res['max_emd_std']:.3e} "
        "(target <= 1e-4; exactly equivariant: 0 up to rounding)." + _sim_note(res["settings"]),
        "",
        "## EMD std over n rotations (averaged over objects)",
        "",
        "| rotations | " + " | ".join(c.capitalize() for c in cats) + " |",
        "|" + "---|" * (len(cats) + 1),
    ]
    for n, s in res["study"].items():
        lines.append(
            f"| {n} | "
            + " | ".join(f"{_fmt(s[c]['mean'])} ± {s[c]['std']:.2e}" for c in cats)
            + " |"
        )
    return "\n".join(lines) + "\n"


def _timing_md(res: dict[str, Any], label: str) -> str:
    s = res["settings"]
    lines = [
        f"# timing ({s['grasps']} grasps from {s['points']} points, {_sampler(s)})",
        "",
        "| model | device | time (ms) |",
        "|---|---|---|",
        f"| {label} | {res['device']} ({res['threads']} threads) | "
        f"{res['sample_ms_median']:.2f} (median of {s['repeats']}"
        + (
            f"; encoder {res['encoder_ms_median']:.2f}) |"
            if res.get("encoder_ms_median") is not None
            else ") |"
        ),
    ]
    for name, ms in res["paper_ms"].items():
        lines.append(f"| {name} (paper) | RTX 3090 | {ms:.2f} |")
    return "\n".join(lines) + "\n"


def _png(res: dict[str, Any], path: Path, label: str, paper_key: str | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    exp = res["experiment"]
    if exp in ("average", "partial"):
        summ = res["summary"]["per_category"]
        cats = _cats(summ)
        keys = [k for k in ("emd", "success") if any(summ[c][k] is not None for c in cats)]
        fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.6), squeeze=False)
        x = np.arange(len(cats))
        for ax, key in zip(axes[0], keys, strict=True):
            ours = [summ[c][key] or 0.0 for c in cats]
            err = [summ[c][f"{key}_std_objects"] or 0.0 for c in cats]
            ax.bar(x - 0.2, ours, 0.4, yerr=err, capsize=3, label=label)
            if paper_key in PAPER:
                ax.bar(
                    x + 0.2,
                    [PAPER[paper_key][key].get(c, 0.0) for c in cats],
                    0.4,
                    label="paper (ACRONYM)",
                )
            ax.set_xticks(x, [c.capitalize() for c in cats])
            ax.set_ylabel("EMD" if key == "emd" else "success rate (%)")
            ax.legend(fontsize=7)
        fig.suptitle(f"{exp}: {label}")
    elif exp == "consistency":
        fig, ax = plt.subplots(figsize=(6, 3.8))
        ns = sorted([int(n) for n in res["study"]] + [res["settings"]["rotations"]])
        for c in res["stats"]["emd"]:
            means, stds = [], []
            for n in ns:
                s = (
                    res["stats"]["emd"]
                    if n == res["settings"]["rotations"]
                    else res["study"][str(n)]
                )[c]
                means.append(s["mean"])
                stds.append(s["std"])
            ax.errorbar(ns, means, yerr=stds, capsize=4, marker="o", label=c.capitalize())
        ax.set_xlabel("number of rotations")
        ax.set_ylabel("EMD (mean ± std over rotations)")
        ax.set_xticks(ns)
        ax.legend(fontsize=7)
        ax.set_title(f"consistency: {label} (max std {res['max_emd_std']:.1e})")
    else:
        names = [label] + [f"{n} (paper)" for n in res["paper_ms"]]
        vals = [res["sample_ms_median"], *res["paper_ms"].values()]
        fig, ax = plt.subplots(figsize=(6, 3.4))
        ax.barh(names, vals)
        ax.set_xscale("log")
        ax.set_xlabel(f"ms for {res['settings']['grasps']} grasps")
        ax.set_title(f"sampling time ({res['device']})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _provenance_line(res: dict[str, Any]) -> str:
    """The report's last line: the model measured, its steps, and the split and source of
    the objects (``""`` without ``provenance``)."""
    prov = res.get("provenance")
    if not prov:
        return ""
    data = prov["data_source"] + (f" {prov['data_root']}" if prov.get("data_root") else "")
    steps = prov.get("model_steps")
    return (
        f"\nModel `{prov['model_dir']}`"
        + (f" ({steps} training steps)" if steps is not None else "")
        + f"; {res.get('split') or 'test'} objects from {data}.\n"
    )


def write_report(
    res: dict[str, Any], out_dir: str | Path, label: str, paper_key: str | None = None
) -> dict[str, Path]:
    """Write ``<experiment>.json``, ``.md`` and ``.png`` into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    exp = res["experiment"]
    paths = {k: out / f"{exp}.{k}" for k in ("json", "md", "png")}
    paths["json"].write_text(json.dumps({"model": label, **res}, indent=1))
    if exp in ("average", "partial"):
        md = _average_md(res, label, paper_key)
    elif exp == "consistency":
        md = _consistency_md(res, label)
    else:
        md = _timing_md(res, label)
    md += _provenance_line(res)
    paths["md"].write_text(md)
    _png(res, paths["png"], label, paper_key)
    return paths


def _over_seeds(values: list[float | None]) -> dict[str, Any]:
    """``{"per_seed", "mean", "std"}`` of one number over seeds (sample std, 0 for one seed;
    ``None`` where a seed has no value)."""
    known = [float(v) for v in values if v is not None]
    if len(known) < len(values):
        return {"per_seed": values, "mean": None, "std": None}
    std = statistics.stdev(known) if len(known) > 1 else 0.0
    return {"per_seed": known, "mean": statistics.fmean(known), "std": std}


def _combine_summaries(summaries: list[dict[str, Any]], keys: tuple[str, ...]) -> dict[str, Any]:
    cats = _cats(summaries[0]["per_category"])
    return {
        "per_category": {
            c: {k: _over_seeds([s["per_category"][c].get(k) for s in summaries]) for k in keys}
            for c in cats
        },
        "mean": {k: _over_seeds([s["mean"].get(k) for s in summaries]) for k in keys},
    }


def combine_seeds(results: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """One experiment's results at several seeds (``{seed: result JSON}``, as
    :func:`write_report` writes them) -> per category and key (``emd``, ``success``) the
    per-seed values with their mean and std, for the model and for each reference row.

    Raises ``ValueError`` when the results are not the same experiment on the same
    categories, so that nothing unlike is averaged."""
    if not results:
        raise ValueError("no results to combine")
    seeds = list(results)
    first = results[seeds[0]]
    for seed, res in results.items():
        if res["experiment"] != first["experiment"]:
            raise ValueError(
                f"seed {seed} is a {res['experiment']!r} result, seed {seeds[0]} "
                f"{first['experiment']!r}"
            )
        if list(res["summary"]["per_category"]) != list(first["summary"]["per_category"]):
            raise ValueError(f"seed {seed} has other categories than seed {seeds[0]}")
    keys = ("emd", "success")
    out: dict[str, Any] = {
        "experiment": first["experiment"],
        "seeds": seeds,
        "settings": {k: v for k, v in first["settings"].items() if k != "seed"},
        "summary": _combine_summaries([r["summary"] for r in results.values()], keys),
        "provenance": first.get("provenance"),
    }
    names = [set(r.get("references") or {}) for r in results.values()]
    common = [n for n in (first.get("references") or {}) if all(n in s for s in names)]
    if common:
        out["references"] = {
            n: _combine_summaries([r["references"][n] for r in results.values()], keys)
            for n in common
        }
    return out


def _seeds_md(comb: dict[str, Any], label: str) -> str:
    summ = comb["summary"]
    cats = _cats(summ["per_category"])
    seeds = ", ".join(str(s) for s in comb["seeds"])
    lines = [
        f"# {comb['experiment']} over seeds {seeds}",
        "",
        "Each cell: the seeds' values in order, then mean ± sample std over seeds.",
        "",
    ]

    def cell(e: dict[str, Any], digits: int) -> str:
        vals = " / ".join(_fmt(v, digits) for v in e["per_seed"])
        if e["mean"] is None:
            return vals
        return f"{vals} (**{_fmt(e['mean'], digits)}** ± {_fmt(e['std'], digits)})"

    rows = [(label, summ)] + [
        (f"{label}: {n}", r) for n, r in (comb.get("references") or {}).items()
    ]
    for key, title, digits in (
        ("emd", "EMD (lower is better)", 4),
        ("success", "Simulated success rate (%)", 2),
    ):
        if all(v is None for c in cats for v in summ["per_category"][c][key]["per_seed"]):
            continue  # e.g. success with --no-sim
        lines += [
            f"## {title}",
            "",
            "| model | " + " | ".join(c.capitalize() for c in cats) + " | mean |",
            "|" + "---|" * (len(cats) + 2),
        ]
        for name, s in rows:
            per = s["per_category"]
            cells = [cell(per[c][key], digits) if c in per else "-" for c in cats]
            lines.append(
                f"| {name} | " + " | ".join(cells) + f" | {cell(s['mean'][key], digits)} |"
            )
        lines.append("")
    lines.append(f"Per-seed results in seed<S>/.{_sim_note(comb['settings'])}")
    return "\n".join(lines) + "\n"


def write_seeds_report(comb: dict[str, Any], out_dir: str | Path, label: str) -> dict[str, Path]:
    """Write :func:`combine_seeds`' result as ``<experiment>_seeds.json`` and ``.md``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / f"{comb['experiment']}_seeds.{k}" for k in ("json", "md")}
    paths["json"].write_text(json.dumps({"model": label, **comb}, indent=1))
    paths["md"].write_text(_seeds_md(comb, label))
    return paths
