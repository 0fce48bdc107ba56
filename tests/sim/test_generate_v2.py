"""Labelling with object generator 2: job order, generator bookkeeping, benchmark round trip."""

from __future__ import annotations

import pytest

from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.objects import make_object
from equigrasp.sim.generate import generate, interleave, make_jobs, pack


def test_interleave_mixes_streams_in_proportion() -> None:
    counts = {"train": (8, 4), "val": (2, 0), "test": (2, 2)}
    jobs = make_jobs("x", counts, ("laptop", "mug"), candidates=1)
    order = interleave(jobs)
    assert sorted(j.name for j in order) == sorted(j.name for j in jobs)
    # each (category, split) stream keeps its order
    for key in {(j.category, j.split) for j in jobs}:
        mine = [j.seed for j in order if (j.category, j.split) == key]
        assert mine == sorted(mine)
    # any prefix holds every stream in proportion to its size (to within one object)
    for cut in (4, 9):
        head = order[:cut]
        for key, size in {("laptop", "train"): 8, ("mug", "train"): 4, ("mug", "test"): 2}.items():
            share = sum(1 for j in head if (j.category, j.split) == key)
            assert abs(share - cut * size / len(jobs)) <= 1.0, (cut, key, share)


def test_generator_2_labels_packs_and_rebuilds(tmp_path) -> None:
    out = tmp_path / "gen"
    counts = {"train": (1,), "val": (0,), "test": (1,)}
    man = generate(
        out,
        counts,
        ("pencil",),
        candidates=16,
        min_successes=1,
        progress=False,
        seed=4,
        generator=2,
        pack_to=tmp_path / "bench",
    )
    assert man["settings"]["generator"] == 2 and man["objects_kept"] == 2
    records = load_benchmark(tmp_path / "bench", ("test",))["test"]
    assert [r.name for r in records] == ["pencil_400001"]
    # the packed parameters rebuild generator 2's object, not generator 1's
    want = make_object("pencil", 400001, generator=2).mesh.vertices
    assert records[0].meta["params"]["generator"] == 2
    rebuilt = make_object("pencil", params=records[0].meta["params"]).mesh.vertices
    assert rebuilt.tobytes() == want.tobytes()
    # resuming the folder with the other generator is refused before any work
    with pytest.raises(ValueError, match="generator 2"):
        generate(out, counts, ("pencil",), candidates=16, progress=False, seed=4, generator=1)


def test_only_selects_matching_seeds_in_order_and_keeps_them_reproducible(tmp_path) -> None:
    """``only`` gives the first seeds of the block whose options match, nothing else, and
    the objects are those seeds' own (the rebuilt mesh is the one labelled)."""
    from equigrasp.data.objects_v2 import matching_seeds_v2, parse_only, sample_params_v2

    counts = {"train": (3,), "val": (1,), "test": (0,)}
    jobs = make_jobs("x", counts, ("mug",), candidates=1, seed=5, generator=2, only=["handle=0"])
    seeds = [j.seed for j in jobs]
    # brute force over the block: exactly the first four seeds without a handle
    want = [s for s in range(500000, 500200) if sample_params_v2("mug", s)["handle"] == 0][:4]
    assert seeds == want == matching_seeds_v2("mug", 500000, 4, {"handle": 0})
    assert [j.split for j in jobs] == ["train", "train", "train", "val"]
    assert [j.index for j in jobs] == [0, 1, 2, 3]
    # without --only the same block gives consecutive seeds, some with handles
    plain = [j.seed for j in make_jobs("x", counts, ("mug",), candidates=1, seed=5, generator=2)]
    assert plain == [500000, 500001, 500002, 500003] != seeds
    assert parse_only("mug", ["handle=0", "solid=1"]) == {"handle": 0, "solid": 1}
    for bad, match in (
        (["handle"], "OPTION=VALUE"),
        (["radius=0.03"], "OPTION=VALUE"),  # continuous parameters are not options
        (["handle=7"], r"takes one of \(0, 1, 2\)"),
        (["handle=x"], "takes one of"),
    ):
        with pytest.raises(ValueError, match=match):
            parse_only("mug", bad)
    with pytest.raises(ValueError, match="generator 2"):
        make_jobs("x", counts, ("mug",), candidates=1, only=["handle=0"])


def test_only_is_recorded_and_a_resume_with_another_selection_is_refused(tmp_path) -> None:
    out = tmp_path / "cups"
    counts = {"train": (1,), "val": (0,), "test": (0,)}
    kw = dict(candidates=16, min_successes=1, progress=False, seed=5, generator=2)
    man = generate(out, counts, ("mug",), only=["handle=0"], **kw)
    assert man["settings"]["only"] == ["handle=0"]
    (name,) = [p.stem for p in (out / "stats").glob("*.json")]
    assert make_object("mug", int(name.split("_")[1]), generator=2).params["handle"] == 0
    with pytest.raises(ValueError, match="--only"):
        generate(out, counts, ("mug",), **kw)


def test_pack_add_appends_to_the_bases_objects_of_the_category(tmp_path, capsys) -> None:
    """``data pack --base B --add``: the category's objects are the base's and then the new
    ones (labels as stored), the other categories and splits the base's."""
    import json

    from equigrasp.cli import main

    counts = {"train": (1, 1), "val": (0, 1), "test": (0, 1)}
    kw = dict(candidates=16, min_successes=1, progress=False, generator=2)
    generate(tmp_path / "a", counts, ("pencil", "mug"), seed=4, pack_to=tmp_path / "v", **kw)
    cups = {"train": (2,), "val": (0,), "test": (0,)}
    generate(tmp_path / "c", cups, ("mug",), seed=5, only=["handle=0"], splits=["train"], **kw)
    rc = main(["data", "pack", str(tmp_path / "c"), str(tmp_path / "w"), "--base",
               str(tmp_path / "v"), "--add"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    v, w = load_benchmark(tmp_path / "v"), load_benchmark(tmp_path / "w")
    names = [r.name for r in w["train"] if r.category == "mug"]
    base_mugs = [r.name for r in v["train"] if r.category == "mug"]
    stats = [json.loads(p.read_text()) for p in sorted((tmp_path / "c" / "stats").glob("*"))]
    added = [st["name"] for st in stats if st["successes"] >= 1]  # the kept ones
    assert names == base_mugs + added and added
    for split in ("val", "test"):
        assert [r.name for r in w[split]] == [r.name for r in v[split]]
    got = {r.name: r.grasps for r in w["train"]}
    for r in v["train"]:  # the base's labels are carried over (float32 storage)
        assert abs(got[r.name] - r.grasps).max() < 1e-6
    index = json.loads((tmp_path / "w" / "index.json").read_text())
    assert index["base"]["replace_categories"] == ["mug"]
    assert "added_to" in index["labelling"]["train"]
    with pytest.raises(ValueError, match="--base"):
        pack(tmp_path / "c", tmp_path / "x", add=True)
    # adding a folder with nothing labelled yet is refused (it would copy every category)
    (tmp_path / "empty" / "stats").mkdir(parents=True)
    with pytest.raises(ValueError, match="no object"):
        pack(tmp_path / "empty", tmp_path / "x", base=tmp_path / "v", so_far=True, add=True)
    assert not (tmp_path / "x").exists()
