"""Run a list of policies over RS, CUT-1 and CUT-2 and write a Table III-style comparison.

``python -m binpack.compare setting=paper policies=[dbl,best_fit] datasets=[rs,cut1,cut2]``
evaluates each (dataset, policy) on the dataset's test file through
:func:`binpack.evaluate.evaluate` (one folder each under ``runs_dir``; a folder whose
``summary.json`` is the same evaluation, :func:`same_run`, is reused, so an interrupted
comparison resumes), then writes to ``out`` (default: ``runs_dir``; the report's tables are
``out=experiments/results/<setting>``, so a trial comparison never replaces them):
``table.md`` (mean #items / utilisation / decision ms p99, the published figures beside) and
``summaries.json``.

Library use:
    >>> rows = {"dbl": {"rs": {"items_mean": 14.2, "utilization_mean": 0.61, "decision_ms_p99": 0.9}}}
    >>> print(comparison_table(rows, ["rs"], "paper").splitlines()[2])
    | dbl | 14.2 / 61.0% / 0.90 ms |
"""

from __future__ import annotations

import inspect
import json
import logging
from pathlib import Path

from binpack.config import ENV_KEYS, env_kwargs
from binpack.evaluate import (
    CONFIG_DIR,
    OPEN_MAPPINGS,
    UNKNOWN_POLICY,
    _check_overrides,
    check_eval_counts,
    check_job_overrides,
    evaluate,
    exit_on_bad_input,
    played_env_config,
    policy_sha256,
    resolve_path,
    test_file,
    trained_env,
    work_in_launch_dir,
    write_evaluation,
)
from binpack.heuristics import heuristic_class, is_heuristic_spec
from binpack.io import check_output_folder, write_atomic
from binpack.published import TABLE_III, ZHAO_2021

NAMES = {"rs": "RS", "cut1": "CUT-1", "cut2": "CUT-2"}  # the benchmark's names; other presets keep theirs
log = logging.getLogger(__name__)  # under Hydra: the console and runs_dir/compare.log


def env_preset(dataset: str, _chain: tuple[str, ...] = ()) -> dict:
    """The ``conf/env/<dataset>.yaml`` preset as a plain dict (from the installed package's copy
    too), its ``defaults`` list (other presets of ``conf/env``, and ``_self_``) merged as Hydra
    merges it."""
    from omegaconf import OmegaConf

    path = CONFIG_DIR / "env" / f"{dataset}.yaml"
    if not path.exists():
        presets = sorted(p.stem for p in (CONFIG_DIR / "env").glob("*.yaml"))
        raise ValueError(f"unknown dataset {dataset!r}; expected one of {presets} "
                         f"(the presets of {CONFIG_DIR / 'env'})")
    own = OmegaConf.load(path)
    defaults = list(own.pop("defaults", []))
    if "_self_" not in defaults:
        defaults.append("_self_")  # Hydra's default: the preset's own keys win
    parts = []
    for entry in defaults:
        if not isinstance(entry, str) or entry in (dataset, *_chain):
            raise ValueError(f"{path}: defaults entry {entry!r} is not another preset of conf/env (or is a cycle)")
        parts.append(own if entry == "_self_" else OmegaConf.create(env_preset(entry, (*_chain, dataset))))
    return OmegaConf.to_container(OmegaConf.merge(*parts), resolve=True)


def run_comparison(policies, datasets, setting: dict, eval_options: dict, runs_dir: Path) -> dict:
    """{policy: {dataset: summary}}, evaluating what ``runs_dir`` does not hold yet. A checkpoint
    is evaluated in the env it was trained in (its action space, rules and container,
    :func:`binpack.evaluate.trained_env`) but under the comparison's ``setting``."""
    check_comparison(policies, datasets, eval_options)
    rows: dict = {}
    for dataset in datasets:
        preset = env_preset(dataset)
        preset.update(setting)
        for policy in policies:
            env_config = trained_env(env_kwargs(preset), policy, explicit=set(setting))
            folder = runs_dir / dataset / policy.replace("/", "__").replace(":", "-")
            summary_path = folder / "summary.json"
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
            kept = same_run(summary, policy, test_file(preset), env_config, eval_options)
            if not kept:
                summary, records = evaluate(policy, env_config, test_file(preset), **eval_options)
                write_evaluation(folder, summary, records)
            rows.setdefault(policy, {})[dataset] = summary
            log.info("%-6s %-24s %5.1f%% %5.1f items  p99 %.2f ms%s", NAMES.get(dataset, dataset), policy,
                     100 * summary["utilization_mean"], summary["items_mean"], summary["decision_ms_p99"],
                     f"  (kept: {summary_path})" if kept else "")
    return rows


def same_run(summary: dict | None, policy: str, data: str, env_config: dict, eval_options: dict) -> bool:
    """Whether a kept ``summary`` is the evaluation asked for: the same policy (for a checkpoint,
    the same file contents), test file, number of sequences and env settings (a kept run of other
    options is evaluated again). A heuristic is known by its name only: after changing one's code,
    delete its folder (the log marks each kept result).

    >>> kept = {"policy": "dbl", "data": "t.npz", "num_sequences": 8, "env": {"orientations": 6, "lookahead": 1}}
    >>> same_run(kept, "dbl", "t.npz", {"orientations": 6}, {"num_sequences": 8})
    True
    >>> same_run(kept, "dbl", "t.npz", {"orientations": 6}, {"num_sequences": 2000})
    False
    """
    if summary is None:
        return False
    wanted_env = json.loads(json.dumps(played_env_config(env_config)))  # tuples as JSON has them: lists
    return (summary.get("policy") == policy and summary.get("policy_sha256") == policy_sha256(policy)
            and summary.get("data") == str(data)
            and summary.get("num_sequences") == eval_options.get(
                "num_sequences", inspect.signature(evaluate).parameters["num_sequences"].default)
            and all(summary.get("env", {}).get(key) == value for key, value in wanted_env.items()))


def check_comparison(policies, datasets, eval_options: dict) -> None:
    """Raise ``ValueError`` naming the problem before anything is evaluated: an unknown
    dataset, policy or ``eval`` option, or no latency pass (the table reports p99)."""
    for name, values in (("policies", policies), ("datasets", datasets)):
        if isinstance(values, str) or not all(isinstance(v, str) for v in values) or not len(values):
            example = "dbl" if name == "policies" else "rs"
            raise ValueError(f"{name} must be a non-empty list of names, e.g. {name}=[{example}]")
    for dataset in datasets:
        test_file(env_preset(dataset))
    for policy in policies:
        if policy.endswith(".pt") and resolve_path(policy).is_file():
            continue
        if not is_heuristic_spec(policy):
            raise ValueError(f"unknown policy {policy!r}: {UNKNOWN_POLICY}")
        heuristic_class(policy)  # importable, and a Heuristic
    parameters = inspect.signature(evaluate).parameters
    accepted = [k for k in parameters if k not in ("policy_spec", "env_config", "data_path")]
    unknown = sorted(set(eval_options) - set(accepted))
    if unknown:
        raise ValueError(f"unknown eval options {unknown}; expected some of {accepted}")
    check_eval_counts(eval_options)
    latency = eval_options.get("latency_decisions", parameters["latency_decisions"].default)
    if isinstance(latency, bool) or not isinstance(latency, int) or latency < 1:
        raise ValueError(f"eval.latency_decisions must be an int >= 1 (the table reports p99), got {latency!r}")


def comparison_table(rows: dict, datasets, setting_name: str) -> str:
    """Markdown: one row per policy, cells '#items / utilisation / decision ms p99'."""
    header = "| method | " + " | ".join(NAMES.get(d, d) for d in datasets) + " |\n"
    header += "|---|" + "---|" * len(datasets) + "\n"
    lines = []
    for policy, by_dataset in rows.items():
        cells = []
        for dataset in datasets:
            s = by_dataset.get(dataset)
            cells.append(
                "" if s is None
                else f"{s['items_mean']:.1f} / {100 * s['utilization_mean']:.1f}% / {_p99(s)}"
            )
        lines.append(f"| {policy} | " + " | ".join(cells) + " |")
    published = []
    if setting_name == "paper":
        for method, values in TABLE_III.items():
            published.append(f"| {method} *(published)* | "
                             + " | ".join(f"{values[d][0]} / {values[d][1]}%" for d in datasets) + " |")
    elif setting_name in ("zhao", "zhao2"):
        orientations = 1 if setting_name == "zhao" else 2
        values = ZHAO_2021[orientations]
        published.append(f"| Zhao et al. 2021, {orientations} orientation(s) *(published)* | "
                         + " | ".join(_published_cell(values[d]) for d in datasets) + " |")
        for method in ("Boundary rule (online)", "BPH (online)"):
            values = TABLE_III[method]
            published.append(f"| {method} *(published, Table III)* | "
                             + " | ".join(f"{values[d][0]} / {values[d][1]}%" for d in datasets) + " |")
    return header + "\n".join(lines + published) + "\n"


def _p99(summary: dict) -> str:
    value = summary.get("decision_ms_p99")
    return "n/a" if value is None else f"{value:.2f} ms"


def _published_cell(value) -> str:
    items, utilization = value
    return f"{utilization}%" if items is None else f"{items} / {utilization}%"


def main() -> None:
    import sys

    import hydra
    from omegaconf import DictConfig, OmegaConf

    with exit_on_bad_input("binpack.compare"):
        composed = _check_overrides(sys.argv[1:], "compare")
        if composed is not None:  # before Hydra makes runs_dir, its run folder
            check_output_folder(composed.runs_dir, "runs_dir")
            check_output_folder(composed.out, "out")

    @hydra.main(config_path=str(CONFIG_DIR), config_name="compare", version_base="1.3")
    def app(cfg: DictConfig) -> None:
        work_in_launch_dir()
        with exit_on_bad_input("binpack.compare"):
            check_job_overrides(cfg, "compare", open_mappings=OPEN_MAPPINGS["compare"], groups=False)
            if cfg.setting not in cfg.settings:
                raise ValueError(f"unknown setting {cfg.setting!r}; expected one of {sorted(cfg.settings)}")
            setting = OmegaConf.to_container(cfg.settings[cfg.setting], resolve=True)
            unknown = sorted(set(setting) - set(ENV_KEYS))
            if unknown:
                raise ValueError(f"settings.{cfg.setting} has keys {unknown} that no env reads; env keys: {list(ENV_KEYS)}")
            for name in ("policies", "datasets"):
                if isinstance(cfg[name], str):
                    raise ValueError(f"{name} must be a list, e.g. {name}=[{cfg[name]}]")
            check_output_folder(cfg.out, "out")  # before the evaluations, not after them
            rows = run_comparison(
                list(cfg.policies), list(cfg.datasets), setting,
                OmegaConf.to_container(cfg.eval, resolve=True), Path(cfg.runs_dir),
            )
        out = Path(cfg.out)
        table = comparison_table(rows, list(cfg.datasets), cfg.setting)
        note = (f"Setting `{cfg.setting}`: {setting}. Cells: mean #items / mean utilisation / decision ms p99 "
                f"(batch 1, one CPU thread), {cfg.eval.num_sequences} test sequences each.\n\n")
        write_atomic(out / "summaries.json", json.dumps(rows, indent=2) + "\n")
        write_atomic(out / "table.md", note + table)
        print(note + table)

    app()


if __name__ == "__main__":
    main()
