"""Labelling with object generator 2: job order, generator bookkeeping, benchmark round trip."""

from __future__ import annotations

import pytest

from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.objects import make_object
from equigrasp.sim.generate import generate, interleave, make_jobs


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
