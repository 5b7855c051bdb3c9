"""The parsers of the sections that say what is learned and from what: ``env`` (the plant),
``data`` (its collection, or a log), ``model`` and ``train``. Each takes the file's top-level
reader and the sizes already read, and returns the section's dataclass."""

from __future__ import annotations

import re
from pathlib import Path

from snocp.problem.reader import _check_bounds, _Reader, _show
from snocp.problem.schema import (
    ACTIVATIONS,
    PRECISIONS,
    SELECT,
    START_WEIGHTS,
    AggregationConfig,
    DataConfig,
    EnvConfig,
    EvaluationConfig,
    ModelConfig,
    OCPConfig,
    ProbeConfig,
    TaskConfig,
    TrainConfig,
)

ENV_KEYS = ("id", "dt", "kwargs", "import", "entry_point", "state_labels", "control_labels")
DATA_KEYS = (
    "trajectories",
    "max_steps",
    "seed",
    "start_low",
    "start_high",
    "hold_steps",
    "source",
    "state_columns",
    "control_columns",
    "aggregation",
    "control_scales",
    "probes",
)
AGGREGATION_KEYS = (
    "rounds",
    "episodes",
    "steps",
    "noise",
    "quiet_steps",
    "epochs",
    "seed",
    "lr",
    "rollout_steps",
    "select",
    "repeat",
    "selection_episodes",
    "closed_loop_starts",
    "start_weights",
    "controller",  # read with the ocp and structured sections (snocp.problem.load.parse_rounds_controller)
    "processes",
)
PROBE_KEYS = ("samples", "state_low", "state_high", "seed", "control_scale")
MODEL_KEYS = (
    "hidden",
    "activation",
    "state_offset",
    "control_affine",
    "wrap_offset",
    "ensemble",
    "normalize",
    "zero_A_columns",
)
TRAIN_KEYS = (
    "epochs",
    "batch_size",
    "lr",
    "val_fraction",
    "seed",
    "threads",
    "normalize_loss",
    "jacobian_weight",
    "rollout_steps",
    "rollout_weight",
    "precision",
    "members",
    "processes",
    "lr_final",
    "weight_decay",
    "control_loss_weight",
    "control_loss_rows",
    "device",
)


def parse_env(top: _Reader) -> EnvConfig:
    """``env``: the plant (a gymnasium id, its kwargs, modules to import first, an entry point);
    optional with a ``data.source`` (a model learned from a log only)."""
    doc = top.data
    has_source = isinstance(doc.get("data"), dict) and doc["data"].get("source") is not None
    e = top.section("env", ENV_KEYS, required=not has_source, schema=EnvConfig)
    env_id = e.str("id") if (e.has("id") or not has_source) else None
    kwargs = e.get("kwargs") or e.default("kwargs")  # null (or empty): none
    if not isinstance(kwargs, dict):
        raise e.error("kwargs", f"expected a mapping, got {_show(kwargs)}")
    imports = e.get("import")
    imports = [imports] if isinstance(imports, str) else imports
    if not isinstance(imports, list) or not all(isinstance(m, str) and m for m in imports):
        raise e.error("import", f"expected a module name or .py path, or a list of them, got {_show(imports)}")
    entry_point = e.get("entry_point")
    if (
        entry_point is not None
        and not callable(entry_point)
        and (not isinstance(entry_point, str) or ":" not in entry_point)
    ):
        raise e.error("entry_point", f"expected 'module:Class' (or 'file.py:Class'), got {_show(entry_point)}")
    labels = {}
    for key in ("state_labels", "control_labels"):
        v = e.get(key)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise e.error(key, f"expected a list of strings, got {_show(v)}")
        labels[key] = tuple(v)
    return EnvConfig(
        id=env_id,
        dt=e.float("dt", positive=True) if e.has("dt") else None,
        kwargs=dict(kwargs),
        imports=tuple(imports),
        entry_point=entry_point,
        **labels,
    )


def parse_data(top: _Reader, env: EnvConfig, nx: int, nu: int, base_dir: str | Path) -> DataConfig:
    """``data``: the random-control collection (with probes and aggregation rounds), or a log
    (``source``, relative to ``base_dir``) and its columns."""
    d = top.section("data", DATA_KEYS, required=False, schema=DataConfig)
    source = d.str("source")
    columns = {}
    for key, n in (("state_columns", nx), ("control_columns", nu)):
        v = d.get(key)
        if v is not None:
            if source is None or not source.endswith(".csv"):
                raise d.error(key, "names columns of a CSV data.source")
            if not isinstance(v, list) or not all(isinstance(c, str) and c for c in v) or len(v) != n:
                raise d.error(key, f"expected a list of {n} column names, got {_show(v)}")
            v = tuple(v)
        columns[key] = v
    if source is not None:
        for key in ("trajectories", "max_steps", "start_low", "start_high", "hold_steps", "control_scales", "probes"):
            if d.has(key):
                raise d.error(key, "data.source is set: the data come from that file, not from collection")
        if not (Path(base_dir) / source).is_file():
            raise d.error("source", f"no such file {source!r} (relative to {base_dir})")
    data = DataConfig(
        trajectories=d.int("trajectories", minimum=1),
        max_steps=d.int("max_steps", minimum=1),
        seed=d.int("seed", minimum=0),
        hold_steps=d.int("hold_steps", minimum=1),
        start_low=d.vector("start_low", nx),
        start_high=d.vector("start_high", nx),
        source=source,
        control_scales=_control_scales(d),
        probes=_probes(d, env, nx),
        aggregation=_aggregation(d, env),
        **columns,
    )
    if (data.start_low is None) != (data.start_high is None):
        raise d.error("start_high", "start_low and start_high must be given together")
    if data.start_low is not None:
        _check_bounds(d, "start_low", "start_high", data.start_low, data.start_high)
    return data


def _control_scales(d: _Reader) -> tuple | None:
    """``data.control_scales``: amplitudes in (0, 1] of the random controls (absent or null: None)."""
    v = d.vector("control_scales")
    if v is not None and not all(0.0 < a <= 1.0 for a in v):
        raise d.error("control_scales", f"expected numbers in (0, 1] (fractions of the control box), got {list(v)}")
    return v


def _aggregation(d: _Reader, env: EnvConfig) -> AggregationConfig | None:
    """``data.aggregation`` (absent or null: no aggregation); it runs the plant, so it needs env.id."""
    if not d.has("aggregation"):
        return None
    a = d.section("aggregation", AGGREGATION_KEYS, schema=AggregationConfig)
    if env.id is None:
        raise d.error("aggregation", "runs the closed loop on the plant, and the problem names none (env.id)")
    agg = AggregationConfig(
        rounds=a.int("rounds", minimum=1),
        episodes=a.int("episodes", minimum=1),
        steps=a.int("steps", minimum=1),
        noise=a.float("noise", minimum=0.0),
        quiet_steps=a.int("quiet_steps", minimum=0),
        epochs=a.int("epochs", minimum=1),
        seed=a.int("seed", minimum=0),
        lr=a.float("lr", positive=True),
        rollout_steps=a.int("rollout_steps", minimum=1),
        select=a.str("select", choices=SELECT),
        repeat=a.int("repeat", minimum=1),
        selection_episodes=a.int("selection_episodes", minimum=1),
        closed_loop_starts=a.float("closed_loop_starts", minimum=0.0, maximum=1.0),
        start_weights=a.str("start_weights", choices=START_WEIGHTS),
        processes=a.int("processes", minimum=1),
    )
    if agg.selection_episodes is not None and agg.select != "monotone":
        raise a.error("selection_episodes", f"only select: monotone scores a selection set (select is {agg.select!r})")
    return agg


def _probes(d: _Reader, env: EnvConfig, nx: int) -> ProbeConfig | None:
    """``data.probes`` (absent or null: none); it sets the plant's state, so it needs env.id."""
    if d.get("probes") is None:
        return None
    p = d.section("probes", PROBE_KEYS, schema=ProbeConfig)
    if env.id is None:
        raise d.error("probes", "sets the plant's state, and the problem names no plant (env.id)")
    for key in ("state_low", "state_high"):
        if not p.has(key):
            raise p.error(key, f"expected a list of {nx} numbers (the box the probes' states are drawn from)")
    probes = ProbeConfig(
        samples=p.int("samples", minimum=1),
        state_low=p.vector("state_low", nx),
        state_high=p.vector("state_high", nx),
        seed=p.int("seed", minimum=0),
        control_scale=p.float("control_scale", minimum=0.0, maximum=1.0),
    )
    _check_bounds(p, "state_low", "state_high", probes.state_low, probes.state_high)
    return probes


def check_aggregation(
    top: _Reader, agg: AggregationConfig | None, evaluation: EvaluationConfig, train: TrainConfig
) -> None:
    """The rounds' seeds (seed + 1 .. seed + rounds, and seed + rounds + 1 for the last model's
    measurement with ``select: best``, seed for the selection set with ``select: monotone``) must
    not include evaluation.seed: the evaluation episodes
    stay disjoint from every episode used for data or for choosing the model. The quiet steps
    are a part of an episode. Closed-loop starts set the plant's state, as the start box does;
    weights of the members' disagreement need members."""
    if agg is None:
        return
    if agg.closed_loop_starts > 0 and evaluation.start_low is None:
        raise top.error(
            "data.aggregation.closed_loop_starts",
            "sets each episode's start state, and the problem gives none (set evaluation.start_low and "
            "start_high: a plant that takes a start state)",
        )
    if agg.start_weights == "disagreement" and train.members < 2:
        raise top.error(
            "data.aggregation.start_weights",
            f"disagreement is the spread of the members' predictions: expected train.members >= 2, got {train.members}",
        )
    steps = agg.steps or evaluation.steps
    if agg.quiet_steps > steps:
        raise top.error(
            "data.aggregation.quiet_steps",
            f"expected at most the round episodes' {steps} steps "
            f"(data.aggregation.steps or evaluation.steps), got {agg.quiet_steps}",
        )
    first = agg.seed + (agg.select != "monotone")  # monotone: the selection set's seed is seed itself
    last = agg.seed + agg.rounds + (agg.select == "best")
    if first <= evaluation.seed <= last:
        which = {"best": "seed + 1 .. seed + rounds + 1", "monotone": "seed .. seed + rounds"}
        raise top.error(
            "data.aggregation.seed",
            f"expected the rounds' seeds {first}..{last} ({which.get(agg.select, 'seed + 1 .. seed + rounds')}) "
            f"disjoint from evaluation.seed, got {agg.seed} (evaluation.seed {evaluation.seed})",
        )


def parse_model(top: _Reader, task: TaskConfig, ocp: OCPConfig) -> ModelConfig:
    """``model``: the structured net; its offset defaults to the task's goal, its angle wrapping
    to the cost's (``ocp.wrap_angles``)."""
    nx = len(task.goal_state)
    m = top.section("model", MODEL_KEYS, required=False, schema=ModelConfig)
    control_affine = m.bool("control_affine")
    hidden = m.get("hidden")
    if (
        not isinstance(hidden, list)
        or not hidden
        or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden)
    ):
        raise m.error("hidden", f"expected a non-empty list of positive layer widths, got {_show(hidden)}")
    if "state_offset" in m.data:  # a vector, or null for the paper's x_o = 0
        state_offset = m.vector("state_offset", nx)
    else:  # absent: at the task's goal state, where A is then exact
        state_offset = task.goal_state if any(v != 0 for v in task.goal_state) else None
    wrap_offset = m.bool("wrap_offset", ocp.wrap_angles)  # absent: as the cost wraps its angles
    if wrap_offset and not task.angle_indices:
        raise m.error("wrap_offset", "task.angle_indices is empty: no angle to wrap")
    model = ModelConfig(
        hidden=tuple(hidden),
        activation=m.str("activation", choices=ACTIVATIONS),
        state_offset=state_offset,
        control_affine=control_affine,
        wrap_indices=tuple(task.angle_indices) if wrap_offset else (),
        ensemble=m.int("ensemble", minimum=1),
        normalize=m.bool("normalize"),
        zero_A_columns=m.indices("zero_A_columns", nx),
    )
    if model.zero_A_columns and not model.normalize:
        raise m.error("zero_A_columns", "needs model.normalize: true (the zero columns are set in its scaling)")
    return model


def parse_train(top: _Reader, nx: int, nu: int) -> TrainConfig:
    """``train``: the fit (its losses, rates, precision, members, device)."""
    tr = top.section("train", TRAIN_KEYS, required=False, schema=TrainConfig)
    train = TrainConfig(
        epochs=tr.int("epochs", minimum=1),
        batch_size=tr.int("batch_size", minimum=1),
        lr=tr.float("lr", positive=True),
        val_fraction=tr.float("val_fraction", positive=True, maximum=0.95),
        seed=tr.int("seed", minimum=0),
        threads=tr.int("threads", minimum=1),
        normalize_loss=tr.bool("normalize_loss"),
        jacobian_weight=tr.float("jacobian_weight", minimum=0.0),
        rollout_steps=tr.int("rollout_steps", minimum=1),
        rollout_weight=tr.float("rollout_weight", minimum=0.0),
        precision=tr.str("precision", choices=PRECISIONS),
        members=tr.int("members", minimum=1),
        processes=tr.int("processes", minimum=1),
        lr_final=tr.float("lr_final", positive=True),
        weight_decay=tr.float("weight_decay", minimum=0.0),
        control_loss_weight=tr.float("control_loss_weight", minimum=0.0),
        control_loss_rows=tr.indices("control_loss_rows", nx),
        device=_device(tr),
    )
    if train.control_loss_weight > 0 and (train.control_loss_rows is None or len(train.control_loss_rows) != nu):
        raise tr.error(
            "control_loss_rows",
            f"expected {nu} state indices (one xdot row per control) with "
            f"control_loss_weight > 0, got "
            f"{_show(tr.get('control_loss_rows')) if tr.has('control_loss_rows') else 'none'}",
        )
    if train.lr_final is not None and train.lr_final > train.lr:
        raise tr.error(
            "lr_final", f"expected a number <= train.lr ({train.lr:g}): the rate decays, got {train.lr_final:g}"
        )
    return train


def _device(tr: _Reader) -> str:
    """``train.device``: auto, cpu, cuda or cuda:N. A GPU asked for by name must be there when the
    problem loads (a one-line error now, not a traceback when the fit starts); ``auto`` takes the
    CPU where there is none, so a problem that says ``auto`` loads everywhere."""
    v = tr.get("device")
    if not isinstance(v, str) or not (v in ("auto", "cpu", "cuda") or re.fullmatch(r"cuda:(0|[1-9][0-9]*)", v)):
        raise tr.error("device", f"expected auto, cpu, cuda or cuda:N, got {_show(v)}")
    if v.startswith("cuda"):
        import torch  # deferred: torch, for a problem that asks for a GPU only

        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise tr.error(
                "device",
                f"{v} asked for, but torch {torch.__version__} finds no CUDA device here "
                f"(torch.cuda.is_available() is False); use auto (a GPU where there is one) or cpu",
            )
        if v != "cuda" and int(v.split(":")[1]) >= n:
            raise tr.error("device", f"expected cuda:0 .. cuda:{n - 1} (the {n} CUDA devices here), got {_show(v)}")
    return v
