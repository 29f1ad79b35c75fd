"""Generated documentation: the README's blocks and docs/results.md match their sources."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from brl_mujoco.report import CURVES_DIR, begin_marker, end_marker, generate, render_blocks
from brl_mujoco.results import RESULT_KEYS, read_results, write_result

ROOT = Path(__file__).resolve().parents[1]


def test_the_committed_readme_and_results_page_match_their_sources():
    """`brl docs --check`: regenerating from tasks/, learners/ and benchmarks/results/ changes nothing."""
    assert generate(ROOT, check=True) == []


def test_readme_stays_short_and_links_only_inside_the_repository():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 155
    assert "../" not in text and "shared/" not in text
    for target in ("docs/adding-a-task.md", "docs/adding-a-learner.md", "docs/evaluation.md", "docs/file-formats.md",
                   "docs/results.md", "docs/images/tasks.png", "LICENSE"):  # fmt: skip
        assert f"({target})" in text and (ROOT / target).exists(), target


@pytest.fixture()
def copy_root(tmp_path) -> Path:
    for name in ("README.md",):
        shutil.copy(ROOT / name, tmp_path / name)
    (tmp_path / "docs").mkdir()
    for name in ("results.md", "results.html"):
        shutil.copy(ROOT / "docs" / name, tmp_path / "docs" / name)
    shutil.copytree(ROOT / "docs" / "images" / "results", tmp_path / "docs" / "images" / "results")
    shutil.copytree(ROOT / "benchmarks" / "results", tmp_path / "benchmarks" / "results")
    return tmp_path


def test_a_stale_block_is_found_and_regenerated(copy_root):
    readme = copy_root / "README.md"
    readme.write_text(readme.read_text().replace("| `nfq-qbatch` |", "| `nfq-qbatch-old` |"))
    assert generate(copy_root, check=True) == [readme]
    assert "nfq-qbatch-old" in readme.read_text()  # check mode writes nothing
    assert generate(copy_root) == [readme] and generate(copy_root, check=True) == []
    assert readme.read_text() == (ROOT / "README.md").read_text()


def test_a_new_results_file_appears_on_the_results_page_with_its_provenance(copy_root):
    results = copy_root / "benchmarks" / "results"
    write_result("toy", {"figures": {"ratio": 1.5}}, command="python benchmarks/toy.py", out=results / "toy.json")
    record = read_results(results)["toy"]
    assert record["command"] == "python benchmarks/toy.py" and len(record["git_commit"]) >= 7
    page = copy_root / "docs" / "results.md"
    assert generate(copy_root, check=True) == [page, page.with_suffix(".html")]  # the README shows sweeps only
    generate(copy_root)
    assert "### toy" in page.read_text() and "`python benchmarks/toy.py`" in page.read_text()


def test_the_readme_shows_the_published_sweep_and_the_results_page_every_sweep(copy_root):
    """A sweep of another file (`brl reproduce --sweep-file`) goes on the results page, not in the README; the README
    shows the full sweep once it has run, else the quick one."""
    results = copy_root / "benchmarks" / "results"
    record = read_results(results)["reproduce-cartpole-balance"]
    assert record["sweep"] == "cartpole-balance.toml"
    blocks = render_blocks(results)
    assert "CartPoleBalance within its 50-episode budget" in blocks["results"]
    assert "Results sweep (quick)" in blocks["sweep-results"] and record["title"] not in blocks["sweep-results"]
    assert f"### {record['title']}" in blocks["results"]
    figures = {k: v for k, v in record.items() if k not in RESULT_KEYS}
    write_result("reproduce", {**figures, "title": "Results sweep (full)", "sweep": "full.toml"},
                 command="brl reproduce", out=results / "reproduce-full.json")  # fmt: skip
    blocks = render_blocks(results)
    assert "Results sweep (full)" in blocks["sweep-results"] and "Results sweep (quick)" not in blocks["sweep-results"]
    assert blocks["results"].index("Results sweep (full)") < blocks["results"].index("Results sweep (quick)")


def test_missing_markers_and_malformed_results_are_named(copy_root):
    readme = copy_root / "README.md"
    readme.write_text(readme.read_text().replace(end_marker("learners"), ""))
    with pytest.raises(ValueError, match=f"README.md: needs one '{begin_marker('learners')}'"):
        generate(copy_root)
    bad = copy_root / "benchmarks" / "results" / "broken.json"
    bad.write_text('{"benchmark": "x"}')
    with pytest.raises(ValueError, match=r"broken.json: a results file needs the provenance keys \['command'"):
        render_blocks(bad.parent)


def test_write_result_refuses_provenance_keys_and_writes_strict_json(tmp_path):
    with pytest.raises(ValueError, match="provenance keys"):
        write_result("x", {"date": 1}, out=tmp_path / "x.json")
    path = write_result("x", {"values": [1.0, float("nan"), float("inf")]}, out=tmp_path / "x.json")
    assert read_results(tmp_path)["x"]["values"] == [1.0, None, None]
    assert "NaN" not in path.read_text()


def test_the_sweep_table_reads_its_rows_and_shows_best_over_oracle():
    from brl_mujoco.oracles import oracle_cost
    from brl_mujoco.sweep_report import SUMMARY_METRICS, markdown_table

    def row(learner: str, ok: int, solve: list[float | None], best: list[float]) -> dict:
        figures = {"task": "PendulumSwingup", "variant": "deterministic", "learner": learner, "seeds": 3, "ok": ok,
                   "failed": 3 - ok, "solved": sum(v is not None for v in solve)}  # fmt: skip
        for key, values in zip(SUMMARY_METRICS, (solve, [None if v is None else 10 * v for v in solve], best,
                                                 [1.0, 1.0, 1.0])):  # fmt: skip
            figures |= dict(zip((f"{key}_median", f"{key}_q25", f"{key}_q75"), values))
        return figures

    lines = markdown_table([row("gp", 3, [12.0, 9.5, None], [30.0, 28.0, 33.0]),
                            row("nfq", 3, [None, None, None], [90.0, 80.0, 95.0]),
                            row("trees", 0, [None, None, None], [None, None, None])]).splitlines()[-3:]  # fmt: skip
    oracle = oracle_cost("brl/PendulumSwingup-v0")
    ratio = "n/a" if oracle is None else f"{30.0 / oracle:.2f}"
    assert lines[0] == (f"| PendulumSwingup | deterministic | gp | 3/3 | 2/3 | 12.0 [9.5, unsolved] | "
                        f"120.0 [95.0, unsolved] | 30.0 [28.0, 33.0] | 1.00 [1.00, 1.00] | {ratio} | n/a | n/a |")  # fmt: skip
    assert "| unsolved | unsolved | 90.0 [80.0, 95.0] |" in lines[1]
    assert lines[2].startswith("| PendulumSwingup | deterministic | trees | 0/3 (3 failed) | 0/0 | n/a | n/a | n/a |")
    sharded = {**row("gp", 1, [12.0], [30.0]), "failed": 1}  # 3 seeds: 1 ok, 1 failed, 1 not run here (another shard)
    assert "| gp | 1/3 (1 failed) (1 missing) | 1/1 |" in markdown_table([sharded])


def test_the_offline_and_score_reference_tables_read_their_results_files(copy_root):
    """`benchmarks/offline.py` and `benchmarks/score_refs.py` results render as tables on the results page."""
    results = copy_root / "benchmarks" / "results"
    cell = {"median": 51.25, "q1": 40.0, "q3": 60.5, "runs": []}
    row = {"task": "brl/MountainCar-v0", "kind": "expert", "dataset": "brl/mountaincar-expert-v0", "episodes": 3,
           "steps": 300, "behaviour_score": 97.5, "learners": {"trees": cell, "d3rlpy-cql": cell}}  # fmt: skip
    write_result("offline", {"title": "Offline toy", "seeds": 3, "iterations": 4, "peer_steps": 10, "ours": ["trees"],
                             "peers": ["d3rlpy-cql"], "peer_versions": {"d3rlpy": "2.8.1"}, "wall_seconds": 5.0,
                             "rows": [row]}, command="python benchmarks/offline.py", out=results / "offline.json")  # fmt: skip
    refs = {"brl/MountainCar-v0": {"random": {"mean_cost": 600.0, "policy_seeds": [0, 1]},
                                   "oracle": {"mean_cost": 26.0, "method": "value iteration"},
                                   "fresh": {"n_starts": 7, "seed": 1, "random": {"mean_cost": 610.0}}}}  # fmt: skip
    write_result("score_refs", {"title": "Refs toy", "tasks": refs}, command="python benchmarks/score_refs.py",
                 out=results / "score_refs.json")  # fmt: skip
    generate(copy_root)
    page = (copy_root / "docs" / "results.md").read_text()
    assert ("| `brl/MountainCar-v0` | expert | 300 | 97.5 | 51.2 [40.0, 60.5] | 51.2 [40.0, 60.5] |" in page
            and "| task | dataset | steps | behaviour | trees | d3rlpy-cql |" in page)  # fmt: skip
    assert "over 3 seeds" in page and "d3rlpy 2.8.1, 10 gradient steps" in page
    assert "| `brl/MountainCar-v0` | 600.00 | 26.00 | value iteration | 610.00 | not computed (planner) |" in page
    assert "7 fresh starts (seed 1)" in page


def test_the_results_page_is_also_a_static_html_page_whose_images_exist():
    """docs/results.html: the same tables and plots, every image a file beside it (no server, no broken image)."""
    html = (ROOT / "docs" / "results.html").read_text()
    assert html.startswith("<!DOCTYPE html>") and html.count("<table>") >= 5
    sources = re.findall(r'<img src="([^"]+)"', html)
    assert sources and all(not s.startswith(("http:", "https:", "/")) for s in sources)
    missing = [s for s in sources if not (ROOT / "docs" / s).is_file()]
    assert not missing
    records = [r for r in read_results().values() if r["benchmark"] == "reproduce" and r.get("curves")]
    assert records and all(f"{CURVES_DIR}/{Path(r['sweep']).stem}/" in html for r in records)


def test_a_sweeps_curves_changing_redraws_its_plot_and_check_names_it(copy_root):
    from brl_mujoco.sweep_report import plot_source

    results = copy_root / "benchmarks" / "results"
    path = results / "reproduce-quick.json"
    record = json.loads(path.read_text())
    band = record["curves"][0]
    band["cost"]["median"][-1] *= 2
    path.write_text(json.dumps(record))
    plot = copy_root / "docs" / CURVES_DIR / "quick" / f"{band['task']}-{band['variant']}.png"
    before = plot_source(plot)
    assert generate(copy_root, check=True) == [plot]  # the rows are unchanged, so are the tables
    generate(copy_root)
    assert plot_source(plot) not in (None, before) and generate(copy_root, check=True) == []
    stray = plot.with_name("Gone-deterministic.png")
    stray.write_bytes(plot.read_bytes())
    assert generate(copy_root, check=True) == [stray] and generate(copy_root) == [stray] and not stray.exists()


def test_sb3_rows_join_their_sweeps_table_and_comparison(copy_root):
    """benchmarks/sb3_rows.py's file shows in its sweep's section (rows in the table, the target comparison)."""
    results = copy_root / "benchmarks" / "results"
    quick = read_results(results)["reproduce-quick"]
    ours = quick["rows"][0]
    row = {**{k: v for k, v in ours.items() if k not in ("learner",)}, "learner": "SB3 DQN", "target_success_rate": 0.9,
           "reference_learner": "gp", "our_interaction_seconds": 300.0, "our_interaction_source": "sweep rows",
           "budget_seconds": 30000.0, "reached_target": 2, "seconds_to_target_median": 1500.0,
           "seconds_to_target_q25": 1200.0, "seconds_to_target_q75": None, "final_success_rate_median": 0.8}  # fmt: skip
    write_result("sb3_rows", {"title": "SB3 rows toy", "sweep": "quick.toml", "source": "reproduce-quick.json",
                              "factor": 100.0, "evals": 20, "stable_baselines3": "2.9.2", "rows": [row]},
                 command="python benchmarks/sb3_rows.py", out=results / "sb3_rows-quick.json")  # fmt: skip
    blocks = render_blocks(results)
    assert "### SB3 rows toy" not in blocks["results"]  # not a section of its own
    section = blocks["results"].split("### Results sweep (quick)", 1)[1].split("\n### ", 1)[0]
    assert f"| {ours['task']} | {ours['variant']} | SB3 DQN | " in section
    assert (f"| {ours['task']} ({ours['variant']}) | SB3 DQN | 0.90 (gp) | 300 | 30000 | 2/{ours['ok']} | "
            f"1500 [1200, not reached] | 5.0 | {ours['best_success_rate_median']:.2f} | 0.80 |") in section  # fmt: skip
    readme = blocks["sweep-results"]  # the README's summary: per task, our best learner and what SB3 needs to match it
    line = next(x for x in readme.splitlines() if x.startswith(f"| {ours['task']} | {ours['variant']} |"))
    assert line.endswith("| SB3 DQN: 1500 s (5.0x) |")


def test_the_readme_summary_shows_each_tasks_best_learner_and_the_claims(copy_root):
    results = copy_root / "benchmarks" / "results"
    record = read_results(results)["reproduce-quick"]
    readme = render_blocks(results)["sweep-results"]
    by_task = {}
    for row in record["rows"]:
        by_task.setdefault((row["task"], row["variant"]), []).append(row)
    for (task, variant), rows in by_task.items():
        best = max(rows, key=lambda r: (r["best_success_rate_median"], -r["best_mean_test_cost_median"]))
        assert f"| {task} | {variant} | {best['learner']} | " in readme
    assert len([x for x in readme.splitlines() if x.startswith("|")]) == 2 + len(by_task)  # header, rule, a row each
    assert readme.count(": **") == 4 and "GP-FQI is more stable than NFQ: **" in readme
