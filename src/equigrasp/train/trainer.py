"""The training loop: flow matching on grasp sets, data-parallel, exactly resumable.

The model is built from the config's ``model`` section by
:func:`equigrasp.baselines.build_model`: EquiGraspFlow (flow matching), or a baseline
(``model.type``: ``graspnet``, ``se3dif``), which trains with its own loss. ``train_log.csv``
has a column per part of the model's loss (its ``loss(..., return_parts=True)`` names:
``rotation``, ``translation`` for EquiGraspFlow).

Randomness is keyed, not streamed. The global batch of step ``s`` has ``B =
train.batch_clouds`` slots; slot ``j`` takes object ``perm_e[(s B + j) mod n]`` (a seeded
permutation per epoch ``e``), draws its cloud, rotation and grasp subset from its own
:class:`~equigrasp.data.dataset.GraspDataset` (seed derived from ``(seed, j)``, call
counter set to ``s``) and the model's random draws (null condition, times, prior samples)
from a ``torch.Generator`` seeded by ``(seed, s, j)``. So every draw is a function of
``(seed, step, slot)`` only:

- ``--resume`` continues exactly (same subsequent losses as an uninterrupted run);
- with ``torchrun --nproc_per_node W`` rank ``r`` computes the slots ``j = r, r + W, ...``
  and the summed gradient equals the single-process gradient of the same global batch.

The loss of a step is the mean over slots of each cloud's flow-matching loss (mean over
its grasps); slots are back-propagated one at a time (gradient accumulation), which bounds
memory by one cloud. Gradients are all-reduced (sum) manually, one flat buffer per step;
BatchNorm running statistics (GraspNet) are combined over the ranks in slot order
(:mod:`equigrasp.train.running_stats`), so every rank holds the single-process values.

A kill at any instant loses at most the steps since the last checkpoint: ``latest/`` and
``best/`` are written completely into ``.latest.new/`` (``.best.new/``), flushed and swapped
in whole (:func:`equigrasp._io.replace_dir`), then ``state.safetensors`` is replaced
atomically, so the state never runs ahead of ``latest/``. The next start
(:func:`recover_run_folder`) removes what a kill left half-written; ``--resume`` drops the
log rows after the checkpoint, and a fresh run into the folder of a run that died before
its first checkpoint starts it afresh instead of appending to its logs.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import os
import random
import re
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import yaml

from equigrasp import _io
from equigrasp.baselines import build_model, load_model, model_type_of
from equigrasp.config import check_device, validate
from equigrasp.data.sources import load_records
from equigrasp.train.running_stats import RunningStats
from equigrasp.train.state import STATE_NAME, load_state, save_state

__all__ = ["Trainer", "learning_rate", "recover_run_folder", "train", "train_fields"]

TRAIN_LOG = "train_log.csv"
VAL_LOG = "val_log.csv"
#: ``train_log.csv`` columns of an EquiGraspFlow run; other models' loss parts replace
#: ``rotation`` and ``translation`` (:func:`train_fields`).
TRAIN_FIELDS = ["step", "loss", "rotation", "translation", "grad_norm", "lr", "elapsed_s"]
VAL_FIELDS = ["step", "val_loss", "val_emd", "best_emd"]


def _key(*parts: int) -> int:
    """A 63-bit seed from integers (numpy SeedSequence hashing)."""
    s = np.random.SeedSequence([int(p) % (2**63) for p in parts]).generate_state(2, np.uint32)
    return (int(s[0]) << 31 | int(s[1]) >> 1) & (2**63 - 1)


def train_fields(parts: list[str]) -> list[str]:
    """``train_log.csv`` columns for a model whose loss has the parts ``parts``."""
    fixed = ["step", "loss", "grad_norm", "lr", "elapsed_s"]
    clash = sorted(set(parts) & set(fixed))
    if clash:
        raise ValueError(f"loss part names {clash} clash with the train log's own columns")
    return [*fixed[:2], *parts, *fixed[2:]]


def learning_rate(t: dict[str, Any], step: int) -> float:
    """The learning rate of optimizer step ``step`` (0-based) from the ``train`` section.

    A pure function of the step (no scheduler state), so ``--resume`` stays exact. ``cosine``
    decays from ``lr`` to ``lr_min`` over ``steps``; ``warmup_steps`` ramps linearly first.
    """
    base, warm = float(t["lr"]), int(t.get("warmup_steps", 0))
    if warm > 0 and step < warm:
        return base * (step + 1) / warm
    if t.get("lr_schedule", "constant") == "cosine":
        total = max(int(t["steps"]) - warm, 1)
        frac = min(max(step - warm, 0) / total, 1.0)
        lo = float(t.get("lr_min", 0.0))
        return lo + 0.5 * (base - lo) * (1.0 + math.cos(math.pi * frac))
    return base


def _device(name: str) -> torch.device:
    check_device(name, "train.device")
    if name == "auto":
        if torch.cuda.is_available():
            local = int(os.environ.get("LOCAL_RANK", 0))
            return torch.device(f"cuda:{local}")
        return torch.device("cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and dev.index is None:
        dev = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}")
    return dev


def _compile_encoder() -> None:
    """``train.compile``: compiled per-edge kernels for this process (before any work)."""
    from equigrasp.core.fast import compile_encoder

    cxx = os.environ.get("CXX", "g++")
    if shutil.which(cxx) is None:
        raise ValueError(
            f"train.compile=true needs a C++ compiler for torch.compile ({cxx!r} not found; "
            "install g++ or set CXX), or set train.compile=false"
        )
    compile_encoder(True)


def _spread(records: list[Any], n: int) -> list[Any]:
    """Up to ``n`` records, round-robin over categories (deterministic)."""
    by_cat: dict[str, list[Any]] = {}
    for r in records:
        by_cat.setdefault(r.category, []).append(r)
    out: list[Any] = []
    i = 0
    while len(out) < min(n, len(records)):
        for c in sorted(by_cat):
            if i < len(by_cat[c]) and len(out) < n:
                out.append(by_cat[c][i])
        i += 1
    return out


class Trainer:
    """Holds the model, optimizer, data and logs of one run (see the module docstring).

    Args:
        cfg: a validated config (:func:`equigrasp.config.load_config`).
        out_dir: run folder (``state.safetensors``, ``latest/``, ``best/``, CSV logs).
        progress: show a tqdm bar (rank 0 only).
    """

    def __init__(self, cfg: dict[str, Any], out_dir: str | Path, progress: bool = True) -> None:
        from equigrasp.data.dataset import GraspDataset

        self.cfg = validate(cfg)
        self.out = Path(out_dir)
        self.progress = progress
        self.distributed = dist.is_available() and dist.is_initialized()
        self.rank = dist.get_rank() if self.distributed else 0
        self.world = dist.get_world_size() if self.distributed else 1
        t, d = cfg["train"], cfg["data"]
        if t["threads"]:
            torch.set_num_threads(int(t["threads"]))
        self.device = _device(str(t["device"]))
        if t.get("compile"):
            _compile_encoder()
        self.dtype = torch.float64 if t["dtype"] == "float64" else torch.float32
        self.seed = int(cfg["seed"])
        splits = ["train", "val"] if cfg["val"]["objects"] > 0 else ["train"]
        recs = load_records(d, splits)
        self.train_records = recs["train"]
        # seeded after loading (which may or may not run cached generators): the model's
        # initialisation and torch.initial_seed() (part of the dataset's RNG key) are fixed
        torch.manual_seed(self.seed)
        np.random.seed(self.seed % 2**32)
        random.seed(self.seed)
        self.model = build_model(dict(cfg["model"]))
        #: ``equigraspflow``, ``graspnet`` or ``se3dif``
        self.model_type = model_type_of(self.model)
        #: the names of the loss parts (train log columns), known after the first step
        self.loss_parts: list[str] | None = None
        self._parts_shared = False  # torchrun: the names were sent from rank 0
        if t.get("init_from"):  # e.g. continue a finished schedule with a fresh one
            self._init_from(str(t["init_from"]))
        self.model.to(device=self.device, dtype=self.dtype)
        if self.distributed:
            for p in self.model.parameters():
                dist.broadcast(p.data, 0)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=float(t["lr"]), weight_decay=float(t["weight_decay"])
        )
        self.batch = int(t["batch_clouds"])
        self.slots = [j for j in range(self.batch) if j % self.world == self.rank]
        #: torchrun with BatchNorm (GraspNet): running statistics combined over the ranks
        stats = RunningStats(self.model, self.batch) if self.distributed else None
        self.running_stats = stats if stats else None
        common = dict(cloud=d["cloud"], num_points=d["num_points"], dtype=self.dtype)
        self.datasets = {
            j: GraspDataset(
                self.train_records,
                "train",
                augmentation=d["augmentation"],
                seed=_key(self.seed, j, 1) % 2**31,
                max_grasps=int(t["grasps_per_cloud"]),
                **common,
            )
            for j in self.slots
        }
        self.val_dataset = None
        if "val" in recs and self.rank == 0:
            v = cfg["val"]
            self.val_dataset = GraspDataset(
                _spread(recs["val"], int(v["objects"])),
                "val",
                num_rotations=int(v["rotations"]),
                num_views=1,
                seed=self.seed,
                **common,
            )
        self.step = 0
        self.best_emd = math.inf

    def _init_from(self, folder: str) -> None:
        """Copy the weights of the saved model ``folder`` (``train.init_from``) into the
        model; its type and architecture must be the config's."""
        init = load_model(folder)
        kind = model_type_of(init)
        if kind != self.model_type:
            raise ValueError(
                f"train.init_from={folder!r} holds a {kind} model; the config's model section "
                f"is a {self.model_type} model (model.type)"
            )
        mine = self.model.config
        # a paper model may seed a moment-channel model: the moment weights start at zero,
        # so the new model starts out computing exactly the saved model's function
        adds_moments = (
            kind == "equigraspflow"
            and mine.moment_channels
            and not init.config.moment_channels
            and dataclasses.replace(init.config, moment_channels=True) == mine
        )
        if init.config != mine and not adds_moments:
            raise ValueError(
                f"train.init_from={folder!r}: its architecture differs from the "
                "config's model section"
            )
        if not getattr(init, "has_encoder", True):
            raise ValueError(
                f"train.init_from={folder!r} is a sampler-only {kind} folder (no encoder "
                "weights), which cannot be trained on; use a run's latest/ or best/ folder"
            )
        # equal configs but for moment_channels: only field.moment_weight is missing
        self.model.load_state_dict(init.state_dict(), strict=not adds_moments)

    # ------------------------------------------------------------------ random keys
    @functools.lru_cache(maxsize=4)  # noqa: B019 (a handful of epochs, trainer-lifetime)
    def _perm(self, epoch: int) -> np.ndarray:
        return np.random.default_rng([self.seed, epoch, 99]).permutation(len(self.train_records))

    def object_index(self, step: int, slot: int) -> int:
        """Train object of ``slot`` at ``step`` (epoch-wise seeded permutations)."""
        n = len(self.train_records)
        pos = step * self.batch + slot
        return int(self._perm(pos // n)[pos % n])

    def slot_generator(self, step: int, slot: int) -> torch.Generator:
        """The model's RNG for ``slot`` at ``step``."""
        g = torch.Generator(device=self.device)
        g.manual_seed(_key(self.seed, step, slot, 2))
        return g

    def slot_item(self, step: int, slot: int) -> dict[str, Any]:
        """The dataset item (cloud + grasps) of ``slot`` at ``step`` (this rank's slots)."""
        ds = self.datasets[slot]
        ds._calls = step  # the dataset's RNG is keyed by its call counter: make it the step
        return ds[self.object_index(step, slot)]

    # ------------------------------------------------------------------ one step
    def compute_gradients(self, step: int) -> dict[str, float]:
        """Zero and accumulate this rank's gradients of the global mean loss, all-reduced."""
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        # every model type has a bf16 path (config checks fast32's); validation runs at full
        extra = {"precision": self.cfg["train"].get("precision", "full")}
        sums: torch.Tensor | None = None
        stats = self.running_stats
        if stats is not None:
            stats.begin()
        for j in self.slots:
            item = self.slot_item(step, j)
            pts = item["points"].to(self.device).unsqueeze(0)
            grasps = [item["grasps"].to(self.device)]
            if stats is not None:
                stats.start_slot()
            loss, parts = self.model.loss(
                pts, grasps, generator=self.slot_generator(step, j), return_parts=True, **extra
            )
            if stats is not None:
                stats.end_slot(j)
            (loss / self.batch).backward()
            if self.loss_parts is None:
                train_fields(list(parts))  # names that clash with the log's columns fail here
                self.loss_parts = list(parts)
            vals = [loss.item(), *(parts[k].item() for k in self.loss_parts)]
            row_sums = torch.tensor(vals, dtype=torch.float64)
            sums = row_sums if sums is None else sums + row_sums
        if self.distributed and not self._parts_shared:
            names = [self.loss_parts]  # rank 0 has slot 0; a rank without slots learns them
            dist.broadcast_object_list(names, src=0)
            self.loss_parts = names[0]
            self._parts_shared = True
        assert self.loss_parts is not None
        if sums is None:
            sums = torch.zeros(1 + len(self.loss_parts), dtype=torch.float64)
        params = list(self.model.parameters())
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        if self.distributed:
            flat = torch.cat([p.grad.reshape(-1) for p in params])
            dist.all_reduce(flat)
            off = 0
            for p in params:
                p.grad.copy_(flat[off : off + p.numel()].view_as(p))
                off += p.numel()
            s = sums.to(self.device)
            dist.all_reduce(s)
            sums = s.cpu()
            if stats is not None:
                stats.finish(dist.all_reduce)
        sums /= self.batch
        return {
            "loss": float(sums[0]),
            **{k: float(v) for k, v in zip(self.loss_parts, sums[1:], strict=True)},
        }

    def train_step(self) -> dict[str, float]:
        """One optimizer step at ``self.step``; returns the logged row."""
        row = self.compute_gradients(self.step)
        params = list(self.model.parameters())
        clip = self.cfg["train"]["grad_clip"]
        if clip:
            gn = float(torch.nn.utils.clip_grad_norm_(params, float(clip)))
        else:
            gn = float(torch.sqrt(sum((p.grad.double() ** 2).sum() for p in params)))
        if not math.isfinite(row["loss"]):
            raise FloatingPointError(f"non-finite loss {row['loss']} at step {self.step + 1}")
        lr = learning_rate(self.cfg["train"], self.step)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.step()
        self.step += 1
        row.update(step=self.step, grad_norm=gn, lr=self.optimizer.param_groups[0]["lr"])
        return row

    # ------------------------------------------------------------------ validation
    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Validation loss and EMD on the fixed val items (rank 0; fixed RNG keys)."""
        from equigrasp.metrics import emd, subsample_ground_truth

        ds, v = self.val_dataset, self.cfg["val"]
        if ds is None:
            return {}
        self.model.eval()
        losses, emds = [], []
        for i in range(len(ds)):
            item = ds[i]
            pts = item["points"].to(self.device)
            gt = subsample_ground_truth(item["grasps"], int(v["loss_grasps"]), item["name"])
            g = torch.Generator(device=self.device)
            g.manual_seed(_key(self.seed, i, 3))
            losses.append(float(self.model.loss(pts[None], [gt.to(self.device)], generator=g)))
            g.manual_seed(_key(self.seed, i, 4))
            flow = {}  # the ODE options of EquiGraspFlow; the baselines have their own samplers
            if self.model_type == "equigraspflow":
                flow = {"steps": int(v["ode_steps"]), "guidance": float(v["guidance"])}
                flow["solver"] = str(v["solver"])
            gen = self.model.sample(pts, int(v["grasps"]), generator=g, **flow)
            emds.append(emd(gen.cpu(), item["grasps"], seed=item["name"]))
        self.model.train()
        return {"val_loss": float(np.mean(losses)), "val_emd": float(np.mean(emds))}

    # ------------------------------------------------------------------ persistence
    def _meta(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "best_emd": None if not math.isfinite(self.best_emd) else self.best_emd,
            "config": self.cfg,
            "world_size": self.world,
            "dataset_calls": {str(j): ds._calls for j, ds in self.datasets.items()},
        }

    def _model_meta(self) -> dict[str, Any]:
        return {"train_config": self.cfg, "step": self.step, "best_emd": self._meta()["best_emd"]}

    def _publish(self, name: str) -> None:
        """Write the model folder ``out/name`` whole: built aside, flushed, swapped in."""
        stage = _io.staging_dir(self.out / name)
        # GraspNet writes its sampler only by default: a run's folders keep the encoder too,
        # so that train.init_from can start from them
        extra = {"include_encoder": True} if self.model_type == "graspnet" else {}
        self.model.save_pretrained(stage, metadata=self._model_meta(), **extra)
        for f in stage.iterdir():
            _io.apply_umask(f)  # safetensors writes 0600
        _io.replace_dir(stage, self.out / name)

    def save(self) -> None:
        """Write ``latest/``, then the training state (rank 0; module docstring)."""
        if self.rank != 0:
            return
        self._publish("latest")
        save_state(self.out / STATE_NAME, self.model, self.optimizer, self._meta())

    def resume(self) -> None:
        """Continue from ``out/state.safetensors`` (all ranks read it)."""
        meta = load_state(self.out / STATE_NAME, self.model, self.optimizer)
        self.step = int(meta["step"])
        self.best_emd = math.inf if meta["best_emd"] is None else float(meta["best_emd"])
        for ds in self.datasets.values():
            ds._calls = self.step
        if self.rank == 0:  # the train log keeps its own header (the model's loss parts)
            for name, fields in ((TRAIN_LOG, None), (VAL_LOG, VAL_FIELDS)):
                _truncate_csv(self.out / name, fields, self.step)

    # ------------------------------------------------------------------ loop
    def run(self, on_step: Callable[[int], None] | None = None) -> dict[str, Any]:
        """Train to ``train.steps``; returns the last row and best EMD."""
        from tqdm.auto import tqdm

        t, v = self.cfg["train"], self.cfg["val"]
        total = int(t["steps"])
        writer = self._tensorboard() if self.rank == 0 else None
        bar = tqdm(
            total=total,
            initial=self.step,
            disable=not self.progress or self.rank != 0,
            desc=f"train {self.cfg['name']}",
            dynamic_ncols=True,
        )
        start = time.perf_counter()
        if self.step >= total and not (self.out / STATE_NAME).exists():
            self.save()  # train.steps=0: the initialised (untrained) model, e.g. a reference row
        row: dict[str, Any] = {}
        vrow: dict[str, Any] = {}
        try:
            while self.step < total:
                row = self.train_step()
                row["elapsed_s"] = time.perf_counter() - start
                if self.rank == 0 and (self.step % t["log_every"] == 0 or self.step == total):
                    assert self.loss_parts is not None
                    _append_csv(self.out / TRAIN_LOG, train_fields(self.loss_parts), row)
                    if writer is not None:
                        for k in ("loss", *self.loss_parts, "grad_norm"):
                            writer.add_scalar(f"train/{k}", row[k], self.step)
                last = self.step == total
                if (v["every"] and self.step % v["every"] == 0) or last:
                    vrow = self.validate() if self.rank == 0 else {}
                    if vrow:
                        if vrow["val_emd"] < self.best_emd:
                            self.best_emd = vrow["val_emd"]
                            self._publish("best")
                        vrow.update(step=self.step, best_emd=self.best_emd)
                        _append_csv(self.out / VAL_LOG, VAL_FIELDS, vrow)
                        if writer is not None:
                            writer.add_scalar("val/loss", vrow["val_loss"], self.step)
                            writer.add_scalar("val/emd", vrow["val_emd"], self.step)
                if self.step % t["checkpoint_every"] == 0 or last:
                    self.save()
                if self.distributed:
                    dist.barrier()
                post = {"loss": f"{row['loss']:.4f}"}
                if vrow:
                    post["val_emd"] = f"{vrow['val_emd']:.4f}"
                bar.set_postfix(post, refresh=False)
                bar.update(1)
                if on_step is not None:
                    on_step(self.step)
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        return {"step": self.step, "last": row, "best_emd": self.best_emd}

    def _tensorboard(self) -> Any:
        if not self.cfg["train"]["tensorboard"]:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            return None
        # events of a killed run after the resumed step are dropped (they are logged again)
        return SummaryWriter(str(self.out / "tensorboard"), purge_step=self.step + 1)


def _append_csv(path: Path, fields: list[str], row: dict[str, Any]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(
            {k: (repr(row[k]) if isinstance(row.get(k), float) else row.get(k)) for k in fields}
        )


def _truncate_csv(path: Path, fields: list[str] | None, step: int) -> None:
    """Keep the rows up to ``step`` (a killed run logs past its last checkpoint), each step
    once, in order; a row cut short by a kill is dropped. ``fields``: the columns written
    (``None``: the file's own header)."""
    if not path.exists():
        return
    rows: list[dict[str, Any]] = []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if fields is None:
            fields = list(reader.fieldnames or [])
        for r in reader:
            if None in r.values() or None in r or not str(r.get("step", "")).isdigit():
                continue  # cut short (missing fields) or not a row of this log
            if int(r["step"]) <= step and (not rows or int(r["step"]) > int(rows[-1]["step"])):
                rows.append(r)

    def write(tmp: Path) -> None:
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)

    _io.atomic_write(path, write)


#: What a run writes into its folder (removed when a fresh run starts over a dead one).
_RUN_FILES = (TRAIN_LOG, VAL_LOG, "config.yaml", "latest", "best", "tensorboard")
#: Temporaries of earlier versions and of safetensors (``.tmp`` + 6 characters).
_OLD_TEMPS = re.compile(
    r"\.tmp[A-Za-z0-9]{6}|\.state\.safetensors\.tmp\d+|.+\.(csv|json|safetensors)\.tmp"
)


def recover_run_folder(out: str | Path) -> list[Path]:
    """Repair what a kill during a checkpoint left in the run folder ``out``: a model folder
    caught between two renames is put back, half-built ``.latest.new``/``.best.new`` folders
    and temporary files are removed. Returns the removed temporaries."""
    out = Path(out)
    removed: list[Path] = []
    if not out.is_dir():
        return removed
    for name in ("latest", "best"):
        _io.recover_dir(out / name)
    for folder in (out, out / "latest", out / "best"):
        if folder.is_dir():
            removed += _io.remove_stale_temps(folder, recursive=False)
            for p in sorted(folder.iterdir()):
                if p.is_file() and _OLD_TEMPS.fullmatch(p.name):
                    p.unlink()
                    removed.append(p)
    return removed


def _start_afresh(out: Path) -> list[str]:
    """Remove the files of a run that died before its first checkpoint; returns their names."""
    gone = []
    for name in _RUN_FILES:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        else:
            continue
        gone.append(name)
    return gone


def _init_distributed() -> bool:
    """Join the ``torchrun`` process group when ``WORLD_SIZE > 1``; returns whether we did."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or dist.is_initialized():
        return False
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", 0)))
    dist.init_process_group(backend=backend)
    return True


def train(
    cfg: dict[str, Any],
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    on_step: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Train (or resume) a run in ``out_dir``; joins a ``torchrun`` group if launched so."""
    out = Path(out_dir)
    state = out / STATE_NAME
    cfg = validate(cfg)
    _device(str(cfg["train"]["device"]))  # a missing device fails before the data loads
    init = cfg["train"]["init_from"]
    if init and not (Path(init) / "config.json").is_file():
        raise FileNotFoundError(f"train.init_from: no model folder (config.json) at {init}")
    if resume:
        if not state.is_file():
            raise FileNotFoundError(f"--resume: no training state {state}")
        saved = _saved_config(state)
        for section in ("model", "data", "seed"):
            if saved.get(section) != cfg.get(section):
                raise ValueError(
                    f"--resume: config section {section!r} differs from the saved run in {out}"
                    " (only train/val settings such as train.steps may change)"
                )
    elif state.exists():
        raise ValueError(
            f"{out} already holds a training run; pass --resume to continue it or choose "
            "another --out"
        )
    joined = _init_distributed()
    try:
        trainer = Trainer(cfg, out, progress=progress)  # loads the data: fails early
        if trainer.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
            recover_run_folder(out)
            gone = [] if resume else _start_afresh(out)
            if gone:
                print(
                    f"note: {out} held a run that stopped before its first checkpoint "
                    f"(nothing to resume); removed its {', '.join(gone)} and starting afresh",
                    file=sys.stderr,
                )
            cfg_text = yaml.safe_dump(cfg, sort_keys=False)
            _io.atomic_write(out / "config.yaml", lambda p: p.write_text(cfg_text))
        if trainer.distributed:
            dist.barrier()
        if resume:
            trainer.resume()
        result = trainer.run(on_step=on_step)
        if joined:
            dist.barrier()  # no rank tears down gloo (rank 0 hosts the store) mid-exchange
    finally:
        if joined:
            dist.destroy_process_group()
    return result


def _saved_config(state: Path) -> dict[str, Any]:
    """The config saved in the training state ``state``; a one-line ``ValueError`` for a
    file that is not a whole EquiGrasp training state."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(state), framework="pt") as f:
            header = f.metadata() or {}
    except (SafetensorError, OSError) as exc:
        raise ValueError(f"corrupt training state {state}: {exc}") from None
    try:
        return json.loads(header["state"])["meta"]["config"]
    except (KeyError, TypeError, json.JSONDecodeError):
        raise ValueError(f"{state} is not an EquiGrasp training state") from None
