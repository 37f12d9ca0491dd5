"""The one evaluation path every policy goes through (heuristic or learned).

``python -m binpack.evaluate policy=<heuristic name | checkpoint.pt> env=<rs|cut1|cut2>
[env.orientations=2 env.support=zhao ...] [data.path=<sequence file>] [eval.num_sequences=2000]
[eval.out=<folder>]`` plays the first ``num_sequences`` sequences of the file (in file order),
batched, with the policy's deterministic action, and writes to ``eval.out``:

* ``summary.json``: ``policy``, ``env``, ``num_sequences``, ``utilization_mean``/``_std``,
  ``items_mean``, ``items_per_s`` (batched throughput), ``decision_ms_p50``/``_p99`` (single
  decisions at batch 1 on one CPU thread), ``wall_s``, and more;
* ``placements.jsonl``: per sequence ``{"index", "items", "placements", "utilization",
  "num_items"}`` (read back by :mod:`binpack.placements`);
* ``table.md``: the summary as a markdown table.

Files are written to temporary names and renamed (:func:`binpack.io.write_atomic`), the summary
last, so an interrupted run leaves no half-written results. The episodes are played by
:mod:`binpack.rollout`; the env keywords come from :mod:`binpack.config`.

Library use (no Hydra):
    >>> summary, records = evaluate("dbl", {"orientations": 2, "support": "zhao"}, "data/test/cut1.npz",
    ...                             num_sequences=4, batch_size=4, latency_decisions=0, progress=False)
    >>> summary["num_sequences"], [r.index for r in records], summary["decision_ms_p99"]
    (4, [0, 1, 2, 3], None)
"""

from __future__ import annotations

import contextlib
import filecmp
import hashlib
import json
import logging
import os
import platform
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

import torch

from binpack.checkpoint import load_checkpoint, policy_from_checkpoint
from binpack.config import TRAINED_KEYS, env_kwargs, plain
from binpack.envs import PackingEnv
from binpack.checks import require_int
from binpack.heuristics import HEURISTICS, is_heuristic_spec, make_heuristic
from binpack.io import check_output_folder, write_atomic
from binpack.rollout import EpisodeRecord, decision_latency, run_episodes, summarize

log = logging.getLogger(__name__)  # under Hydra: the console and the run folder's evaluate.log
REPO_ROOT = Path(__file__).resolve().parents[1]
# Where ``conf/`` (the Hydra configs) and ``data/test/`` live: inside the package in an installed
# wheel (setup.py copies the top-level folders to binpack/conf and binpack/data at build time), at
# the repository root beside binpack/ in the source tree and an editable install (which copy
# nothing). The package is looked at first, so an installed binpack never takes an unrelated
# site-packages/conf, and the tree never has a binpack/conf. The Hydra apps get CONFIG_DIR as an
# absolute path: one string that works in both layouts, in every cwd and in launcher subprocesses
# (a ``pkg://binpack.conf`` search path would need binpack.conf importable in the tree too).
RESOURCE_ROOT = REPO_ROOT / "binpack" if (REPO_ROOT / "binpack" / "conf").is_dir() else REPO_ROOT
CONFIG_DIR = RESOURCE_ROOT / "conf"


def resolve_path(path: str | os.PathLike) -> Path:
    """A path as given, or relative to :data:`RESOURCE_ROOT` (the repository root, or the installed
    package, which ships ``data/test``) when it does not exist here. A relative path that names a
    file both here and there, with other contents, is refused (``ValueError``): a file of one's
    own at ``data/test/rs.npz`` must not stand in for the benchmark's silently."""
    path = Path(path)
    if path.is_absolute():
        return path
    candidate = RESOURCE_ROOT / path
    if not path.exists():
        return candidate if candidate.exists() else path
    if candidate.is_file() and path.is_file() and not filecmp.cmp(path, candidate, shallow=False):
        raise ValueError(f"{path} names two different files, {path.resolve()} here and {candidate} of binpack's "
                         f"own: give the one meant as an absolute path")
    return path


def test_file(env_cfg, instead: str | None = None) -> str:
    """The env preset's ``test_file`` (the sequence file evaluation plays); a ``ValueError``
    naming the key when the preset lacks it or sets it to null (``instead``: the option that
    stands in for it, named in the message).

    >>> test_file({"dataset": "rs", "test_file": "data/test/rs.npz"})
    'data/test/rs.npz'
    """
    value = env_cfg.get("test_file") if hasattr(env_cfg, "get") else None
    if value is None:
        alternative = f" or {instead}=FILE" if instead else ""
        raise ValueError(f"env.test_file is not set (the sequence file evaluation plays): give it in the env "
                         f"preset, as env.test_file=FILE{alternative}")
    return str(value)


def trained_env(env_config: dict, policy_spec: str, explicit: set[str] = frozenset()) -> dict:
    """``env_config`` with the settings a checkpoint policy was trained in (orientations, support
    rule, action space, ...) in place of the preset's, except the keys in ``explicit`` (those the
    user set on the command line; a dotted key, ``support_params.com_min_fraction``, keeps that
    entry of a mapping and adopts the rest). The adopted keys are
    :data:`binpack.config.TRAINED_KEYS`. Other policies get ``env_config`` unchanged.

    Example:
        >>> trained_env({"orientations": 6}, "dbl")
        {'orientations': 6}
    """
    if not str(policy_spec).endswith(".pt"):
        return env_config
    trained = load_checkpoint(resolve_path(policy_spec))["env"]
    adopted = {}
    for key in TRAINED_KEYS:
        if key not in trained or key in explicit:
            continue
        entries = {e.split(".")[1] for e in explicit if e.startswith(key + ".")}
        if entries and isinstance(trained[key], dict):
            given = env_config.get(key) or {}  # an entry deleted on the command line (~key) is left out
            adopted[key] = {k: v for k, v in trained[key].items() if k not in entries}
            adopted[key].update({e: given[e] for e in entries if e in given})
        else:
            adopted[key] = trained[key]
    if "container" in adopted:
        adopted["container"] = tuple(adopted["container"])
    return {**env_config, **adopted}


def physics_options(physics: bool | dict | None) -> dict | None:
    """``eval.physics`` as given (``true``/``false``, or a mapping with ``enabled`` and the
    options of :func:`binpack.physics.check_packings`) -> those options, or None when off.

    Example:
        >>> physics_options(True), physics_options({"enabled": False, "workers": 2})
        ({'enabled': True}, None)
    """
    if physics is None or isinstance(physics, bool):
        return {"enabled": True} if physics else None
    if not hasattr(physics, "get"):
        raise ValueError(f"eval.physics must be true, false or a mapping of options, got {physics!r}")
    return dict(physics) if physics.get("enabled", False) else None


def markdown_table(summary: dict) -> str:
    env = summary.get("env", {})
    setting = f"{env.get('orientations')} orientation(s), {env.get('support')} support, {env.get('action_mode')}"
    setting += f", {env['weights']} weights" if env.get("weights") else ""
    setting += ", load order" if env.get("load_order") else ""
    rows = [
        ("policy", summary["policy"]),
        ("data", summary.get("data", "")),
        ("setting", setting),
        ("sequences", summary["num_sequences"]),
        ("utilisation", f"{100 * summary['utilization_mean']:.1f}% ± {100 * summary['utilization_std']:.1f}"),
        ("#items", f"{summary['items_mean']:.2f}"),
        ("decision ms p50 / p99", f"{_ms(summary.get('decision_ms_p50'))} / {_ms(summary.get('decision_ms_p99'))}"),
        ("items/s (batched)", f"{summary['items_per_s']:.0f}"),
        ("wall s", f"{summary['wall_s']:.1f}"),
    ]
    return "| metric | value |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows) + "\n"


def _ms(value) -> str:
    """A latency in ms for a table (``n/a`` when it was not measured)."""
    return "n/a" if value is None else f"{value:.3f}"


@contextlib.contextmanager
def exit_on_bad_input(program: str):
    """Turn bad-input errors into a one-line message and exit status 2 (no traceback)."""
    try:
        yield
    except (ValueError, FileNotFoundError, KeyError) as error:
        message = error.args[0] if isinstance(error, KeyError) and error.args else error
        message = " ".join(str(message).split()) or type(error).__name__  # one line
        print(f"{program}: error: {message}", file=sys.stderr)
        raise SystemExit(2) from None


def write_evaluation(out: Path, summary: dict, records: list[EpisodeRecord], extra: dict | None = None) -> None:
    """placements.jsonl, table.md, ``extra`` (``{relative path: text}``, e.g. the run's
    ``.hydra`` record) and summary.json (its presence means complete) into ``out``.

    Every file is written into a staging folder inside ``out`` first and only then renamed
    into place, summary.json last: a write that fails (a full disk) leaves ``out`` as it was,
    and an interruption among the renames leaves no summary.json to describe a mix."""
    out = Path(out)
    files = {"placements.jsonl": "".join(json.dumps(r.to_json()) + "\n" for r in records),
             "table.md": markdown_table(summary), **(extra or {}),
             "summary.json": json.dumps(summary, indent=2) + "\n"}
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out, prefix=".staging-"))
    try:
        for name, text in files.items():
            write_atomic(staging / name, text)
        (out / "summary.json").unlink(missing_ok=True)
        for name in files:
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        if created and not any(out.iterdir()):
            out.rmdir()


def load_policy(spec: str, env: PackingEnv, options: dict | None = None):
    """A heuristic by name (or by import path, ``"module:Class"``), or a trained agent from a
    checkpoint path (``*.pt``)."""
    if options is not None and not hasattr(options, "keys"):
        raise ValueError(f"policy_options must be a mapping, got {options!r}")
    options = dict(options or {})
    if spec in HEURISTICS:
        return make_heuristic(spec, env, **options)
    path = resolve_path(spec)
    if path.suffix == ".pt" or path.exists():
        return policy_from_checkpoint(path, env, **options)
    if is_heuristic_spec(spec):
        return make_heuristic(spec, env, **options)
    raise ValueError(f"unknown policy {spec!r}: {UNKNOWN_POLICY}")


UNKNOWN_POLICY = f"not a heuristic ({sorted(HEURISTICS)}, or 'module:Class' of one's own) nor a checkpoint file"


def evaluate(
    policy_spec: str,
    env_config: dict,
    data_path: str | os.PathLike,
    num_sequences: int = 2000,
    batch_size: int = 500,
    latency_decisions: int = 200,
    policy_options: dict | None = None,
    progress: bool = True,
    physics: dict | None = None,
    threads: int | None = None,
) -> tuple[dict, list[EpisodeRecord]]:
    """Evaluate a policy on the first ``num_sequences`` sequences of ``data_path``.

    ``env_config``'s ``item_options`` (options of the item generators, e.g. a training preset's)
    are left out: a sequence file is played as it is written. A checkpoint's SHA-256 is recorded
    (``policy_sha256``), so a kept result can tell whether its file changed since, and the sequence
    file played, as an absolute path with its SHA-256 (``data_file``, ``data_sha256``).
    Every option is checked before anything is played; ``latency_decisions=0`` skips the
    latency pass (the summary's latency entries are then None). ``threads``: torch threads of
    the batched pass (None: torch's setting, all cores by default; the latency pass runs on one)."""
    num_sequences = require_int("num_sequences", num_sequences, minimum=1)
    batch_size = require_int("batch_size", batch_size, minimum=1)
    latency_decisions = require_int("latency_decisions", latency_decisions, minimum=0)
    if not isinstance(progress, bool):
        raise ValueError(f"progress must be true or false, got {progress!r}")
    if threads is not None:
        threads = require_int("threads", threads, minimum=1)
    physics_check = _physics_check(physics)
    previous_threads = torch.get_num_threads()
    try:
        if threads is not None:
            torch.set_num_threads(threads)
        return _evaluate(policy_spec, env_config, data_path, num_sequences, batch_size, latency_decisions,
                         policy_options, progress, physics_check)
    finally:
        torch.set_num_threads(previous_threads)


EVAL_COUNTS = {"num_sequences": 1, "batch_size": 1, "latency_decisions": 0, "threads": 1}  # the least of each


def check_eval_counts(options, prefix: str = "eval.") -> None:
    """A ``ValueError`` naming (as ``prefix`` + key, the apps' config keys) the first of
    :func:`evaluate`'s counts in ``options`` that is no int in its range; absent or null ones
    are left to :func:`evaluate`'s defaults.

    >>> check_eval_counts({"num_sequences": 0})
    Traceback (most recent call last):
    ...
    ValueError: eval.num_sequences must be an int >= 1, got 0
    """
    for key, minimum in EVAL_COUNTS.items():
        value = options.get(key)
        if value is not None:
            require_int(prefix + key, value, minimum=minimum)


def played_env_config(env_config: dict) -> dict:
    """``env_config`` as an evaluation on a sequence file uses it: without ``item_options``.

    >>> played_env_config({"orientations": 2, "item_options": {"sides": [1, 2, 3]}})
    {'orientations': 2}
    """
    return {key: value for key, value in env_config.items() if key != "item_options"}


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def policy_sha256(policy_spec: str) -> str | None:
    """The SHA-256 of a checkpoint policy's file; None for a heuristic."""
    return file_sha256(resolve_path(policy_spec)) if str(policy_spec).endswith(".pt") else None


def _evaluate(policy_spec, env_config, data_path, num_sequences, batch_size, latency_decisions, policy_options,
              progress, physics_check) -> tuple[dict, list[EpisodeRecord]]:
    data = resolve_path(data_path)
    env_config = played_env_config(env_config)
    digest = policy_sha256(policy_spec)  # of the file about to be loaded
    start = time.perf_counter()
    env = PackingEnv(batch_size=min(batch_size, num_sequences), items=str(data), **env_config)
    available = env.source.num_sequences
    if available is not None and available < num_sequences:
        raise ValueError(f"{data} holds {available} sequences, fewer than the {num_sequences} asked for "
                         f"(eval.num_sequences)")
    policy = load_policy(policy_spec, env, policy_options)
    records, episodes_wall = run_episodes(policy, env, num_sequences, progress=progress)

    def single_env():
        return PackingEnv(batch_size=1, items=str(data), **env_config)

    latency_policy = load_policy(policy_spec, single_env(), policy_options) if latency_decisions else None
    summary = {
        "policy": policy_spec,
        **({"policy_sha256": digest} if digest is not None else {}),
        "policy_options": dict(policy_options or {}),
        "data": str(data_path),
        **({"data_file": str(data.resolve()), "data_sha256": file_sha256(data)} if data.is_file() else {}),
        "env": {"container": list(env.container), **{k: v for k, v in env_config.items() if k != "container"}},
        **summarize(records, episodes_wall),
        **decision_latency(latency_policy, single_env, latency_decisions),
    }
    if physics_check is not None:
        physics, options = physics_check
        masses = physics.packing_masses([{"placements": r.placements, "weights": r.weights} for r in records],
                                        options.get("config"))
        _, aggregate = physics.check_packings(env.container, [r.placements for r in records], masses=masses, **options)
        summary["physics"] = aggregate
    summary["wall_s"] = time.perf_counter() - start
    summary["machine"] = {"platform": platform.platform(), "torch_threads": torch.get_num_threads()}
    return summary, records


def _physics_check(physics: dict | None):
    """``(binpack.physics, options)`` when the physics check is on, after checking that MuJoCo
    imports and that the options are known (so a bad setting fails before anything is played;
    the boxes' masses come from the items' weights, where they have them, not from an option)."""
    if physics is None:
        return None
    if not hasattr(physics, "get"):
        raise ValueError(f"physics must be a mapping of options, got {physics!r}")
    if not physics.get("enabled", False):
        return None
    import inspect

    from binpack import physics as module  # (imports MuJoCo only when used)

    options = {k: v for k, v in physics.items() if k != "enabled"}
    parameters = inspect.signature(module.check_packings).parameters
    accepted = [name for name, p in parameters.items() if p.kind == p.KEYWORD_ONLY and name != "masses"]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ValueError(f"unknown eval.physics options {unknown}; expected some of {['enabled', *accepted]}")
    if "mode" in options and options["mode"] not in module.MODES:
        raise ValueError(f"eval.physics.mode must be one of {list(module.MODES)}, got {options['mode']!r}")
    if "workers" in options:
        require_int("eval.physics.workers", options["workers"], minimum=0)
    if "config" in options:
        options["config"] = physics_config(module, options["config"])
    try:
        module._import_mujoco()
    except ImportError as error:
        raise ValueError(f"eval.physics is on, but {error}") from None
    return module, options


def physics_config(module, fields):
    """``eval.physics.config`` (a mapping of :class:`binpack.physics.PhysicsConfig` fields) as that
    config; a ``ValueError`` naming an unknown field or a value the config refuses."""
    import dataclasses

    if isinstance(fields, module.PhysicsConfig):
        return fields
    if not hasattr(fields, "items"):
        raise ValueError(f"eval.physics.config must be a mapping of PhysicsConfig fields, got {fields!r}")
    known = [field.name for field in dataclasses.fields(module.PhysicsConfig)]
    unknown = sorted(set(fields) - set(known))
    if unknown:
        raise ValueError(f"unknown eval.physics.config fields {unknown}; PhysicsConfig has {known}")
    try:
        return module.PhysicsConfig(**{key: tuple(v) if isinstance(v, list) else v for key, v in fields.items()})
    except (TypeError, ValueError) as error:
        raise ValueError(f"eval.physics.config: {error}") from None


def policy_name(spec: str) -> str:
    """A folder-safe name for a policy spec: a checkpoint path becomes its file stem, the colon of
    an import path a dash (``myrules:LowestFirst`` -> ``myrules-LowestFirst``)."""
    return Path(spec).stem if spec.endswith(".pt") or "/" in spec else spec.replace(":", "-")


def register_resolvers() -> None:
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("policy_name", policy_name, replace=True)


def _hydra_main() -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import DictConfig

    register_resolvers()
    with exit_on_bad_input("binpack.evaluate"):
        _check_overrides(sys.argv[1:], "evaluate")
    run: dict = {}  # what the task records for the end of the run (below)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)

    @hydra.main(config_path=str(CONFIG_DIR), config_name="evaluate", version_base="1.3")
    def main(cfg: DictConfig) -> None:
        work_in_launch_dir()
        explicit = {o.lstrip("+~").split("=")[0].removeprefix("env.") for o in HydraConfig.get().overrides.task
                    if o.lstrip("+~").startswith("env.")}
        run["hydra"] = HydraConfig.get()
        with exit_on_bad_input("binpack.evaluate"):
            data_path = cfg.data.path if cfg.data.path is not None else test_file(cfg.env, instead="data.path")
            check_job_overrides(cfg, "evaluate", groups=False)  # a multirun's jobs too
            generator_options = sorted(k for k in explicit if k.split(".")[0] == "item_options")
            if generator_options:
                raise ValueError(f"env.{generator_options[0]} shapes generated items; it does not apply to the "
                                 f"sequence file {data_path} (evaluation plays a file as it is written)")
            if not isinstance(cfg.eval.out, str) or (Path(cfg.eval.out).exists() and not Path(cfg.eval.out).is_dir()):
                raise ValueError(f"eval.out must name a folder, got {cfg.eval.out!r}")
            check_output_folder(cfg.eval.out, "eval.out")  # before the evaluation, not after it
            check_eval_counts(cfg.eval)
            env_config = env_kwargs(cfg.env)
            adopted = trained_env(env_config, str(cfg.policy), explicit)
            changed = {k: adopted[k] for k in TRAINED_KEYS if k in adopted and adopted[k] != env_config.get(k)}
            if changed:
                log.info("env settings of the checkpoint (override with env.KEY=...): %s", changed)
            summary, records = evaluate(
                str(cfg.policy),
                adopted,
                data_path,
                num_sequences=cfg.eval.num_sequences,
                batch_size=cfg.eval.batch_size,
                latency_decisions=cfg.eval.latency_decisions,
                policy_options=plain(cfg.policy_options),
                progress=cfg.eval.progress,
                physics=physics_options(plain(cfg.eval.physics)),
                threads=cfg.eval.threads,
            )
        out = Path(cfg.eval.out)
        if (out / "summary.json").is_file():  # a sweep's jobs share one eval.out unless it names what they vary
            log.warning("%s held an earlier evaluation: replaced (give each evaluation its own eval.out to keep both)",
                        out)
        with exit_on_bad_input("binpack.evaluate"):
            try:
                write_evaluation(out, summary, records, extra=_run_record(cfg, run["hydra"]))
            except OSError as error:
                raise ValueError(f"cannot write the results to {out}: {error}") from None
        run["out"] = out
        print(markdown_table(summary))
        log.info("wrote %s, %s, %s", out / "summary.json", out / "placements.jsonl", out / "table.md")

    try:
        main()
    finally:
        _finish_run(run)


def work_in_launch_dir() -> None:
    """Inside a Hydra app of binpack: go back to the folder the command ran in when Hydra started
    the job in its run folder (``hydra.job.chdir=true``). The apps read and write the relative
    paths they are given (checkpoints, sequence files, ``eval.out``) from where the command ran,
    as with the default ``chdir=false``, and their run folders by absolute path; without this an
    evaluation would write its results into its scratch run folder, which it removes."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.utils import get_original_cwd

    if HydraConfig.get().job.chdir:
        os.chdir(get_original_cwd())


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)  # unwinds through the finally blocks: no scratch folder or staging left


# Hydra's run dir of ``binpack.evaluate`` (conf/evaluate.yaml) is a scratch folder here; eval.out
# receives the run's .hydra record and log only when the run completes.
SCRATCH_ROOT = Path(tempfile.gettempdir()) / "binpack-evaluate"


def _check_overrides(args: list[str], config_name: str):
    """Compose the config with the command line's overrides, so that an unknown key, a bad
    override or a missing config group fails as one ``ValueError`` before Hydra starts (Hydra
    itself reports those over several lines, with status 1); returns the composed config.
    Command lines with Hydra flags (``--multirun``, ``--cfg``, ...) are left to Hydra (None)."""
    if any(arg.startswith("-") for arg in args):
        return None
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            cfg = compose(config_name, overrides=list(args))
            OmegaConf.to_container(cfg, resolve=True)
            forced = [arg for arg in args if arg.startswith("++")]
            # ++key=value adds the key where the config has none: checked then like +key=value
            unforced = compose(config_name, overrides=[arg for arg in args if arg not in forced]) if forced else None
            adding = [arg for arg in forced if OmegaConf.select(unforced, _override_key(arg)) is None]
            adds = any(arg.startswith("+") for arg in args)
            base = compose_without_additions(config_name, list(args), adding=adding) if adds else cfg
        check_added_keys(cfg, list(args), base, open_mappings=OPEN_MAPPINGS.get(config_name, ()), adding=adding,
                         groups=config_name == "train")
        return cfg
    except (HydraException, OmegaConfBaseException) as error:
        lines = []
        for part in (error, error.__cause__):
            if part is None:
                continue
            text = str(part).split("Config search path:")[0]
            lines += [line.strip() for line in text.splitlines()[: None if part is error else 1] if line.strip()]
        raise ValueError(" ".join(dict.fromkeys(lines)) or type(error).__name__) from None


# mappings of a config that take new entries although they have some: compare's env settings
OPEN_MAPPINGS = {"compare": ("settings",)}


def _override_key(override: str) -> str:
    """The config key of a command-line override: ``++env.x=1`` -> ``env.x``."""
    return override.lstrip("+~").split("=", 1)[0].split("@", 1)[0]


def _is_group(key: str, config_dir: Path) -> bool:
    return key.split(".")[0].split("/")[0] == "hydra" or (Path(config_dir) / key.replace(".", "/")).is_dir()


def added_keys(overrides: list[str], config_dir: Path = CONFIG_DIR, adding=()) -> dict[str, str]:
    """``{key: override}`` of the overrides that add a config key: ``+key=value`` (not a config
    group, ``+experiment=scale``, nor ``hydra.*``) and the ``++key=value`` among ``adding``."""
    added = {}
    for override in overrides:
        if not override.startswith("+") or "=" not in override or (override.startswith("++") and override not in adding):
            continue
        key = _override_key(override)
        if not _is_group(key, config_dir):
            added[key] = override
    return added


def compose_without_additions(config_name: str, overrides: list[str], config_dir: Path = CONFIG_DIR, adding=()):
    """The config ``config_name`` composed from ``overrides`` less those that add a key
    (:func:`added_keys`): what :func:`check_added_keys` compares the additions with. Inside a
    Hydra app it composes with the app's own search path (``--config-dir`` included)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    additions = set(added_keys(overrides, config_dir, adding).values())
    kept = [override for override in overrides if override not in additions]
    if GlobalHydra.instance().is_initialized():
        return compose(config_name, overrides=kept)
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        return compose(config_name, overrides=kept)


def check_job_overrides(cfg, config_name: str, open_mappings=(), groups: bool = True) -> None:
    """:func:`check_added_keys` for the running Hydra job's own overrides (a multirun's jobs each
    check theirs); composes the config without the additions only where some override adds."""
    from hydra.core.hydra_config import HydraConfig

    overrides = list(HydraConfig.get().overrides.task)
    if any(override.startswith("+") for override in overrides):
        check_added_keys(cfg, overrides, compose_without_additions(config_name, overrides),
                         open_mappings=open_mappings, groups=groups)


def check_added_keys(cfg, overrides: list[str], base, config_dir: Path = CONFIG_DIR, open_mappings=(), adding=(),
                     groups: bool = True) -> None:
    """Refuse a key added with ``+key=value`` unless it goes into a free-form options mapping:
    one that ``base`` (the config without the additions, :func:`compose_without_additions`) has
    and leaves empty, such as ``policy_options`` or ``env.item_options``, whose consumers check
    each option by name, or one of ``open_mappings``. Elsewhere an added key is read by no one,
    so ``+env.orientation=1`` (a typo of ``env.orientations``) or ``+env.support_param.x=1`` (of
    ``support_params``) would quietly change nothing. ``adding``: the ``++key=value`` overrides
    whose key the config lacks (they add it, and are checked alike; other ``++`` overrides set an
    existing key). ``hydra.*`` keys are left alone, and so are added config groups
    (``+experiment=scale``) where ``groups``; elsewhere those are refused too.

    >>> from omegaconf import OmegaConf
    >>> base = OmegaConf.create({"env": {"orientations": 6}, "policy_options": {}})
    >>> cfg = OmegaConf.create({"env": {"orientations": 6, "orientation": 1}, "policy_options": {"search": 1}})
    >>> check_added_keys(cfg, ["+policy_options.search=1"], base)
    >>> check_added_keys(cfg, ["+env.orientation=1"], base)
    Traceback (most recent call last):
    ...
    ValueError: +env.orientation=1: the config has no key 'env.orientation' (env takes no new keys; a typo?)
    """
    from omegaconf import OmegaConf

    if not groups:
        for override in overrides:
            key = _override_key(override)
            adds_group = override.startswith("+") and "=" in override and _is_group(key, config_dir)
            if adds_group and key.split("/")[0] != "hydra":
                raise ValueError(f"{override} adds the config group {key}, whose settings this command does not "
                                 f"read (it takes no added group)")

    def free_form(prefix: str) -> bool:
        node = OmegaConf.select(base, prefix)
        return prefix in open_mappings or (OmegaConf.is_dict(node) and len(node) == 0)

    for key, override in added_keys(overrides, config_dir, adding).items():
        parts = key.split(".")
        ancestors = [".".join(parts[:depth]) for depth in range(1, len(parts))]
        if not any(free_form(name) for name in ancestors):
            parent = next((a for a in reversed(ancestors) if OmegaConf.select(base, a) is not None), "the top level")
            raise ValueError(f"{override}: the config has no key {key!r} ({parent} takes no new keys; a typo?)")


def _run_record(cfg, hydra_cfg) -> dict:
    """The run's ``.hydra`` record (what Hydra writes with ``output_subdir``) and log so far, as
    ``{relative path: text}`` for :func:`write_evaluation`."""
    from omegaconf import OmegaConf

    record = {
        ".hydra/config.yaml": OmegaConf.to_yaml(cfg),
        ".hydra/hydra.yaml": OmegaConf.to_yaml(OmegaConf.create({"hydra": OmegaConf.to_container(hydra_cfg)})),
        ".hydra/overrides.yaml": OmegaConf.to_yaml(hydra_cfg.overrides.task),
    }
    log_text = _run_log(hydra_cfg)
    if log_text is not None:
        record[f"{hydra_cfg.job.name}.log"] = log_text
    return record


def _run_log(hydra_cfg) -> str | None:
    """The text of the run's log file in Hydra's run dir (None without one)."""
    for handler in logging.getLogger().handlers:
        handler.flush()
    path = Path(hydra_cfg.runtime.output_dir) / f"{hydra_cfg.job.name}.log"
    return path.read_text() if path.is_file() else None


def _finish_run(run: dict) -> None:
    """After the Hydra app: refresh the completed run's log in eval.out (it has the last lines
    now) and remove the scratch run dir (only one under :data:`SCRATCH_ROOT`)."""
    hydra_cfg = run.get("hydra")
    if hydra_cfg is None:
        return
    output_dir = Path(hydra_cfg.runtime.output_dir).resolve()
    log_name = f"{hydra_cfg.job.name}.log"
    if "out" in run and (Path(run["out"]).resolve() / log_name) != output_dir / log_name:
        with contextlib.suppress(OSError):
            text = _run_log(hydra_cfg)
            if text is not None:
                write_atomic(Path(run["out"]) / log_name, text)
    if SCRATCH_ROOT.resolve() in output_dir.parents:
        shutil.rmtree(output_dir, ignore_errors=True)


if __name__ == "__main__":
    _hydra_main()
