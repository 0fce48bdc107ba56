"""The shipped pretrained models: they load, say how they were trained, and have learned.

The learning check is cheap (one test object, 50 grasps) but can fail: the shipped full-cloud
model must be much closer (EMD) to the object's successful grasps than an untrained model of
the same architecture, on a rotated copy of a test object it never saw.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from equigrasp import EquiGraspFlow
from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT
from equigrasp.demo import DEFAULT_MODEL
from equigrasp.metrics import emd

MODELS = DEFAULT_MODEL.parent
ROOT = Path(__file__).resolve().parents[1]
SHIPPED = {
    "full": ("full", "so3"),
    "full_noaug": ("full", "none"),
    "partial": ("partial", "none"),
    "paper_so3": ("full", "so3"),
    "paper_noaug": ("full", "none"),
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_model_loads_with_its_training_record(name: str) -> None:
    model = EquiGraspFlow.from_pretrained(MODELS / name)
    meta = json.loads((MODELS / name / "config.json").read_text())["metadata"]
    cloud, aug = SHIPPED[name]
    cfg = meta["train_config"]
    assert (cfg["data"]["cloud"], cfg["data"]["augmentation"]) == (cloud, aug)
    assert cfg["data"]["source"] == "benchmark"
    card = json.loads((MODELS / name / "config.json").read_text())["card"]
    assert meta.get("total_steps", meta["step"]) == card["training_steps"]
    stage, earlier = meta, []
    while "continued_from" in stage:  # trained in stages (train.init_from): the whole history
        prev = stage["continued_from"]
        assert stage["total_steps"] == prev.get("total_steps", prev["step"]) + stage["step"]
        earlier.append(
            (prev["train_config"]["data"]["cloud"], prev["train_config"]["data"]["augmentation"])
        )
        stage = prev
    # every earlier stage had the same cloud and augmentation, but for `partial`: its own
    # partial-cloud runs, then those of `full` it started from
    if name == "partial":
        own = next((i for i, e in enumerate(earlier) if e != (cloud, aug)), len(earlier))
        earlier, start = earlier[own:], ("full", "so3")
    else:
        start = (cloud, aug)
    assert earlier and all(e == start for e in earlier), earlier
    assert model.config.moment_channels == (not name.startswith("paper_"))
    # the paper's architecture: encoder 2 * sum(w_i * c_i) (c_0 = 2, c_i = 2 w_{i-1}) plus
    # (z + 1) * sum(w); field (z + 4) + 2 h_0 (z + 5) + 2 sum(h_j h_{j-1}) + 2 h_last; the
    # moment channels add (2 h_0 + 1) * 4
    expected = 635_343 if model.config.moment_channels else 633_291
    assert sum(p.numel() for p in model.parameters()) == expected


def test_every_shipped_folder_is_registered() -> None:
    from equigrasp.pretrained import PRETRAINED

    folders = {p.name for p in MODELS.iterdir() if (p / "config.json").is_file()}
    assert folders == set(PRETRAINED) == set(SHIPPED)


def test_shipped_full_model_beats_an_untrained_one() -> None:
    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.dataset import GraspDataset

    test = load_benchmark(DEFAULT_BENCHMARK_ROOT)["test"]
    rec = next(r for r in test if r.category == "mug")
    item = GraspDataset([rec], "test", cloud="full", num_rotations=2, seed=0)[1]  # rotated
    trained = EquiGraspFlow.from_pretrained(DEFAULT_MODEL).eval()
    torch.manual_seed(0)
    fresh = EquiGraspFlow(trained.config).eval()
    gt = item["grasps"].double()
    scores = []
    for model in (trained, fresh):
        g = model.sample(item["points"], 50, generator=torch.Generator().manual_seed(0))
        scores.append(emd(g.double(), gt, seed=0))
    assert scores[0] < 0.8 * scores[1], scores


def test_names_resolve_to_shipped_folders(tmp_path) -> None:
    import equigrasp
    from equigrasp.pretrained import MODELS_DIR, resolve_model

    assert resolve_model("paper_noaug") == MODELS_DIR / "paper_noaug"
    assert resolve_model(tmp_path) == tmp_path  # an existing folder wins
    assert resolve_model("elsewhere/model") == Path("elsewhere/model")
    with pytest.raises(ValueError, match=r"unknown pretrained model 'mugs'.*full, full_noaug"):
        equigrasp.load_pretrained("mugs")
    with pytest.raises(ValueError, match=r"unknown pretrained model 'mugs'.*paper_noaug"):
        resolve_model("mugs")
    assert isinstance(equigrasp.load_pretrained("partial"), EquiGraspFlow)
    with pytest.raises(ValueError, match=r"'graspnet_so3' is a baseline, not an EquiGraspFlow"):
        equigrasp.load_pretrained("graspnet_so3")
    assert equigrasp.load_pretrained().config.moment_channels  # the default is `full`


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("full_so3_moments", "'full'"),
        ("full_none_moments", "'full_noaug'"),
        ("partial_none_moments", "'partial'"),
        ("full_so3", "'paper_so3'"),
        ("full_none", "'paper_noaug'"),
        ("partial_none", "no longer shipped.*'partial'"),
    ],
)
def test_earlier_names_say_what_they_are_called_now(old: str, new: str) -> None:
    import equigrasp
    from equigrasp.pretrained import resolve_model

    for load in (resolve_model, equigrasp.load_pretrained):
        with pytest.raises(ValueError, match=rf"{old}' was renamed.*{new}.*shipped: full,"):
            load(old)


def test_shipped_benchmark_v2_relabels_only_the_pencils() -> None:
    """Benchmark v2 is v1 with robust pencil labels: the same objects, the other categories
    untouched, and every robust pencil success one of v1's (its exact pose succeeds too)."""
    import numpy as np

    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import BUILTIN_BENCHMARKS

    root = BUILTIN_BENCHMARKS["v2"]
    index = json.loads((root / "index.json").read_text())
    assert index["base"] == {"root": "../benchmark_v1", "replace_categories": ["pencil"]}
    assert index["labelling"]["test"]["settings"]["robust"]["trials"] == 4
    v1 = {r.name: r for r in load_benchmark(BUILTIN_BENCHMARKS["v1"], splits=("test",))["test"]}
    v2 = load_benchmark(root, splits=("test",))["test"]
    assert sorted(r.name for r in v2) == sorted(v1)
    kept = []
    for r in v2:
        old = v1[r.name].grasps
        if r.category != "pencil":
            np.testing.assert_array_equal(r.grasps, old)
            continue
        gap = np.abs(r.grasps[:, None] - old[None]).reshape(len(r.grasps), len(old), 16)
        assert (gap.max(-1).min(1) < 1e-6).all(), r.name
        kept.append(len(r.grasps) / len(old))
    assert len(kept) == 16 and 0.4 < float(np.mean(kept)) < 0.95


def test_shipped_benchmark_v3_relabels_the_pencils_at_1_ms() -> None:
    """Benchmark v3 is v2's recipe (robust pencil labels) simulated at the 1 ms default step:
    the same objects as v1, the other categories untouched, and the labels made with the
    simulator that ``equigrasp evaluate`` uses."""
    import numpy as np

    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import BUILTIN_BENCHMARKS
    from equigrasp.sim.mujoco_sim import SimConfig

    root = BUILTIN_BENCHMARKS["v3"]
    index = json.loads((root / "index.json").read_text())
    assert index["base"] == {"root": "../benchmark_v1", "replace_categories": ["pencil"]}
    for split in ("train", "val", "test"):
        settings = index["labelling"][split]["settings"]
        assert settings["robust"]["trials"] == 4
        assert settings["sim"]["timestep"] == SimConfig().timestep == 0.001
    v1 = {r.name: r for r in load_benchmark(BUILTIN_BENCHMARKS["v1"], splits=("test",))["test"]}
    v3 = load_benchmark(root, splits=("test",))["test"]
    assert sorted(r.name for r in v3) == sorted(v1)
    for r in v3:
        if r.category != "pencil":
            np.testing.assert_array_equal(r.grasps, v1[r.name].grasps)
        else:
            assert r.meta.get("params") == v1[r.name].meta.get("params"), r.name


def test_shipped_benchmark_v3_labels_hold_in_the_default_simulator() -> None:
    """v3's pencil labels were made with ``SimConfig()``: re-simulated exactly, nearly all hold
    (60 of the first test pencil's: all hold at 1 ms, 85% at the old 2 ms, so a change of the
    simulator's defaults that the labels no longer match fails here)."""
    import numpy as np

    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import BUILTIN_BENCHMARKS
    from equigrasp.sim.mujoco_sim import GraspSimulator, SimConfig, as_sim_object

    test = load_benchmark(BUILTIN_BENCHMARKS["v3"], splits=("test",), categories=("pencil",))
    rec = test["test"][0]
    labels = np.asarray(rec.grasps)
    pick = labels[np.random.default_rng(0).choice(len(labels), 60, replace=False)]
    sim = GraspSimulator(as_sim_object(list(rec.meta["parts"])), SimConfig())
    assert float(sim.evaluate(pick).success.mean()) >= 0.95


def test_shipped_benchmark_v5_has_robust_training_mugs_over_v4() -> None:
    """Benchmark v5 is v4 with its training mugs relabelled robustly (4 perturbed copies per
    success at 1 mm / 1 deg must hold, at the 1 ms step): the same mug objects as v4 in
    every split, validation and test mugs with v4's labels, fewer training mug labels."""
    import numpy as np

    from equigrasp.data.sources import BUILTIN_BENCHMARKS
    from equigrasp.sim.mujoco_sim import SimConfig

    root = BUILTIN_BENCHMARKS["v5"]
    index = json.loads((root / "index.json").read_text())
    assert index["base"] == {"root": "../benchmark_v4", "replace_categories": ["mug"]}
    train = index["labelling"]["train"]["settings"]
    assert train["robust"]["trials"] == 4 and train["generator"] == 2
    assert train["sim"]["timestep"] == SimConfig().timestep == 0.001
    v4idx = json.loads((BUILTIN_BENCHMARKS["v4"] / "index.json").read_text())
    assert index["counts"]["train"]["objects"] <= v4idx["counts"]["train"]["per_category"]["mug"]
    for split in ("val", "test"):
        assert "from_base" in index["labelling"][split]
        new = np.load(root / f"{split}.npz")
        old = np.load(BUILTIN_BENCHMARKS["v4"] / f"{split}.npz")
        mug = old["category"] == "mug"
        np.testing.assert_array_equal(new["seed"], old["seed"][mug])
        o = old["offsets"]
        idx = np.concatenate([np.arange(o[i], o[i + 1]) for i in np.flatnonzero(mug)])
        np.testing.assert_array_equal(new["pos"], old["pos"][idx])
        np.testing.assert_allclose(np.abs(new["quat"]), np.abs(old["quat"][idx]), atol=1e-7)
    new, old = np.load(root / "train.npz"), np.load(BUILTIN_BENCHMARKS["v4"] / "train.npz")
    assert set(new["seed"]) <= set(old["seed"][old["category"] == "mug"])
    assert len(new["pos"]) < 0.95 * sum(
        old["offsets"][i + 1] - old["offsets"][i] for i in np.flatnonzero(old["category"] == "mug")
    )


def test_shipped_benchmark_v6_keeps_the_v5_training_mug_labels_that_hold_at_2mm() -> None:
    """Benchmark v6 is an overlay on v4 whose training mug labels are a subset of v5's (those
    that held 2 copies at 2 mm / 2 deg), per mug; its validation and test mugs are v5's."""
    import numpy as np

    from equigrasp.data.sources import BUILTIN_BENCHMARKS

    root, v5 = BUILTIN_BENCHMARKS["v6"], BUILTIN_BENCHMARKS["v5"]
    index = json.loads((root / "index.json").read_text())
    assert index["base"] == {"root": "../benchmark_v4", "replace_categories": ["mug"]}
    rb = index["labelling"]["robustify"]
    assert (rb["trials"], rb["position_std"], rb["rotation_std_deg"]) == (2, 0.002, 2.0)
    assert rb["splits"] == ["train"]
    for split in ("val", "test"):
        new, old = np.load(root / f"{split}.npz"), np.load(v5 / f"{split}.npz")
        for key in ("seed", "offsets", "pos"):
            np.testing.assert_array_equal(new[key], old[key])
        # quaternions pass through a rotation matrix when written: equal to 1e-7
        assert np.abs(np.sum(new["quat"] * old["quat"], axis=1)).min() > 1 - 1e-6
    new, old = np.load(root / "train.npz"), np.load(v5 / "train.npz")
    np.testing.assert_array_equal(new["seed"], old["seed"])  # every mug kept
    on, oo = new["offsets"], old["offsets"]
    for i in range(len(new["seed"])):
        a, b = slice(on[i], on[i + 1]), slice(oo[i], oo[i + 1])
        assert 50 <= a.stop - a.start <= b.stop - b.start
        row = {p.tobytes(): j for j, p in enumerate(old["pos"][b])}  # positions round-trip
        j = [row[p.tobytes()] for p in new["pos"][a]]  # KeyError: not one of v5's labels
        dot = np.abs(np.sum(new["quat"][a] * old["quat"][b][j], axis=1))  # q and -q alike
        assert dot.min() > 1 - 1e-6
    assert len(new["pos"]) < 0.95 * len(old["pos"])


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_model_card_matches_its_training_record(name: str) -> None:
    """Every shipped model has a card (purpose, data, steps, augmentation, results, the
    cloud size it was trained on) that agrees with its training record and its results."""
    from equigrasp.pretrained import DEFAULT_MODEL_NAME, RENAMED, model_card

    cfg = json.loads((MODELS / name / "config.json").read_text())
    card, meta = cfg["card"], cfg["metadata"]
    assert card == model_card(name)
    for key in ("purpose", "training_data", "augmentation", "training_steps", "results"):
        assert card[key], key
    assert card["name"] == name and RENAMED[card["previous_name"]] == name
    assert card["default"] == (name == DEFAULT_MODEL_NAME)
    assert card["training_steps"] == meta.get("total_steps", meta["step"])
    data = meta["train_config"]["data"]
    assert card["cloud"] == data["cloud"] == SHIPPED[name][0]
    assert card["augmentation"].split(":")[0] == data["augmentation"]
    assert card["points"] == {"full": 1024, "partial": 512}[data["cloud"]]
    lo, hi = card["training_spread_m"]
    assert 0.01 < lo < hi < 0.3
    success = card["results"]["simulated_success_pct"]
    cats = ("laptop", "mug", "bowl", "pencil")
    assert abs(sum(success[c] for c in cats) / 4 - success["mean"]) < 0.1
    # the numbers are those of docs/results (when the checkout has them)
    exp = "partial" if data["cloud"] == "partial" else "average"
    res = ROOT / "docs" / "results" / name / f"{exp}.json"
    if res.is_file():
        per_cat = json.loads(res.read_text())["summary"]["per_category"]
        for c in cats:
            assert success[c] == round(per_cat[c]["success"], 1), c
            assert card["results"]["emd"][c] == round(per_cat[c]["emd"], 3), c


def test_the_default_model_is_the_best_full_cloud_model() -> None:
    from equigrasp.pretrained import DEFAULT_MODEL_NAME, PRETRAINED, model_card

    assert PRETRAINED[0] == DEFAULT_MODEL_NAME == "full" == DEFAULT_MODEL.name
    full = [n for n in PRETRAINED if model_card(n)["cloud"] == "full"]
    best = max(full, key=lambda n: model_card(n)["results"]["simulated_success_pct"]["mean"])
    assert best == "full"


def test_shipped_benchmark_v4_is_generator_2_labelled_with_the_default_simulator() -> None:
    """v4: objects of the second generator (rebuilt from their stored parameters), labelled
    with ``SimConfig()``; re-simulated, the stored successes of a test object of every
    category hold (the simulator is deterministic, so all of them do)."""
    import numpy as np

    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import BUILTIN_BENCHMARKS
    from equigrasp.sim.mujoco_sim import GraspSimulator, SimConfig

    root = BUILTIN_BENCHMARKS["v4"]
    index = json.loads((root / "index.json").read_text())
    ours = json.loads(json.dumps(dataclasses.asdict(SimConfig())))
    for split in ("train", "val", "test"):
        run = index["labelling"][split]["settings"]  # the finished run's manifest
        assert run["generator"] == 2 and run["sim"] == ours, split
        assert set(index["counts"][split]["per_category"]) == {"laptop", "mug", "bowl", "pencil"}
    test = load_benchmark(root, splits=("test",))["test"]
    firsts = {}
    for rec in test:
        firsts.setdefault(rec.category, rec)
    for cat, rec in firsts.items():
        assert rec.meta["params"]["generator"] == 2, cat
        labels = np.asarray(rec.grasps)
        pick = labels[np.random.default_rng(0).choice(len(labels), 12, replace=False)]
        ok = GraspSimulator(list(rec.meta["parts"]), SimConfig()).evaluate(pick).success
        assert ok.all(), (cat, rec.name, ok)


def test_shipped_baselines_load_with_their_training_record() -> None:
    """Each shipped baseline: registered, the sampler only (no GraspNet encoder), at most
    10 MB, its card's steps and augmentation those of its training config."""
    from equigrasp.baselines import load_model, saved_model_type
    from equigrasp.pretrained import BASELINES, BASELINES_DIR, resolve_model

    folders = {p.name for p in BASELINES_DIR.iterdir() if (p / "config.json").is_file()}
    assert folders == set(BASELINES)
    for name in BASELINES:
        folder = resolve_model(name)
        assert folder == BASELINES_DIR / name
        kind, aug = name.split("_")
        assert saved_model_type(folder) == kind
        saved = json.loads((folder / "config.json").read_text())
        cfg, card = saved["metadata"]["train_config"], saved["card"]
        assert cfg["data"]["augmentation"] == {"so3": "so3", "noaug": "none"}[aug]
        assert card["augmentation"] == cfg["data"]["augmentation"]
        assert card["training_steps"] == saved["metadata"]["step"] > 0
        assert sum(f.stat().st_size for f in folder.iterdir()) <= 10_000_000
        model = load_model(folder)
        if kind == "graspnet":
            assert saved["includes_encoder"] is False and not model.has_encoder
        poses = model.sample(torch.randn(256, 3) * 0.05, 4, generator=torch.Generator())
        assert poses.shape == (4, 4, 4) and bool(torch.isfinite(poses).all())


def test_shipped_baseline_cards_give_the_results_of_their_own_weights() -> None:
    """Each baseline card's results are the shipped comparisons' rows for that model, and
    those rows were measured on these very weights (the digest in their request)."""
    from equigrasp.evaluate.compare import model_digest
    from equigrasp.pretrained import BASELINES, resolve_model

    results = Path(__file__).resolve().parents[1] / "docs" / "results" / "baselines"
    for name in BASELINES:
        folder = resolve_model(name)
        card = json.loads((folder / "config.json").read_text())["card"]["results"]
        for root, key in (("v1", "v1_test"), ("real", "real_objects")):
            cmp = json.loads((results / root / "compare.json").read_text())
            (label,) = [m["label"] for m in cmp["models"] if m["model"] == name]
            for exp in ("average", "consistency", "timing"):
                run = json.loads((results / root / "models" / label / f"{exp}.json").read_text())
                assert run["request"]["model_sha256"] == model_digest(folder), (name, root, exp)
            mean = cmp["table1"][label]["mean"]
            assert card[key]["simulated_success_pct"]["mean"] == round(mean["success"], 1)
            assert card[key]["emd"]["mean"] == round(mean["emd"], 3)
            ms = cmp["table4"]["models"][label]["sample_ms_median"]
            assert card[key]["ms_per_100_grasps"] == round(ms)


def test_filtered_results_on_a_card_are_those_of_its_files() -> None:
    """A card's ``with_collision_filter`` (and ``_dense``) numbers are the filtered
    evaluations' own, run through the filter at the margin and with the extra points of the
    view that the setting names."""
    import numpy as np

    from equigrasp.pretrained import PRETRAINED, model_card

    keys = ("with_collision_filter", "with_collision_filter_dense")
    cards = {(n, k): model_card(n)["results"].get(k) for n in PRETRAINED for k in keys}
    cards = {nk: c for nk, c in cards.items() if c}
    assert {("partial", k) for k in keys} <= set(cards)
    for (name, key), card in cards.items():
        v4 = ROOT / card["v4_test"]["files"] / "partial.json"
        real = ROOT / card["real_objects"]["files"] / "partial.json"
        for path in (v4, real):
            assert path.is_file(), f"{name} card {key}: {path} is missing"
            res = json.loads(path.read_text())
            assert res["settings"]["collision_filter"], path
            assert f"{1000 * res['settings']['collision_margin']:g} mm" in card["setting"]
            extra = int(res["settings"].get("filter_points", 0))
            assert (extra > 0) == key.endswith("_dense"), path
            assert not extra or f"--filter-points {extra}" in card["setting"]
            assert res["provenance"]["model_steps"] == model_card(name)["training_steps"]
        res = json.loads(v4.read_text())["summary"]
        success = card["v4_test"]["simulated_success_pct"]
        for c, entry in res["per_category"].items():
            assert success[c] == round(entry["success"], 1), c
        assert success["mean"] == round(res["mean"]["success"], 1)
        objs = json.loads(real.read_text())["summary"]["per_object"]
        got = card["real_objects"]
        assert got["simulated_success_pct_mean_over_objects"] == round(
            float(np.mean([o["success"] for o in objs])), 1
        )
        assert got["emd_mean_over_objects"] == round(float(np.mean([o["emd"] for o in objs])), 3)


@pytest.mark.parametrize("name", ["partial", "full"])
def test_the_grasp_evaluators_were_trained_on_training_objects_only(name: str) -> None:
    """The grasp evaluator beside ``name`` loads, was trained on the grasps of the shipped
    checkpoint (its step count), and every object it was trained on is a training object of
    benchmark v6 (whose objects are v4's; v6 overlays new labels) and none of its validation
    or test objects."""
    import numpy as np

    from equigrasp.core.evaluator import EVALUATOR_CONFIG, GraspEvaluator
    from equigrasp.data.sources import BUILTIN_BENCHMARKS
    from equigrasp.pretrained import model_card

    folder = MODELS / name
    GraspEvaluator.from_pretrained(folder)
    meta = json.loads((folder / EVALUATOR_CONFIG).read_text())["metadata"]
    assert meta["trained_for"] == f"{name} ({model_card(name)['training_steps']} steps)"
    used = meta["training_objects"]
    assert (used["root"], used["split"]) == ("v6", "train") and len(used["names"]) > 400
    root = BUILTIN_BENCHMARKS["v4"]
    index = json.loads((root / "index.json").read_text())

    def names(split: str) -> set[str]:
        with np.load(root / index["splits"][split]) as z:
            return {f"{c}_{s}" for c, s in zip(z["category"], z["seed"], strict=True)}

    assert set(used["names"]) <= names("train")
    assert not set(used["names"]) & (names("val") | names("test"))
    assert set(meta["held_out_objects"]) <= set(used["names"])
