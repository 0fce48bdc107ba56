"""The run configuration (model, data, train, val) that training writes and evaluation reads:
YAML files merged over defaults, with ``--set a.b=value`` overrides; device checks.

Every key, its type, default and allowed values are declared once, as the fields of
:class:`RunConfig` and its sections :class:`DataConfig` (with :class:`AcronymConfig` and
:class:`SyntheticConfig`), :class:`TrainConfig` and :class:`ValConfig`; merging, checking
and the ``--set`` syntax (that of the simulator's ``--sim-set`` too) come from those
declarations (:mod:`equigrasp._typed`). A config travels as a plain dict of that shape
(:data:`DEFAULTS` is ``RunConfig()`` as one), the shape of the ``train_config`` a trained
model's ``config.json`` records.

Unknown keys are an error (a typo must not silently train the wrong model). The ``model``
section is free-form here: its ``type`` picks the model (:func:`equigrasp.baselines.build_model`):
absent or ``equigraspflow``, the other keys are :class:`equigrasp.core.model.EquiGraspFlowConfig`
fields (paper defaults); ``graspnet`` or ``se3dif``, the fields of that baseline's config.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from equigrasp._typed import (
    assignments_update,
    check_fields,
    lookup,
    merge_fields,
    must_be,
    rule,
    setting,
)

__all__ = [
    "DEFAULTS",
    "AcronymConfig",
    "DataConfig",
    "RunConfig",
    "SyntheticConfig",
    "TrainConfig",
    "ValConfig",
    "apply_overrides",
    "check_device",
    "load_config",
    "merge",
    "validate",
]

#: How messages name a key of the run config.
_WHAT = "config key"


def _check_device_name(key: str, value: Any, auto: bool = True) -> None:
    """The syntax of a device name only: a config may be read where its device is absent."""
    import torch

    allowed = f"{'auto, ' if auto else ''}cpu, cuda, cuda:N or mps"
    if not isinstance(value, str):
        raise must_be(key, allowed, value)
    if auto and value == "auto":
        return
    try:
        dev = torch.device(value)
    except (RuntimeError, ValueError):
        raise must_be(key, allowed, value) from None
    if dev.type not in ("cpu", "cuda", "mps"):
        raise must_be(key, allowed, value)


@dataclass(frozen=True)
class AcronymConfig:
    """``data.acronym``: ACRONYM's files (``data.source: acronym``).

    Attributes:
        grasps_dir: folder of the grasp h5 files.
        mesh_root: folder the h5 files' mesh paths are relative to.
        split_file: JSON split of h5 stems.
        min_success: objects with fewer successful grasps are skipped.
    """

    grasps_dir: str | None = None
    mesh_root: str | None = None
    split_file: str | None = None
    min_success: int = setting(100, ge=0)


@dataclass(frozen=True)
class SyntheticConfig:
    """``data.synthetic``: procedural objects with analytic antipodal grasps
    (``data.source: synthetic``).

    Attributes:
        categories: object categories generated.
        train_seeds, val_seeds, test_seeds: object seeds of each split.
        n_grasps: grasps per object.
    """

    categories: list[str] = field(
        default_factory=lambda: ["laptop", "mug", "bowl", "pencil"],
        metadata=rule(choices="equigrasp.data.names:CATEGORIES"),
    )
    train_seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3], metadata=rule(ge=0))
    val_seeds: list[int] = field(default_factory=lambda: [4], metadata=rule(ge=0))
    test_seeds: list[int] = field(default_factory=lambda: [5], metadata=rule(ge=0))
    n_grasps: int = setting(200, ge=1)


@dataclass(frozen=True)
class DataConfig:
    """``data``: where the training objects come from.

    Attributes:
        source: ``benchmark``, ``acronym`` or ``synthetic``.
        root: benchmark folder, or a shipped one by name: ``v1`` (``None``), ``v2``,
            ``v3``, ``v4``.
        categories: categories used; ``None``: all.
        cloud: ``full`` or ``partial`` point clouds.
        num_points: points per cloud; ``None``: 1024 full, 512 partial.
        augmentation: ``none`` or ``so3`` (random rotations, training only).
        acronym: :class:`AcronymConfig`.
        synthetic: :class:`SyntheticConfig`.
    """

    source: str = setting("benchmark", choices="equigrasp.data.sources:SOURCES")
    root: str | None = None
    categories: list[str] | None = None
    cloud: str = setting("full", choices=("full", "partial"))
    num_points: int | None = setting(None, ge=1)
    augmentation: str = setting("so3", choices=("none", "so3"))
    acronym: AcronymConfig = field(default_factory=AcronymConfig)
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)


@dataclass(frozen=True)
class TrainConfig:
    """``train``: optimisation, logging and the device (paper defaults).

    Attributes:
        steps: optimizer steps.
        batch_clouds: global batch, clouds per step (split over ranks).
        grasps_per_cloud: grasps sampled from each object's successful grasps.
        lr: (peak) learning rate of Adam.
        weight_decay: Adam's L2 regularisation.
        grad_clip: max gradient norm; ``None``: off.
        lr_schedule: ``constant`` or ``cosine`` (to ``lr_min`` at ``steps``).
        warmup_steps: linear warm-up from 0 to ``lr`` over this many steps.
        lr_min: cosine end value.
        log_every: CSV/TensorBoard rows every n steps.
        checkpoint_every: steps between checkpoints.
        device: ``auto``, ``cpu``, ``cuda``, ``cuda:N`` or ``mps``.
        dtype: ``float32`` or ``float64``.
        precision: ``full`` (``dtype`` throughout), ``bf16`` (bfloat16 matmuls, float32
            elsewhere; every model type has this path) or ``fast32`` (EquiGraspFlow's fast
            path in float32, for CPUs without native bfloat16; best with ``compile``);
            validation runs at ``full``.
        compile: ``torch.compile`` the VN encoders' per-edge kernels
            (:func:`equigrasp.core.fast.compile_encoder`, for the rest of the process;
            needs a C++ compiler, the first steps pay a one-off compilation).
        tensorboard: write TensorBoard logs (only if tensorboard is importable).
        threads: ``torch.set_num_threads``; ``None``: leave.
        init_from: model folder (``save_pretrained``) to start from; ``None``: random init.
    """

    steps: int = setting(100000, ge=0)
    batch_clouds: int = setting(4, ge=1)
    grasps_per_cloud: int = setting(1000, ge=1)
    lr: float = setting(1.0e-4, ge=0, finite=True)
    weight_decay: float = setting(1.0e-5, ge=0, finite=True)
    grad_clip: float | None = setting(None, gt=0, finite=True, null="off")
    lr_schedule: str = setting("constant", choices=("constant", "cosine"))
    warmup_steps: int = setting(0, ge=0)
    lr_min: float = setting(0.0, ge=0, finite=True)
    log_every: int = setting(1, ge=1)
    checkpoint_every: int = setting(500, ge=1)
    device: str = setting("auto", check=_check_device_name)
    dtype: str = setting("float32", choices=("float32", "float64"))
    precision: str = setting("full", choices=("full", "bf16", "fast32"))
    compile: bool = False
    tensorboard: bool = True
    threads: int | None = setting(None, ge=1)
    init_from: str | None = None


@dataclass(frozen=True)
class ValConfig:
    """``val``: validation during training.

    Attributes:
        every: steps between validations (0: only at the end).
        objects: val objects used (spread over categories).
        rotations: Super-Fibonacci rotations per object.
        grasps: generated grasps per cloud for the EMD.
        loss_grasps: ground-truth grasps per cloud for the validation loss.
        ode_steps: ODE steps of the sampler.
        guidance: classifier-free guidance scale.
        solver: the ODE solver (:data:`equigrasp.core.flow.SOLVERS`).
    """

    every: int = setting(1000, ge=0)
    objects: int = setting(8, ge=0)
    rotations: int = setting(1, ge=0)
    grasps: int = setting(50, ge=1)
    loss_grasps: int = setting(200, ge=1)
    ode_steps: int = setting(20, ge=1)
    guidance: float = setting(2.0, finite=True)
    solver: str = setting("rkmk4", choices="equigrasp.core.flow:SOLVERS")


@dataclass(frozen=True)
class RunConfig:
    """A run's config: every key a config may set, with its default (the paper's
    hyper-parameters).

    Attributes:
        name: the run's name (its folder under ``runs/`` by default).
        seed: the random seed.
        model: free-form: ``type`` (``equigraspflow``, ``graspnet``, ``se3dif``) and that
            model's config fields; ``{}``: the paper's EquiGraspFlow.
        data: :class:`DataConfig`.
        train: :class:`TrainConfig`.
        val: :class:`ValConfig`.
    """

    name: str = "equigraspflow"
    seed: int = setting(0, ge=0)
    model: dict[str, Any] = field(default_factory=dict)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    val: ValConfig = field(default_factory=ValConfig)


#: :class:`RunConfig`'s defaults as the dict every config is merged over.
DEFAULTS: dict[str, Any] = dataclasses.asdict(RunConfig())


def merge(base: dict[str, Any], update: dict[str, Any], where: str = "") -> dict[str, Any]:
    """Recursive merge of ``update`` into a copy of ``base`` (a config dict, or its section
    at the dotted prefix ``where``); keys not declared there raise ``ValueError``.

    The ``model`` section is free-form here (checked by the model's own config).
    """
    section = lookup(RunConfig, where.rstrip("."), _WHAT)[0] if where else RunConfig
    return merge_fields(section, base, update, _WHAT, where)


def apply_overrides(cfg: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``["train.steps=10", "data.source=synthetic", ...]`` (values parsed as YAML)."""
    for update in assignments_update(overrides, RunConfig, _WHAT, "--set", "train.steps=10"):
        cfg = merge(cfg, update)
    return cfg


def check_device(name: Any, option: str, auto: bool = True) -> None:
    """Refuse a device name torch does not know or a device this machine lacks.

    ``option`` names the setting in the message (``train.device``, ``--device``); ``auto``
    allows ``"auto"`` (CUDA when there is one).
    """
    import torch

    _check_device_name(option, name, auto)
    if auto and name == "auto":
        return
    dev = torch.device(name)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{option}={name!r} but CUDA is not available on this machine")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise ValueError(f"{option}={name!r} but only {n} CUDA device(s) are visible")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{option}={name!r} but MPS is not available on this machine")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_field_types(m: dict[str, Any], fields: dict[str, Any]) -> None:
    """Types of the ``model`` keys ``m`` by the defaults of a config dataclass's ``fields``
    (``{name: dataclasses.Field}``): bools, integers, numbers, lists of integers or numbers,
    lists of lists of integers."""
    for name, value in m.items():
        key, default = f"model.{name}", fields[name].default
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise must_be(key, "true or false", value)
        elif isinstance(default, tuple):
            if default and all(isinstance(v, tuple) for v in default):
                ok = isinstance(value, list | tuple) and all(
                    isinstance(w, list | tuple) and all(_is_int(v) for v in w) for w in value
                )
                if not ok:
                    raise must_be(key, "a list of lists of integers", value)
            elif default and all(isinstance(v, float) for v in default):
                ok = isinstance(value, list | tuple) and all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in value
                )
                if not ok:
                    raise must_be(key, "a list of numbers", value)
            elif not isinstance(value, list | tuple) or not all(_is_int(v) for v in value):
                raise must_be(key, "a list of integers", value)
        elif isinstance(default, int):
            if not _is_int(value):
                raise must_be(key, "an integer", value)
        elif isinstance(default, float) and (
            not isinstance(value, int | float) or isinstance(value, bool)
        ):
            raise must_be(key, "a number", value)


#: A config class's own prefix of its messages (``"se3dif config: k must be ..."``).
_CONFIG_PREFIX = re.compile(r"^\w+ config: ")


def _check_model(m: dict[str, Any]) -> None:
    """The ``model`` section: ``model.type`` (absent: ``equigraspflow``) picks the config
    class (:func:`equigrasp.baselines.model_config`); the keys' types by its fields, then
    its own range checks (their messages prefixed with ``model.``)."""
    import dataclasses

    from equigrasp.baselines import CONFIG_TYPES, config_class, model_config

    m = dict(m)
    kind = m.pop("type", "equigraspflow")
    if kind == "equigraspflow":
        _check_equigraspflow(m)
        return
    if not isinstance(kind, str) or kind not in CONFIG_TYPES:
        raise must_be(
            "model.type", f"equigraspflow or one of {', '.join(sorted(CONFIG_TYPES))}", kind
        )
    fields = {f.name: f for f in dataclasses.fields(config_class(kind))}
    unknown = sorted(set(m) - set(fields))
    if unknown:
        keys = ", ".join("model." + k for k in unknown)
        raise ValueError(
            f"{keys}: not {'a key' if len(unknown) == 1 else 'keys'} of the {kind} model "
            f"(model.type={kind}); known: {sorted(fields)}"
        )
    _check_field_types(m, fields)
    try:
        model_config({"type": kind, **m})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"model.{_CONFIG_PREFIX.sub('', str(exc))}") from None


def _check_equigraspflow(m: dict[str, Any]) -> None:
    """Types of an EquiGraspFlow ``model`` section by :class:`EquiGraspFlowConfig`'s fields,
    then its own range checks (their messages prefixed with ``model.``)."""
    import dataclasses

    from equigrasp.core.model import EquiGraspFlowConfig

    fields = {f.name: f for f in dataclasses.fields(EquiGraspFlowConfig)}
    unknown = sorted(set(m) - set(fields))
    if unknown:
        raise ValueError(
            f"unknown EquiGraspFlow config keys {['model.' + k for k in unknown]}; "
            f"known: {sorted(fields)}"
        )
    _check_field_types(m, fields)
    try:
        EquiGraspFlowConfig.from_dict(dict(m))
    except ValueError as exc:
        raise ValueError(f"model.{exc}") from None


def _check_relations(cfg: dict[str, Any], todo: set[str]) -> None:
    """What no single key's declaration says: bf16 and fast32 need float32, and fast32 is
    EquiGraspFlow's own path."""
    if "train" in todo:
        t = cfg["train"]
        pr = t["precision"]
        if pr != "full" and t["dtype"] != "float32":
            raise ValueError(f"train.precision={pr} needs train.dtype=float32, got {t['dtype']!r}")
        kind = cfg.get("model", {}).get("type", "equigraspflow")
        if pr == "fast32" and kind != "equigraspflow":
            raise ValueError(
                f"train.precision=fast32 is EquiGraspFlow's fast path; model.type={kind} "
                "has full and bf16"
            )


def validate(cfg: dict[str, Any], sections: Sequence[str] | None = None) -> dict[str, Any]:
    """Check every key's type and value and return ``cfg``; a bad one raises a one-line
    ``ValueError`` naming the key, the value and what is allowed.

    ``sections`` limits the check to those top-level keys (e.g. ``["data"]`` where only the
    data is used). Device availability is not checked here (a config may be read on another
    machine): see :func:`check_device`.
    """
    todo = set(sections) if sections is not None else set(DEFAULTS)
    for key in todo:
        if key not in DEFAULTS:
            raise ValueError(f"validate: no config section {key!r}; known: {sorted(DEFAULTS)}")
    for key in DEFAULTS:  # declaration order: name, seed, model, data, train, val
        if key == "model" and key in todo:
            _check_model(cfg["model"])
        elif key in todo:
            check_fields(RunConfig, cfg, only=[key])
    _check_relations(cfg, todo)
    return cfg


def load_config(path: str | Path | None, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Defaults <- YAML file ``path`` (optional) <- ``overrides``; validated."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"config file not found: {p}")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"{p}: not valid YAML ({exc})") from exc
        if not isinstance(data, dict):
            raise ValueError(f"{p}: a config must be a mapping at the top level")
        try:
            cfg = merge(cfg, data)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from exc
    cfg = apply_overrides(cfg, overrides)
    return validate(cfg)
