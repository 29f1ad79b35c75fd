"""Generated documentation: the README's tables and ``docs/results.md``, from the files they describe.

The tasks table comes from ``tasks/*.toml``, the learners table from ``learners/*.toml``, and
the results from ``benchmarks/results/*.json`` (`brl_mujoco.results`). Each generated block sits
between ``<!-- generated: NAME -->`` and ``<!-- end generated: NAME -->`` lines; `generate`
rewrites them (``brl docs``), and ``generate(check=True)`` (``brl docs --check``, and a test)
lists the blocks that no longer match their sources without writing anything.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from brl_mujoco.data.atomic import atomic_write_text

__all__ = ["begin_marker", "end_marker", "generate", "learners_table", "render_blocks", "tasks_table"]

_ROOT = Path(__file__).resolve().parent.parent


def begin_marker(name: str) -> str:
    return f"<!-- generated: {name} -->"


def end_marker(name: str) -> str:
    return f"<!-- end generated: {name} -->"


def tasks_table() -> str:
    """The shipped tasks: ids, summary, state features, actions, timing, evaluation starts."""
    from brl_mujoco.envs.spec import shipped_specs

    header = "| ids (deterministic / stochastic twin) | task | state features | actions | control period x horizon |"
    lines = [header + " evaluation starts |", "|---|---|---|---|---|---|"]
    for spec in shipped_specs():
        ids = f"`{spec.env_id()}`" + (f" / `{spec.env_id(True)}`" if spec.noise is not None else "")
        starts = len(spec.evaluation.start_states)
        source = (
            "a shipped file" if "=" not in spec.evaluation.source else f"seed {spec.evaluation.source.split()[0][5:]}"
        )
        lines.append(f"| {ids} | {spec.summary} | {', '.join(spec.features)} | {spec.n_actions} | "
                     f"{spec.control_period:g} s x {spec.horizon} | {starts} ({source}) |")  # fmt: skip
    return "\n".join(lines)


def learners_table() -> str:
    """The shipped learners: name, what they are, and their regressor, update rule, model and gate."""
    from brl_mujoco.config import shipped_learners

    lines = ["| learner | what it is | regressor | update rule | model | gate |", "|---|---|---|---|---|---|"]
    for name, lc in shipped_learners().items():
        model = lc.model.type if lc.model is not None else ""
        if lc.model is not None and lc.model.imagination is not None:
            model += " (imagination)"
        elif lc.model is not None and lc.model.lookahead is not None:
            model += " (lookahead)"
        gate = lc.acceptance.model if lc.acceptance is not None else ""
        lines.append(
            f"| `{name}` | {lc.description} | {lc.regressor.type} | {lc.update_rule.type} | {model} | {gate} |"
        )
    return "\n".join(lines)


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if isinstance(value, float) and math.isinf(value):
        return "unsolved"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _provenance(record: Mapping[str, Any]) -> list[str]:
    machine = record.get("machine", {})
    dirty = " (with uncommitted changes)" if record.get("git_dirty") else ""
    where = f"{machine.get('cpus')} CPUs, {machine.get('platform')}, Python {machine.get('python')}"
    return [f"- command: `{record['command']}`", f"- git commit: `{record['git_commit']}`{dirty}",
            f"- machine: {where}; {record['date']}"]  # fmt: skip


#: Where `brl docs` draws a sweep's learning curves (relative to ``docs/``, as results.md links them).
CURVES_DIR = "images/results"


def curve_images(record: Mapping[str, Any]) -> dict[str, tuple[str, str, list[Mapping[str, Any]]]]:
    """A sweep results file's plots: path under ``docs/`` -> (task, variant, the learners' curve bands)."""
    from brl_mujoco.sweep_report import group_curves

    stem = Path(record.get("sweep", "sweep")).stem
    return {f"{CURVES_DIR}/{stem}/{task}-{variant}.png": (task, variant, bands)
            for (task, variant), bands in group_curves(record.get("curves", [])).items()}  # fmt: skip


def _invocations(record: Mapping[str, Any]) -> list[str]:
    """Where a sweep ran in more than one invocation (resumed, or split over machines), each of them."""
    invocations = record.get("invocations", [])
    if len(invocations) < 2:
        return []
    total = sum(i.get("wall_seconds", 0.0) for i in invocations)
    lines = [f"- ran in {len(invocations)} invocations, {_fmt(total, 0)} s wall in all (the finished ones):"]

    def outcome(i: Mapping[str, Any]) -> str:
        if not i.get("finished", True):
            return "stopped before its end (its finished runs are kept)"
        return f"{i['ran']} runs ({i['failed']} failed), {_fmt(i['wall_seconds'], 0)} s"

    return lines + [f"  - `{i['command']}` at `{i['git_commit'][:12]}`{' (dirty)' if i['git_dirty'] else ''}, "
                    f"{i['cpus']} CPUs, {i['date']}: {outcome(i)}" for i in invocations]  # fmt: skip


def _sb3_rows_section(sb3: Mapping[str, Any]) -> list[str]:
    """`benchmarks/sb3_rows.py` beside a sweep: what SB3 needs to reach our learners' success."""
    from brl_mujoco.sweep_report import quartile_cell

    rows = []
    for r in sb3["rows"]:
        ratio = (r["seconds_to_target_median"] / r["our_interaction_seconds"]
                 if r.get("seconds_to_target_median") is not None and r.get("our_interaction_seconds") else None)  # fmt: skip
        reach = [f"{r['reached_target']}/{r['ok']}", quartile_cell(r, "seconds_to_target", 0, unreached="not reached"),
                 "n/a" if ratio is None else f"{ratio:.1f}"]  # fmt: skip
        if not r["target_success_rate"]:  # our learners never succeeded there: nothing to reach
            reach = ["n/a (our success 0)", "n/a", "n/a"]
        rows.append([f"{r['task']} ({r['variant']})", r["learner"], f"{r['target_success_rate']:.2f} ({r['reference_learner']})",
                     _fmt(r["our_interaction_seconds"], 0), _fmt(r["budget_seconds"], 0), *reach,
                     _fmt(r.get("best_success_rate_median")), _fmt(r.get("final_success_rate_median"))])  # fmt: skip
    intro = (f"Stable-Baselines3 {sb3.get('stable_baselines3', '')} DQN and PPO with their default settings on "
             f"`reward=\"horizon\"`, the same tasks and seeds, trained up to {_fmt(sb3['factor'], 0)}x the interaction of our "
             "learner that reached the highest success (their rows in the table above), evaluated greedily "
             f"{sb3['evals']} times on the same starts: `{sb3['command']}` at `{sb3['git_commit'][:12]}`.")  # fmt: skip
    columns = ["task", "peer", "target success (our learner)", "our interaction s", "peer budget s",
               "runs reaching it", "interaction s to reach it", "x our interaction", "best success", "final success"]  # fmt: skip
    return [intro, "", *_table(columns, rows)]


def _claims_section(rows: list[Mapping[str, Any]]) -> list[str]:
    from brl_mujoco.claims import thesis_claims

    lines = ["The thesis's claims, each decided from this table (`brl_mujoco.claims` gives the rules):", ""]
    for v in thesis_claims(rows):
        lines.append(f"- **{v.claim}: {v.verdict}.**" + (" " + "; ".join(v.evidence) + "." if v.evidence else ""))
    return lines


def _sweep_section(record: Mapping[str, Any]) -> list[str]:
    """A `brl reproduce` result: its description, table (with any SB3 rows), claims and learning curves."""
    lines = [*_provenance(record), f"- wall time: {_fmt(record.get('wall_seconds'), 0)} s", *_invocations(record), ""]
    if record.get("description"):
        lines += [record["description"].strip(), ""]
    from brl_mujoco.sweep_report import markdown_table

    sb3 = record.get("sb3")
    lines += [markdown_table([*record["rows"], *(sb3["rows"] if sb3 else [])]), ""]
    if sb3:
        lines += [*_sb3_rows_section(sb3), ""]
    lines += _claims_section(record["rows"])
    images = curve_images(record)
    if images:
        lines += ["", *[f"![{task} ({variant})]({path})" for path, (task, variant, _) in images.items()]]
    return lines


def _best_rows(rows: list[Mapping[str, Any]]) -> dict[tuple[str, str], Mapping[str, Any]]:
    """Per task and variant, our learner whose reported policy did best: highest median success, then lowest cost."""
    def rank(r: Mapping[str, Any]) -> tuple[float, float]:
        success, cost = r.get("best_success_rate_median"), r.get("best_mean_test_cost_median")
        return (-(success if success is not None else -1.0), cost if cost is not None else math.inf)

    best: dict[tuple[str, str], Mapping[str, Any]] = {}
    for r in rows:
        key = (r["task"], r["variant"])
        if r["ok"] and (key not in best or rank(r) < rank(best[key])):
            best[key] = r
    return best


def _peer_cell(sb3: Mapping[str, Any] | None, task: str, variant: str) -> str:
    """The best SB3 algorithm's interaction to reach our best success there, as seconds and x ours."""
    rows = [r for r in (sb3 or {}).get("rows", []) if (r["task"], r["variant"]) == (task, variant)]
    if not rows or not rows[0]["target_success_rate"]:  # our best never succeeded: nothing to reach
        return "n/a"
    reached = [r for r in rows if r.get("seconds_to_target_median") is not None]
    if not reached:
        return f"not within {_fmt(sb3['factor'], 0)}x"
    r = min(reached, key=lambda r: r["seconds_to_target_median"])
    ours = r.get("our_interaction_seconds")
    times = f" ({r['seconds_to_target_median'] / ours:.1f}x)" if ours else ""
    return f"{r['learner']}: {_fmt(r['seconds_to_target_median'], 0)} s{times}"


def _sweep_summary(record: Mapping[str, Any]) -> list[str]:
    """A `brl reproduce` result in brief (the README's): where it came from, each task's best learner, the claims."""
    from brl_mujoco.claims import thesis_claims
    from brl_mujoco.oracles import learned_over_oracle
    from brl_mujoco.sweep_report import env_id_of, quartile_cell

    dirty = " (with uncommitted changes)" if record.get("git_dirty") else ""
    invocations = record.get("invocations", [])
    wall = sum(i.get("wall_seconds", 0.0) for i in invocations) if len(invocations) > 1 else record.get("wall_seconds")
    origin = (f"`{record['command']}` at `{record['git_commit'][:12]}`{dirty}, {record['machine'].get('cpus')} CPUs, "
              f"{record['date'][:10]}, {_fmt(wall, 0)} s" + (f" in {len(invocations)} invocations"
                                                              if len(invocations) > 1 else ""))  # fmt: skip
    learners = len({r["learner"] for r in record["rows"]})
    sb3 = record.get("sb3")
    columns = ["task", "variant", f"best of {learners} learners", "best mean test cost", "best / oracle", "success rate",
               "episodes to solve"] + (["SB3 to reach that success (x our interaction)"] if sb3 else [])  # fmt: skip
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for (task, variant), r in _best_rows(record["rows"]).items():
        ratio = learned_over_oracle(env_id_of(r), r["best_mean_test_cost_median"]) \
            if r.get("best_mean_test_cost_median") is not None else None
        cells = [task, variant, r["learner"], quartile_cell(r, "best_mean_test_cost", 1),
                 "n/a" if ratio is None else f"{ratio:.2f}", quartile_cell(r, "best_success_rate", 2),
                 quartile_cell(r, "episodes_to_solve", 1)] + ([_peer_cell(sb3, task, variant)] if sb3 else [])  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    claims = [f"- {v.claim}: **{v.verdict}**" for v in thesis_claims(record["rows"])]
    intro = ("The thesis's claims, judged from the whole table ([docs/results.md](docs/results.md): every learner's row, "
             "the learning curves and the figures behind each verdict):")
    return [origin, "", *lines, "", intro, "", *claims]


def _table(columns: list[str], rows: list[list[Any]]) -> list[str]:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return lines + ["| " + " | ".join(_fmt(v) if not isinstance(v, str) else v for v in row) + " |" for row in rows]


def _sb3_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/sb3_reward.py`: greedy episode length of DQN under each reward, against a random policy."""
    rows = []
    for steps, budget in record["budgets"].items():
        for reward, result in budget["dqn"].items():
            rows.append([steps, f"DQN, reward={reward!r}", result["mean_steps"], result["failure_rate"]])
        rows.append([steps, "random policy", budget["random"]["mean_steps"], budget["random"]["failure_rate"]])
    intro = (
        f"{record['task']}, {record['seeds']} seeds x {record['episodes']} greedy episodes (horizon "
        f"{record['horizon']}), Stable-Baselines3 {record['dqn_defaults']['stable_baselines3']} DQN defaults "
        f"(gamma {record['dqn_defaults']['gamma']}, target_update_interval "
        f"{record['dqn_defaults']['target_update_interval']})."
    )
    return [*_provenance(record), "", intro, "",
            *_table(["training steps", "agent", "mean episode steps", "failure rate"], rows)]  # fmt: skip


def _env_speed_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/env_speed.py`: step cost of each API and the vector env against `mujoco.rollout`."""
    sizes = [str(n) for n in record["vector_sizes"]]
    rows = []
    for task, t in record["tasks"].items():
        rows.append([task, t["physics_step_us"], t["dm_control_step_us"], t["gymnasium_step_us"],
                     t["shimmy_step_us"], *(t["vector"][n]["vector_over_rollout"] for n in sizes)])  # fmt: skip
    columns = ["task", "physics us/step", "dm_control us/step", "Gymnasium us/step", "Shimmy us/step",
               *(f"vector / rollout, {n} copies" for n in sizes)]  # fmt: skip
    return [*_provenance(record), "", *_table(columns, rows)]


def _speed_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/speed.py`: each measured ratio or time against its target, and each sweep's projection."""
    targets, rows = record["targets"], []
    a, b, c, d = (record.get(k) or {} for k in "abcd")
    if "evaluator_over_numpy" in a:
        rows.append([f"(a) evaluator / NumPy RK4, {a['starts']} mountain-car starts ({a['policy']})",
                     a["evaluator_over_numpy"]["wall"], f"<= {targets['evaluator_over_numpy_max']:g}"])  # fmt: skip
    if "one_fit" in b:
        for n, fit in b["one_fit"].items():
            rows.append([f"(b) NFQ fit / minimal torch loop, {n} samples", fit["fit_over_minimal"]["wall"],
                         f"<= {targets['fit_over_minimal_max']:g}"])  # fmt: skip
        for n, five in b["five_networks"].items():
            rows.append([f"(b) 5 networks at once / one, {n} samples", five["five_at_once_1_threads_over_one"]["wall"],
                         f"<= {targets['five_over_one_max']:g}"])  # fmt: skip
    if "wall_s" in c:
        rows.append([f"(c) `{c['command']}`, s (median of {c['runs']})", c["wall_s"],
                     f"<= {targets['main_job_seconds_max']:g}"])  # fmt: skip
    lines = [*_provenance(record), "", *_table(["measure", "figure", "target"], rows)]
    projections = [[name, p["cells"], p["timed_cells"], p["core_hours"], p["workers"], p["wall_hours"],
                    "yes" if p["complete"] else "no (a lower bound)"] for name, p in d.get("projection", {}).items()]  # fmt: skip
    if projections:
        episodes = " and ".join(map(str, d["episodes"]))
        note = f"(d) projected from one timed episode of every learner on every task at {episodes} episodes:"
        lines += ["", note, "",
                  *_table(["sweep", "cells", "timed", "core-hours", "workers", "wall hours", "complete"],
                          projections)]  # fmt: skip
    return lines


def _limits_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/limits.py`: each task's oracle (the best mean test cost with the true model) and references."""
    rows = []
    for task, entry in record["tasks"].items():
        oracle = entry["oracle"]
        others = [f"{name.replace('_', ' ')} {_fmt(e['mean_cost'])}" for name, e in entry.items()
                  if name in ("hand_coded", "base_policy", "planner") and e is not oracle and e["mean_cost"] != oracle["mean_cost"]]  # fmt: skip
        reference = oracle.get("reference_limit")
        check = f"{reference:g} ({oracle['evaluator_vs_reference']:+.2%})" if reference is not None else ""
        if "grid_shape" in oracle:
            how = f"value iteration, {' x '.join(map(str, oracle['grid_shape']))} grid"
        elif "depth" in oracle:
            how = f"MPC planner (depth {oracle['depth']}, block {oracle['block']}, tail {oracle['tail']})"
        else:
            how = oracle.get("chosen", oracle["method"]).replace("_", " ")
        rows.append([f"`{task}`", f"{oracle['mean_cost']:.3f}", oracle["success_rate"], how, check,
                     "; ".join(others)])  # fmt: skip
    columns = ["task", "oracle mean test cost", "success", "how", "published limit (oracle vs it)", "others"]
    note = ("Every figure is the evaluator's, on the task's fixed evaluation starts (a twin: over its noise seeds). "
            "A planner's figure is an upper bound on the limit, at the budget recorded in the file.")  # fmt: skip
    return [*_provenance(record), "", note, "", *_table(columns, rows)]


def _score_refs_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/score_refs.py`: the normalized score's two ends per task, on the fixed starts and fresh ones."""
    rows = []
    for task, entry in record["tasks"].items():
        fresh = entry.get("fresh", {})
        oracle = entry.get("oracle", {})
        fresh_oracle = fresh.get("oracle", {}).get("mean_cost")
        rows.append([f"`{task}`", entry["random"]["mean_cost"], oracle.get("mean_cost"),
                     str(oracle.get("method", "n/a")).replace("_", " "), fresh.get("random", {}).get("mean_cost"),
                     fresh_oracle if fresh_oracle is not None else "not computed (planner)"])  # fmt: skip
    first = next(iter(record["tasks"].values()), {})
    fresh = first.get("fresh", {})
    note = (f"Mean test costs in the evaluator; the random policy over {len(first.get('random', {}).get('policy_seeds', []))} "
            f"seeds, the oracle from limits.json; fresh: {fresh.get('n_starts')} fresh starts (seed {fresh.get('seed')}). "
            "score = 100 (random - cost) / (random - oracle).")  # fmt: skip
    columns = ["task", "random", "oracle", "oracle is", "random, fresh starts", "oracle, fresh starts"]
    return [*_provenance(record), "", note, "", *_table(columns, rows)]


def _iqr(cell: Mapping[str, Any] | None) -> str:
    if not cell:
        return ""
    return f"{cell['median']:.1f} [{cell['q1']:.1f}, {cell['q3']:.1f}]"


def _offline_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/offline.py`: normalized scores of our learners and the peers on each standard dataset."""
    learners = [*record["ours"], *record["peers"]]
    rows = [[f"`{r['task']}`", r["kind"], r["steps"], _fmt(r.get("behaviour_score"), 1),
             *(_iqr(r["learners"].get(name)) for name in learners)] for r in record["rows"]]  # fmt: skip
    versions = record.get("peer_versions") or {}
    note = (f"Normalized score (0 = random policy, 100 = oracle; docs/datasets.md) on the fixed evaluation starts, "
            f"median [25th, 75th percentile] over {record['seeds']} seeds. Ours: {record['iterations']} fitted-Q "
            f"iterations on the dataset; peers: d3rlpy {versions.get('d3rlpy', 'n/a')}, {record['peer_steps']} "
            f"gradient steps, in their own virtualenv on the same files. Behaviour: the score of the policy that "
            f"collected the dataset (replay: none, a learner's whole run). Wall time summed over the datasets: "
            f"{_fmt(record.get('wall_seconds'), 0)} s.")  # fmt: skip
    columns = ["task", "dataset", "steps", "behaviour", *learners]
    return [*_provenance(record), "", note, "", *_table(columns, rows)]


def _datasets_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/datasets.py`: the standard datasets' catalogue, and how long building and verifying took."""
    build = record["build"]
    rows = [[f"`{ds}`", e["episodes"], e["steps"], round(sum(f["bytes"] for f in e["files"].values()) / 1e6, 2),
             _fmt(e.get("behaviour_score"), 1), "yes" if e.get("standard") else "no",
             f"`{e['files']['data/main_data.hdf5']['sha256'][:16]}`", f"`{(e.get('git_commit') or '')[:12]}`"]
            for ds, e in record["datasets"].items()]  # fmt: skip
    verdict = ("verify found no problem" if not record["problems"]
               else f"verify found {len(record['problems'])} problem(s): " + "; ".join(record["problems"]))
    missing = f" Missing: {', '.join(record['missing'])}." if record["missing"] else ""
    note = (f"{len(rows)} datasets, {record['total_bytes'] / 1e6:.1f} MB. Built by `{build['command']}` "
            f"({build['machine'].get('cpus')} CPUs, {(build.get('built') or '')[:10]}) in {_fmt(build['build_seconds'], 0)} s "
            f"wall; `brl datasets verify` (every file's SHA-256 and Minari's loader) took "
            f"{_fmt(record['verify_seconds'], 0)} s and {verdict}.{missing} Behaviour: the score of the policy that "
            "collected the dataset; SHA-256: of its `data/main_data.hdf5`, first 16 hex digits.")  # fmt: skip
    columns = ["dataset", "episodes", "steps", "MB", "behaviour", "standard size", "SHA-256", "built at"]
    return [*_provenance(record), "", note, "", *_table(columns, rows)]


def _gp_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/gp.py`: its factor-reuse part (one FQI update, a whole run), with and without reuse."""
    cache = record.get("cache")
    if not isinstance(cache, dict):
        return _provenance(record)
    update = [[row["learner"], row["transitions"], row["fresh_cpu_s"], row["reuse_cpu_s"], row["speedup_cpu"],
               "yes" if row["same_bits"] else "no"] for row in cache["update"]]  # fmt: skip
    intro = (f"One GP-FQI update ({cache['update'][0]['iterations']} iterations), CPU seconds; peer: "
             f"{cache['config']['peer']}.")
    out = [*_provenance(record), "", intro, "",
           *_table(["learner", "transitions", "from scratch s", "with reuse s", "ratio", "same bits"], update)]  # fmt: skip
    training = cache.get("training")
    if isinstance(training, dict):
        wall, cpu = training["wall_per_episode_s"], training["cpu_per_episode_s"]
        rows = [[kind, *(wall[kind]), *(cpu[kind])] for kind in ("fresh", "reuse")]
        n = len(wall["fresh"])
        same = "yes" if training["same_metrics"] else "no"
        intro = f"`{training['command']}`, per episode, runs in alternating order (same metrics: {same}):"
        out += ["", intro, "",
                *_table(["GP fits", *(f"wall s, run {i + 1}" for i in range(n)),
                         *(f"CPU s, run {i + 1}" for i in range(n))], rows)]  # fmt: skip
    return out


def _validation_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/validation.py`: the reported policy's test cost, its cost on fresh starts, and the old rule's."""
    rows = []
    for key, s in record["summary"].items():
        rows.append([key, s["runs"], _quartiles(s["chosen_test"]), _quartiles(s["chosen_fresh"]),
                     _quartiles(s["chosen_fresh_over_test"], percent=True), f"{s['chosen_fresh_within_1pct']}/{s['runs']}",
                     _quartiles(s["old_rule_test"]), _quartiles(s["max_later_degradation"], percent=True),
                     _quartiles(s["cpu_ratio"])])  # fmt: skip
    settings = record["settings"]
    note = (f"{settings['episodes']} episodes, {settings['seeds']} seeds, {settings['validation_starts']} validation "
            f"starts; fresh: {settings['fresh_starts']} starts of another seed. Median [IQR] over seeds.")
    columns = ["learner and task", "runs", "reported policy's test cost", "on fresh starts", "fresh / test - 1",
               "within 1%", "old rule's test cost", "worst later update", "run CPU with / without validation"]
    return [*_provenance(record), "", note, "", *_table(columns, rows)]


def _quartiles(q: Mapping[str, Any], percent: bool = False) -> str:
    scale, unit = (100.0, "%") if percent else (1.0, "")
    return f"{_fmt(q['median'] * scale)}{unit} [{_fmt(q['q25'] * scale)}, {_fmt(q['q75'] * scale)}]"


def _ray_slice_section(record: Mapping[str, Any]) -> list[str]:
    """`benchmarks/ray_slice.py`: a slice of a sweep on Ray and on the process pool, cell by cell."""
    pool, ray = record["runners"]["pool"], record["runners"]["ray"]
    verdict = "the same numbers" if record["same_numbers"] else f"{record['cells_different']} cells differ"
    episodes = record["episodes"] if not isinstance(record["episodes"], list) else "/".join(map(str, record["episodes"]))
    line = (f"`{record['sweep']}` with seeds {record['seeds']} and {episodes} episodes: "
            f"{record['cells_compared']} cells compared ({record['groups']} tasks x variants x learners), "
            f"{record['cells_identical']} identical: {verdict} (metrics.csv and result.json, all but "
            "their wall and CPU seconds).")  # fmt: skip
    rows = [[r["runner"], r["ran"], r["failed"], r["wall_seconds"]] for r in (pool, ray)]
    return [*_provenance(record), "", line, "", *_table(["runner", "cells run", "failed", "wall s"], rows)]


#: How each kind of results file is shown; a results file of another kind is listed with its provenance.
RENDERERS: dict[str, Callable[[Mapping[str, Any]], list[str]]] = {
    "reproduce": _sweep_section, "sb3_reward": _sb3_section, "env_speed": _env_speed_section, "speed": _speed_section,
    "limits": _limits_section, "score_refs": _score_refs_section, "offline": _offline_section, "gp": _gp_section,
    "datasets": _datasets_section, "ray_slice": _ray_slice_section,
    "validation": _validation_section,
}  # fmt: skip


def results_section(results: Mapping[str, Mapping[str, Any]], heading: str = "###", *, brief: bool = False) -> str:
    """Every results file as a section: a rendered table where its kind has a renderer, else its provenance.

    `brief`: sweeps as one line of provenance and their table (the README's block).
    """
    if not results:
        return "No benchmark results are committed yet: run a benchmark (`brl bench NAME`), then `brl docs`."
    results, attached = _with_peer_rows(results)
    out: list[str] = []
    for name, record in sorted(results.items(), key=lambda item: _order(*item)):
        if name in attached:
            continue  # shown in its sweep's section
        kind = record.get("kind", record["benchmark"])
        render = _sweep_summary if brief and kind == "reproduce" else RENDERERS.get(kind, _provenance)
        out += [f"{heading} {record.get('title', name)}", "", *render(record), ""]
    return "\n".join(out).strip()


def _with_peer_rows(results: Mapping[str, Mapping[str, Any]]) -> tuple[dict[str, Mapping[str, Any]], set[str]]:
    """The results with each sweep carrying (as ``sb3``) the `benchmarks/sb3_rows.py` file measured on it,
    and the names of the peer files so shown."""
    out, attached = dict(results), set()
    for name, record in results.items():
        if record["benchmark"] != "sb3_rows":
            continue
        for sweep_name, sweep in results.items():
            if sweep["benchmark"] == "reproduce" and sweep.get("sweep") == record.get("sweep"):
                out[sweep_name] = {**out[sweep_name], "sb3": record}
                attached.add(name)
    return out, attached


def _order(name: str, record: Mapping[str, Any]) -> tuple[int, int, str]:
    """The results page's order: the shipped sweeps (full, then quick), the other sweeps, then the rest by name."""
    if record["benchmark"] != "reproduce":
        return 2, 0, name
    sweep = record.get("sweep")
    return (0, README_SWEEPS.index(sweep), name) if sweep in README_SWEEPS else (1, 0, name)


#: The shipped sweeps, the published one first: the README shows the first with results (its length allows one
#: table); every sweep is on the results page.
README_SWEEPS = ("full.toml", "quick.toml")


def render_blocks(results_dir: str | os.PathLike[str] | None = None) -> dict[str, str]:
    """Every generated block's text by name, from the shipped files and `results_dir`'s results."""
    from brl_mujoco.results import read_results

    return _blocks(read_results(results_dir))


def _blocks(results: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    shown = next((s for s in README_SWEEPS if any(r["benchmark"] == "reproduce" and r.get("sweep") == s
                                                  for r in results.values())), None)  # fmt: skip
    sweeps = {name: r for name, r in results.items()
              if r["benchmark"] in ("reproduce", "sb3_rows") and r.get("sweep") == shown}  # fmt: skip
    return {"tasks": tasks_table(), "learners": learners_table(), "results": results_section(results),
            "sweep-results": results_section(sweeps, brief=True)}  # fmt: skip


def _replace_blocks(text: str, blocks: Mapping[str, str], path: Path) -> str:
    for name, block in blocks.items():
        begin, end = begin_marker(name), end_marker(name)
        if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
            raise ValueError(f"{path}: needs one {begin!r} line and one {end!r} line after it")
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{begin}\n{block.strip()}\n{end}{tail}"
    return text


def _results_page(blocks: Mapping[str, str]) -> str:
    intro = (
        "Generated by `brl docs` from `benchmarks/results/*.json`; each section names the command, commit "
        "and machine that produced it."
    )
    return "\n".join(["# Benchmark results", "", intro, "", begin_marker("results"), blocks["results"],
                      end_marker("results"), ""])  # fmt: skip


_HTML = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>brl_mujoco benchmark results</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; line-height: 1.45; }}
table {{ border-collapse: collapse; margin: 1em 0; font-size: 0.85em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: left; vertical-align: top; }}
th {{ background: #f3f3f3; }}
img {{ max-width: 100%; }}
code {{ background: #f6f6f6; padding: 0 0.2em; }}
</style>
</head>
<body>
{body}</body>
</html>
"""


def results_html(markdown: str) -> str:
    """``docs/results.html``: the results page as a static HTML page (CommonMark with tables, by markdown-it-py).

    Its images and links are relative to ``docs/``, so the file opens in a browser with no server.
    """
    from markdown_it import MarkdownIt

    text = "\n".join(line for line in markdown.splitlines() if not line.startswith("<!-- "))  # the block markers
    return _HTML.format(body=MarkdownIt("commonmark", {"html": False}).enable("table").render(text))


def _plots(root: Path, results: Mapping[str, Mapping[str, Any]], check: bool) -> list[Path]:
    """Draw every sweep's learning curves under ``docs/images/results/`` where missing or stale; drop the others."""
    from brl_mujoco.sweep_report import curves_source_hash, plot_curves, plot_source

    wanted: dict[Path, tuple[str, str, list[Mapping[str, Any]]]] = {}
    for record in results.values():
        if record["benchmark"] == "reproduce":
            wanted.update({root / "docs" / path: group for path, group in curve_images(record).items()})
    changed = []
    for path, (task, variant, bands) in wanted.items():
        if plot_source(path) != curves_source_hash(task, variant, bands):  # PNG bytes vary by platform: the source
            changed.append(path)
            if not check:
                path.parent.mkdir(parents=True, exist_ok=True)
                plot_curves(path, task, variant, bands)
    folder = root / "docs" / CURVES_DIR
    for path in sorted(folder.rglob("*.png")) if folder.is_dir() else []:
        if path not in wanted:
            changed.append(path)
            if not check:
                path.unlink()
    return changed


def generate(root: str | os.PathLike[str] | None = None, *, check: bool = False) -> list[Path]:
    """Rewrite the generated blocks of ``README.md``, ``docs/results.md``, ``docs/results.html`` and the sweeps'
    learning-curve plots under `root` (default: the checkout).

    Args:
        root: the repository folder holding ``README.md``, ``docs/`` and ``benchmarks/results/``.
        check: write nothing; return the files whose generated blocks differ from their sources
            (a plot: when the curves it records having been drawn from are not the results file's).

    Returns:
        The files changed (or, with `check`, that would change).

    Raises:
        ValueError: the README lacks a block's markers, or a results file is malformed.
    """
    from brl_mujoco.results import read_results

    root = Path(root) if root is not None else _ROOT
    results = read_results(root / "benchmarks" / "results")
    blocks = _blocks(results)
    readme = root / "README.md"
    in_readme = {k: v for k, v in blocks.items() if k != "results"}
    page = _results_page(blocks)
    targets = {readme: _replace_blocks(readme.read_text(encoding="utf-8"), in_readme, readme),
               root / "docs" / "results.md": page, root / "docs" / "results.html": results_html(page)}  # fmt: skip
    changed = []
    for path, text in targets.items():
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            changed.append(path)
            if not check:
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_text(path, text)
    return changed + _plots(root, results, check)
