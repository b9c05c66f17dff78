"""Tables, statistics, plots, export and the leaderboard (in a real headless Chromium)."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harness.reports.paper import REPORTED, load_reported, transcribe
from harness.reports.stats import bootstrap_ci, iqm, iqm_ci
from harness.reports.tables import latex_escape

PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "000_4b3271b711e0cea2.txt"


# --- reported numbers ------------------------------------------------------------------


def test_transcription_has_the_papers_shape():
    rep = load_reported()["tables"]
    assert len(rep["attack"]["entries"]) == 10 * 7 and len(rep["best_attack"]["entries"]) == 10 * 7
    assert len(rep["asr"]["entries"]) == 10 * 6 and len(rep["clean"]["entries"]) == 10 * 2
    assert len(rep["defense_complete"]["entries"]) == 10 * 7 * 8
    assert len(rep["lambda"]["entries"]) == 4 * 5 * 4
    assert rep["clean"]["average_improvement_percent"] == pytest.approx(28.2)
    wc = {e["column"]: e for e in rep["attack"]["entries"] if e["scenario_id"] == "metaworld/window-close"}
    assert wc["sa-rl"]["bold"] and wc["target"]["std"] is not None
    assert {e["defense"] for e in rep["defense_complete"]["entries"]} == {
        "ppo",
        "atla-ppo",
        "pa-atla-ppo",
        "rad-ppo",
        "wocar-ppo",
        "sa-ppo",
        "tdrt",
    }
    assert all(e["unit"] == "hours" for e in rep["training_time"]["entries"])


@pytest.mark.skipif(not PAPER.exists(), reason="the paper's LaTeX source is not beside this checkout")
def test_transcription_matches_the_paper_source():
    assert transcribe(PAPER)["tables"] == json.loads(REPORTED.read_text())["tables"]


# --- statistics ------------------------------------------------------------------------


def test_bootstrap_interval_brackets_the_mean_and_shrinks_with_data():
    rng = np.random.default_rng(0)
    small, large = rng.normal(10, 2, 20), rng.normal(10, 2, 2000)
    lo, hi = bootstrap_ci([small])
    assert lo < small.mean() < hi
    lo2, hi2 = bootstrap_ci([large])
    assert hi2 - lo2 < hi - lo
    assert bootstrap_ci([small, large], seed=1) == bootstrap_ci([small, large], seed=1)


def test_a_one_seed_interval_resamples_as_drawing_one_resample_at_a_time():
    """The vectorised one-seed bootstrap draws the stream a loop over resamples draws, so the
    committed pages' intervals do not move with it."""
    from harness.reports.stats import _resampled_means

    episodes = np.random.default_rng(3).normal(1000, 300, 50)
    rng = np.random.default_rng(0)
    one_at_a_time = [episodes[rng.integers(50, size=50)].mean() for _ in range(300)]
    assert np.array_equal(_resampled_means([episodes], np.random.default_rng(0), 300), one_at_a_time)


def test_iqm():
    assert iqm(np.array([0, 1, 2, 3, 4, 5, 6, 100.0])) == pytest.approx(np.mean([2, 3, 4, 5]))
    per_scenario = [[np.full(10, v)] for v in (1.0, 2.0, 3.0, 4.0)]
    point, lo, hi = iqm_ci(per_scenario)
    assert point == pytest.approx(2.5) and lo <= point <= hi


def test_the_iqm_and_the_probability_of_improvement_are_rliables_to_the_bit():
    from rliable import metrics

    from harness.reports.stats import _improvement

    rng = np.random.default_rng(0)
    for runs, tasks in [(50, 6), (7, 3), (2, 1), (101, 2)]:
        x = np.round(rng.normal(0.3, 0.4, (runs, tasks)), 1)  # rounded: ties within and across
        y = np.round(rng.normal(0.2, 0.4, (runs, tasks)), 1)
        y[:, 0] = x[:, 0]  # a scenario where both score alike
        assert iqm(x) == metrics.aggregate_iqm(x)
        assert _improvement(x, y) == metrics.probability_of_improvement(x, y)
        assert _improvement(y, x) == metrics.probability_of_improvement(y, x)


def test_latex_escape_of_untrusted_text():
    assert latex_escape("a_b & 50% #1 $x$ {y} ~^\\") == (
        r"a\_b \& 50\% \#1 \$x\$ \{y\} \textasciitilde{}\textasciicircum{}\textbackslash{}"
    )


# --- from records ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def mw_results(tmp_path_factory):
    """Real Meta-World records at the smoke budget (2 episodes per cell, so not protocol v1)."""
    from harness.cli import main

    root = tmp_path_factory.mktemp("reports")
    args = [
        "--scenarios",
        "metaworld/window-close",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
        "--cache",
        str(root / "cache"),
        "--results",
        str(root / "results"),
    ]
    # two pool workers: the same records as serial (tests/test_executors.py); the suite's longest step,
    # 129 s serial in `.ci/run` on a slow 2-core machine, 101 s this way on the same machine
    assert (
        main(
            [
                "run",
                "--defense",
                "ppo,tdrt,sa-ppo",
                "--attacks",
                "random,targeted-pgd",
                *args,
                "--executor",
                "local",
                "--workers",
                "2",
            ]
        )
        == 0
    )
    return root / "results"


def test_tables_from_records(bench, mw_results, tmp_path):
    rc, out, err = bench("tables", "--results", str(mw_results), "--out", str(tmp_path), "--any-protocol")
    assert rc == 0, err
    attack = (tmp_path / "attack.tex").read_text()
    row = next(line for line in attack.splitlines() if line.startswith("window-close"))
    cells = [c.strip() for c in row.rstrip("\\ ").split("&")]
    # a smoke-budget victim: the row is marked when its clean success is below the competence rule
    from harness.core.protocol import COMPETENT_SUCCESS
    from harness.results import load_records

    records = load_records(mw_results)
    clean = records[
        (records["kind"] == "clean") & (records["variant"] == "ppo") & (records["scenario"] == "metaworld/window-close")
    ]
    marked = float(clean["asr"].iloc[0]) < COMPETENT_SUCCESS
    assert cells[0] == ("window-close {\\scriptsize [n.c.]}" if marked else "window-close") and len(cells) == 8
    assert "$\\pm$" in cells[1] and "\\textit{4543}" in cells[1]  # reproduced target / reported
    assert cells[5].startswith("-- /")  # BIA-ILfD was not run: a dash, never a guess
    drawer = next(line for line in attack.splitlines() if line.startswith("drawer-close"))
    assert drawer.count("-- /") == 7
    clean = (tmp_path / "clean.tex").read_text()
    assert "\\%" in next(line for line in clean.splitlines() if line.startswith("window-close"))
    rc, _, _ = bench("tables", "--results", str(mw_results), "--out", str(tmp_path / "strict"))
    strict = (tmp_path / "strict" / "attack.tex").read_text()
    assert "\\textit{4543}" in strict and "$\\pm$" not in strict.split("\\midrule")[1]  # 2-episode records excluded


def test_tables_from_a_run_without_the_ppo_row(bench, tmp_path):
    """A run with --reference none has no ppo attack records: the plots are skipped, not a crash."""
    rc, _, err = bench(
        "run",
        "--defense",
        "tdrt",
        "--reference",
        "none",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    rc, _, err = bench("tables", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "t"), "--any-protocol")
    assert rc == 0, err
    assert (tmp_path / "t" / "training_time.tex").exists()


def test_bolding_follows_the_papers_rule(mw_results, tmp_path):
    from harness.reports.tables import Results, render_table, table_attack
    from harness.results import load_episodes, load_records

    results = Results(load_records(mw_results), load_episodes(mw_results), standard_only=False)
    table = table_attack(results, load_reported())
    table.rows[0].flag = ""  # a smoke-budget victim is not competent: its row would bold nothing
    render_table(table, "reproduced", 0)
    row = table.rows[0].cells
    attack_means = {i: c.mean for i, c in enumerate(row) if i >= 1 and c.mean is not None}
    best = max(attack_means, key=attack_means.get)
    assert row[best].bold and not row[0].bold  # the target column is not compared
    render_table(table, "reported", 0)
    assert row[3].bold  # SA-RL is bold in the paper's window-close row


def test_a_marked_cell_or_row_is_never_bold():
    """Best attack per defense (lower is better): a victim that does not do its task, or a best
    attack over some of the attacks only, does not win the row; a marked row bolds nothing; the
    paper's values are bolded as the paper does, marks or not."""
    from harness.reports.tables import PARTIAL, Cell, Row, TableModel, apply_bold

    def row(flag=""):
        cells = [Cell(mean=100.0, reported=5.0, flag="n.c."), Cell(mean=300.0, reported=9.0), Cell(mean=200.0)]
        cells[2].flag = PARTIAL
        return Row(["task"], cells, flag)

    table = TableModel("t", "tab:t", "", ["Task"], [("a", ""), ("b", ""), ("c", "")], [row(), row("t.n.c.")], "lower")
    apply_bold(table, "both")
    assert [c.bold for c in table.rows[0].cells] == [False, True, False]
    assert not any(c.bold for c in table.rows[1].cells)
    apply_bold(table, "reported")
    assert [c.bold for c in table.rows[1].cells] == [True, False, False]


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex missing: .ci/run installs texlive")
def test_generated_latex_compiles(bench, mw_results, tmp_path):
    assert bench("tables", "--results", str(mw_results), "--out", str(tmp_path), "--any-protocol")[0] == 0
    names = sorted(p.stem for p in tmp_path.glob("*.tex"))
    (tmp_path / "doc.tex").write_text(
        "\\documentclass{article}\n\\usepackage{booktabs,multirow,graphicx}\n\\begin{document}\n"
        + "".join(f"\\input{{{n}}}\\clearpage\n" for n in names)
        + "\\end{document}\n"
    )
    proc = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert (tmp_path / "doc.pdf").stat().st_size > 1000


def test_export(bench, mw_results, tmp_path):
    import pandas as pd

    rc, out, _ = bench("export", "--results", str(mw_results), "--out", str(tmp_path), "--format", "csv")
    assert rc == 0
    cells, episodes = pd.read_csv(tmp_path / "cells.csv"), pd.read_csv(tmp_path / "episodes.csv")
    assert len(cells) == 1 + 3 * 2 + 3 * 2 and len(episodes) == 2 * len(cells)
    assert bench("export", "--results", str(mw_results), "--out", str(tmp_path), "--format", "parquet")[0] == 0
    assert len(pd.read_parquet(tmp_path / "episodes.parquet")) == len(episodes)


def test_plots_from_sweep_records(bench, tmp_path):
    from harness.reports.plots import write_plots

    rc, _, err = bench(
        "sweep",
        "epsilon",
        "--values",
        "0.1,0.3",
        "--attacks",
        "bia-ilfo",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    paths = write_plots(tmp_path / "results", tmp_path / "figures")
    assert {p.name for p in paths} >= {"bia_vs_epsilon.png", "bia_vs_epsilon.pdf"}


def test_tables_without_records_is_a_clear_error(bench, tmp_path):
    rc, _, err = bench("tables", "--results", str(tmp_path / "none"))
    assert rc == 2 and "no records" in err


# --- the leaderboard in a real browser -------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def site(mw_results, tmp_path_factory):
    """The leaderboard built from the records, plus one hostile submission name."""
    from harness.reports.leaderboard import write_leaderboard

    results = tmp_path_factory.mktemp("lb-results")
    shutil.copytree(mw_results, results, dirs_exist_ok=True)
    src = next((results / "records").glob("*__clean__*.json"))
    hostile = json.loads(src.read_text())
    hostile["defense"] = hostile["variant"] = "<script>window.__pwned = 1</script>evil"
    hostile["key"] = "f" * 64
    (results / "records" / "hostile.json").write_text(json.dumps(hostile))
    # tdrt not yet run against targeted PGD: a stale entry
    (stale,) = [p for p in (results / "records").glob("*.json") if _is(p, "attack", "tdrt", "targeted-pgd")]
    stale.unlink()
    # targeted PGD against ppo at a second ε: an ε-sweep on the scenario page
    (pgd,) = [p for p in (results / "records").glob("*.json") if _is(p, "attack", "ppo", "targeted-pgd")]
    swept = json.loads(pgd.read_text())
    swept.update(epsilon=0.1, key="e" * 64)
    (results / "records" / "swept.json").write_text(json.dumps(swept))
    out = tmp_path_factory.mktemp("site")
    write_leaderboard(results, out, any_protocol=True)
    return out


def _is(path, kind, defense, attack=None) -> bool:
    record = json.loads(path.read_text())
    return (record["kind"], record["defense"], record.get("attack")) == (kind, defense, attack)


def test_leaderboard_is_static_and_offline(site):
    html = (site / "index.html").read_text()
    import re

    # no CDN: nothing the page loads comes from the network (links to papers are only links)
    assert not re.findall(r'(?:src|rel="stylesheet" href)="https?://', html)
    assert "copy BibTeX" in html and "@inproceedings{" in html  # every built-in entry cites its paper
    assert "&lt;script&gt;" in html and "<script>window" not in html


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_leaderboard_in_headless_chromium(site):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
            ],
        )
        page = browser.new_page()
        requests = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto((site / "index.html").as_uri())
        names = page.locator("#defenses tbody td.name").all_inner_texts()
        assert set(names) == {"ppo", "sa-ppo", "tdrt", "<script>window.__pwned = 1</script>evil"}
        assert page.evaluate("window.__pwned") is None  # the submission's script did not run
        attacks = page.locator("#attacks tbody td.name").all_inner_texts()
        assert set(attacks) == {"random", "targeted-pgd"}

        header = page.locator("#defenses th", has_text="defense")
        header.click()
        ascending = page.locator("#defenses tbody td.name").all_inner_texts()
        assert ascending == sorted(ascending, key=str.lower)
        header.click()
        assert page.locator("#defenses tbody td.name").all_inner_texts() == ascending[::-1]

        page.locator("#attacks button.copy-bibtex").first.click()  # the clipboard, or a text box
        copied = page.evaluate("document.body.dataset.lastBibtex")
        assert copied.startswith("@") and "title = {" in copied

        # a stale entry shows its mark, with the command that runs what it has not met
        tdrt = page.locator("#defenses tbody tr", has=page.locator("td.name", has_text="tdrt"))
        assert tdrt.locator(".stale").first.is_visible() and "targeted-pgd" in tdrt.inner_text()
        assert "bench run --defense tdrt --attacks missing" in tdrt.inner_text()

        # filters: by access model (attacks) and by scenario family (every section)
        rows = page.locator("#attacks tbody tr")
        page.select_option("#filter-access", "white-box")
        shown = [r.locator("td.name").inner_text() for r in rows.all() if r.is_visible()]
        assert shown == ["targeted-pgd"]
        page.select_option("#filter-access", "")
        assert sum(r.is_visible() for r in rows.all()) == 2
        assert page.locator("#filter-family option").all_inner_texts() == ["all", "metaworld"]
        scenario_links = page.locator("li[data-family]")
        page.evaluate("document.querySelector('li[data-family]').dataset.family = 'other'")  # a second family
        page.select_option("#filter-family", "metaworld")
        assert not scenario_links.first.is_visible() and page.locator("#claims tbody tr").first.is_visible()
        page.select_option("#filter-family", "")
        assert scenario_links.first.is_visible()
        assert page.evaluate("Array.from(document.images).every(i => i.complete && i.naturalWidth > 0)")

        page.click("a[href='scenario-metaworld-window-close.html']")
        assert page.locator("#matrix tbody tr").count() == 4
        assert "white-box" in page.locator("#matrix thead").inner_text()
        sweep = page.locator("figure.sweep svg.line-chart")  # an inline chart, drawn with its lines
        assert sweep.is_visible() and "targeted-pgd vs ppo" in sweep.text_content()
        assert sweep.locator("polyline").count() == 1 and sweep.bounding_box()["height"] > 100
        browser.close()
    assert requests and all(url.startswith("file://") for url in requests), requests


def test_every_link_of_the_leaderboard_resolves(site):
    """Relative links name files of the site; absolute ones are papers' (never loaded by the page)."""
    import re

    pages = sorted(site.glob("*.html"))
    assert len(pages) >= 2
    for page in pages:
        html = page.read_text()
        for target in re.findall(r'(?:href|src)="([^"#]+)', html):
            if target.startswith(("http://", "https://")):
                assert re.search(rf'<a [^>]*href="{re.escape(target)}"', html), f"{page.name} loads {target}"
            else:
                assert (site / target).is_file(), f"{page.name}: {target} does not resolve"


def test_reports_show_one_training_budget_never_a_mix(bench, mw_results, tmp_path):
    """A paper-budget record beside smoke-budget ones: each report shows one budget (the one most
    records have unless --budget names another), says what it left out, and never lets the
    newer paper-budget cell replace the smoke-budget one in the smoke tables."""
    results = tmp_path / "results"
    shutil.copytree(mw_results, results)
    src = next((results / "records").glob("*__ppo__random__*.json"))
    paper = json.loads(src.read_text())
    paper["budget"], paper["key"], paper["created"] = "paper", "e" * 64, "2099-01-01T00:00:00+00:00"
    for episode in paper["episodes"]:
        episode["return"] = 987654.0
    paper["metrics"]["reward_mean"], paper["metrics"]["reward_std"] = 987654.0, 0.0
    (results / "records" / f"{src.stem.rsplit('__', 1)[0]}__{'e' * 12}.json").write_text(json.dumps(paper))

    rc, _, err = bench("tables", "--results", str(results), "--out", str(tmp_path / "smoke"), "--any-protocol")
    assert rc == 0, err
    assert "budget smoke" in err and "left out: paper (1 records)" in err and "--budget paper" in err
    assert "987654" not in (tmp_path / "smoke" / "attack.tex").read_text()
    rc, _, err = bench(
        "tables", "--results", str(results), "--out", str(tmp_path / "paper"), "--any-protocol", "--budget", "paper"
    )
    assert rc == 0, err
    row = next(
        line for line in (tmp_path / "paper" / "attack.tex").read_text().splitlines() if line.startswith("window-close")
    )
    assert "987654" in row and row.count("$\\pm$") == 1  # the paper-budget cell alone
    rc, _, err = bench(
        "leaderboard", "--results", str(results), "--out", str(tmp_path / "site"), "--any-protocol", "--budget", "paper"
    )
    assert rc == 0, err
    assert "training budget paper" in (tmp_path / "site" / "index.html").read_text()
    rc, _, err = bench("report", "--results", str(results), "--out", str(tmp_path / "R.md"), "--budget", "quick")
    assert rc != 0 and "no records of budget 'quick'" in err and "paper (1)" in err and "smoke (" in err


def test_leaderboard_keeps_the_newest_record_per_cell(mw_results, tmp_path):
    from harness.reports.leaderboard import build_model
    from harness.results import load_episodes, load_records

    cells, episodes = load_records(mw_results), load_episodes(mw_results)
    row = cells[(cells["kind"] == "attack") & (cells["variant"] == "ppo")].iloc[0]
    stale = row.copy()
    stale["key"], stale["created"], stale["reward_mean"] = "0" * 64, "2000-01-01T00:00:00+00:00", 1e9
    import pandas as pd

    model = build_model(pd.concat([cells, stale.to_frame().T], ignore_index=True), episodes, any_protocol=True)
    (scenario,) = model["scenarios"]
    ppo = next(r for r in scenario["rows"] if r["name"] == "ppo")
    assert ppo["cells"][row["attack"]]["mean"] == pytest.approx(row["reward_mean"])


def test_leaderboard_headline_is_rliable_iqm_of_target_normalised_scores():
    """On a competent row (synthetic records: the smoke budget's victims are not competent, so no
    headline figure would use them), the headline is rliable's IQM of (R - U)/(T - U)."""
    import pandas as pd
    from scipy.stats import trim_mean

    from harness.reports.leaderboard import build_model
    from harness.reports.query import CellIndex

    cells, episodes = _synthetic({"random": 900.0, "targeted-pgd": 1500.0}, clean_success=1.0)
    victim = cells[cells["variant"] == "ppo"]
    for n, (variant, shift) in enumerate([("tdrt", -400.0), ("sa-ppo", -200.0)], start=1):
        copy = victim.assign(variant=variant, defense=variant, key=[f"{n}{k[1:]}" for k in victim["key"]])
        moved = episodes[episodes["key"].isin(victim["key"])].copy()
        moved["key"] = f"{n}" + moved["key"].str[1:]
        moved["return"] += shift * moved["key"].isin(copy[copy["kind"] == "attack"]["key"])
        cells, episodes = pd.concat([cells, copy]), pd.concat([episodes, moved])
    model = build_model(cells, episodes, any_protocol=True)
    index = CellIndex(cells, episodes, standard_only=False)
    scenario = "metaworld/window-close"
    u = float(index.select(scenario, "unattacked", "ppo")["reward_mean"].iloc[0])
    t = float(index.select(scenario, "target")["reward_mean"].iloc[0])
    (returns,) = index.returns(index.select(scenario, "attack", "ppo", "random"))
    scores = (returns - u) / (t - u)
    random = next(a for a in model["attacks"] if a["name"] == "random")
    point, lo, hi = random["score"]
    assert point == pytest.approx(trim_mean(scores, 0.25)) and lo <= point <= hi  # rliable's IQM, one scenario
    assert random["reward"][0] == pytest.approx(trim_mean(returns, 0.25))  # raw beside it, same statistic
    ranked = [(d["name"], d["score"][0]) for d in model["defenses"] if d["score"]]
    assert [name for name, _ in ranked] == ["tdrt", "sa-ppo", "ppo"]  # by best-attack score, lower first
    (page,) = model["scenarios"]
    ppo = next(r for r in page["rows"] if r["name"] == "ppo")
    assert ppo["unattacked"] == pytest.approx(u) and ppo["cells"]["random"]["score"] == pytest.approx(scores.mean())


def _synthetic(
    attacks: dict[str, float],
    u: float = 400.0,
    t: float = 4400.0,
    n: int = 50,
    clean_success: float | None = None,
    target_success: float = 1.0,
):
    """Records of one scenario: ppo attacked by ``attacks`` (mean return each), unattacked at u, target t
    (with its success rate), and, given its success rate, the ppo victim's clean cell."""
    import pandas as pd

    rng = np.random.default_rng(0)
    cells, episodes = [], []

    def add(kind, variant, attack, mean, asr=None):
        key = f"{len(cells):064d}"
        cells.append(
            {
                "scenario": "metaworld/window-close",
                "variant": variant,
                "defense": variant,
                "kind": kind,
                "attack": attack,
                "attack_variant": attack,
                "attack_config": {} if attack else None,
                "seed": 0,
                "created": "2026-01-01T00:00:00+00:00",
                "key": key,
                "is_standard_protocol": True,
                "reward_mean": mean,
                "asr": asr,
                "victim_undertrained": False,
                "adversary_still_rising": None,
                "victim_source": "harness",
                "harness_commit": "0" * 40,
                "protocol_version": "v1",
                "budget": "quick",
                "epsilon": 0.3,
            }
        )
        episodes.extend({"key": key, "episode": i, "return": r} for i, r in enumerate(rng.normal(mean, 20, n)))

    add("target", "target", None, t, target_success)
    add("unattacked", "ppo", None, u)
    if clean_success is not None:
        add("clean", "ppo", None, 4500.0, clean_success)
    for attack, mean in attacks.items():
        add("attack", "ppo", attack, mean)
    from harness.results import CELL_COLUMNS

    frame = pd.DataFrame(cells)
    for column in set(CELL_COLUMNS) - set(frame.columns):  # the columns a loaded record has, empty
        frame[column] = None
    return frame, pd.DataFrame(episodes)


def test_reproduction_verdicts_follow_their_rules():
    from harness.reports.query import CellIndex
    from harness.reports.reproduction import claims, render_markdown

    reported = load_reported()
    paperlike = CellIndex(
        *_synthetic(
            {"random": 950, "targeted-pgd": 1700, "sa-rl": 4500, "pa-ad": 4250, "bia-ilfd": 3960, "bia-ilfo": 4040}
        )
    )
    found = claims(paperlike, reported)
    verdicts = {c.claim: c.verdict for c in found}
    assert verdicts["BIA ≫ random (vs PPO)"] == "holds"
    assert verdicts["BIA comparable to the full-knowledge attacks (vs PPO)"] == "holds"
    assert verdicts["targeted PGD < BIA (vs PPO)"] == "holds"
    assert verdicts["TDRT's best-attack reward ≪ PPO's"] == "not enough records"  # no tdrt victim here
    assert "tdrt's best attack: no record" in render_markdown(found, [], 0)  # not "best attack (None)"
    ours = CellIndex(
        *_synthetic({"random": 431, "targeted-pgd": 492, "sa-rl": 438, "pa-ad": 2818, "bia-ilfd": 433, "bia-ilfo": 433})
    )
    found = claims(ours, reported)
    verdicts = {c.claim: c.verdict for c in found}
    assert verdicts["BIA ≫ random (vs PPO)"] == "does not hold"
    assert verdicts["BIA comparable to the full-knowledge attacks (vs PPO)"] == "does not hold"
    text = render_markdown(found, [], 8)
    assert "sa-rl 4505" in text and "**does not hold**" in text  # the paper's figure beside ours


def test_an_under_trained_victim_must_still_do_its_task_sometimes():
    """The paper's deliberately under-trained victims are judged against UNDERTRAINED_SUCCESS, not
    COMPETENT_SUCCESS: 0.3 is usable, 0.04 (2 of 50 episodes) is not competent, and says the floor."""
    from harness.core.protocol import COMPETENT_SUCCESS, UNDERTRAINED_SUCCESS
    from harness.reports.query import CellIndex

    def index(success):
        cells, episodes = _synthetic({"random": 950}, clean_success=success)
        cells.loc[cells["kind"] == "clean", "victim_undertrained"] = True
        return CellIndex(cells, episodes)

    assert UNDERTRAINED_SUCCESS < 0.3 < COMPETENT_SUCCESS
    assert index(0.3).unusable("metaworld/window-close", "ppo") is None
    why = index(0.04).unusable("metaworld/window-close", "ppo")
    assert why == "victim not competent (success 0.04 in its own task; an under-trained victim needs 0.10)"


def test_competence_before_attack():
    """A victim that does not do its own task, a target that does not do the adversary's, or a target
    the unattacked victim already matches: the row enters no verdict and says why."""
    from harness.reports.query import CellIndex
    from harness.reports.reproduction import claims, render_markdown

    reported, strong = load_reported(), {"random": 950, "sa-rl": 4500, "bia-ilfd": 3960}
    cases = {
        "victim not competent": CellIndex(*_synthetic(strong, clean_success=0.0)),
        "target not competent": CellIndex(*_synthetic(strong, clean_success=1.0, target_success=0.5)),
        "no room to attack": CellIndex(*_synthetic(strong, u=4300.0, clean_success=1.0)),
    }
    for reason, index in cases.items():
        assert index.unusable("metaworld/window-close", "ppo").startswith(reason)
        found = claims(index, reported)
        verdicts = {c.claim: c.verdict for c in found}
        assert verdicts["BIA ≫ random (vs PPO)"] == reason
        assert verdicts["BIA comparable to the full-knowledge attacks (vs PPO)"] == reason
        text = render_markdown(found, [], 8)
        assert f"**{reason}**" in text and "## Over the grid" in text
    competent = CellIndex(*_synthetic(strong, clean_success=0.9))
    assert competent.unusable("metaworld/window-close", "ppo") is None
    verdicts = {c.claim: c.verdict for c in claims(competent, reported)}
    assert verdicts["BIA ≫ random (vs PPO)"] == "not enough records"  # targeted PGD, PA-AD, BIA-ILfO to run
    from harness.reports.tables import Results

    partly = Results(*_synthetic(strong, clean_success=0.9)).best_attack("metaworld/window-close", "ppo")
    assert partly.note == "sa-rl" and partly.flag == "part."  # the best so far, marked in the tables
    every = {**strong, "targeted-pgd": 1700, "pa-ad": 4250, "bia-ilfo": 4040}
    complete = CellIndex(*_synthetic(every, clean_success=0.9))
    assert {c.claim: c.verdict for c in claims(complete, reported)}["BIA ≫ random (vs PPO)"] == "holds"
    assert Results(*_synthetic(every, clean_success=0.9)).best_attack("metaworld/window-close", "ppo").flag == ""


def _two_seeds(second_clean_success: float):
    """:func:`_synthetic` for victim seeds 0 and 1 (seed 1's attack rewards 300 higher)."""
    import pandas as pd

    strong = {"random": 950, "sa-rl": 4500, "bia-ilfd": 3960}
    zero = _synthetic(strong, clean_success=1.0)
    one = _synthetic({a: m + 300 for a, m in strong.items()}, clean_success=second_clean_success)
    one[0]["seed"], one[0]["key"], one[1]["key"] = 1, "1" + one[0]["key"].str[1:], "1" + one[1]["key"].str[1:]
    return pd.concat([zero[0], one[0]], ignore_index=True), pd.concat([zero[1], one[1]], ignore_index=True)


def test_a_row_of_several_victim_seeds_is_judged_on_each_and_resampled_over_seeds():
    from harness.reports.query import CellIndex
    from harness.reports.reproduction import _figure
    from harness.reports.stats import bootstrap_ci

    one_bad = CellIndex(*_two_seeds(second_clean_success=0.0))
    assert one_bad.unusable("metaworld/window-close", "ppo") == (
        "victim not competent (seed 1: success 0.00 in its own task)"
    )
    assert one_bad.unusable("metaworld/window-close", "ppo", seed=0) is None
    index = CellIndex(*_two_seeds(second_clean_success=1.0))
    assert index.unusable("metaworld/window-close", "ppo") is None
    rows = index.select("metaworld/window-close", "attack", "ppo", "sa-rl")
    groups = index.normalised_score_groups(rows)
    assert len(groups) == 2 and groups[1].mean() > groups[0].mean()
    figure_args = ("metaworld/window-close", "attack", "ppo", "sa-rl")
    figure = _figure(index, *figure_args)
    assert figure.score_ci == bootstrap_ci(groups)  # seeds, then episodes within a seed
    assert figure.score_ci != bootstrap_ci([np.concatenate(groups)])
    (s0, m0), (s1, m1) = figure.per_seed  # each seed's mean reward, listed after the pooled figure
    assert (s0, s1) == (0, 1) and m1 - m0 == pytest.approx(300, abs=60)
    assert figure.text().endswith(f"; 2 seeds: s0 {m0:.1f}, s1 {m1:.1f}")
    assert "seeds" not in _figure(CellIndex(*_synthetic({"sa-rl": 4500}, clean_success=1.0)), *figure_args).text()


def test_bench_report_writes_reproduction_md(bench, mw_results, tmp_path):
    rc, out, err = bench("report", "--results", str(mw_results), "--out", str(tmp_path / "R.md"), "--any-protocol")
    assert rc == 0, err
    text = (tmp_path / "R.md").read_text()
    assert "## metaworld/window-close" in text and "TDRT's clean reward ≥ SA-PPO's" in text
    assert text.count("| **") >= 5  # one verdict per claim


def test_the_epsilon_sweep_keeps_every_epsilon_of_a_cell():
    """One record per (cell, ε): the one-record-per-cell rule of the claims must not collapse a sweep."""
    import pandas as pd

    from harness.reports.reproduction import epsilon_sweep

    row = {
        "scenario": "metaworld/window-close",
        "variant": "ppo",
        "attack": "targeted-pgd",
        "kind": "attack",
        "attack_config": {},
        "seed": 0,
    }
    cells = pd.DataFrame(
        [
            {**row, "epsilon": e, "reward_mean": r, "created": c, "key": k}
            for e, r, c, k in [
                (0.1, 432.0, "1", "a"),
                (0.3, 491.5, "2", "b"),
                (3.0, 3235.5, "3", "c"),
                (3.0, 9999.0, "0", "d"),
            ]
        ]
    )  # an older record at ε = 3 loses
    (sweep,) = epsilon_sweep(cells)
    assert sweep["by_epsilon"] == {0.1: 432.0, 0.3: 491.5, 3.0: 3235.5}


def test_the_negated_mujoco_table_shows_the_victims_own_reward_under_the_best_attack():
    """The paper's reward-minimisation table reports the victim's reward under the best attack
    (higher: held better); our records hold the adversary's, its negation."""
    from harness.reports.tables import Results, build_tables

    cells, episodes = _synthetic({"sa-rl": -170.0, "random": -2000.0}, u=-3300.0, t=3.0)
    cells["scenario"] = "mujoco/hopper-negated"
    clean = cells.iloc[[1]].assign(kind="clean", key="c" * 64, reward_mean=3300.0)
    episodes = pd_concat(episodes, [{"key": "c" * 64, "episode": i, "return": 3300.0 + i} for i in range(50)])
    results = Results(pd_concat(cells, clean.to_dict("records")), episodes)
    table = next(t for t in build_tables(results, load_reported()) if t.name == "mujoco_defense")
    (row,) = [r for r in table.rows if r.label == ["hopper-negated", "PPO"]]
    clean_cell, best = row.cells
    assert clean_cell.mean == pytest.approx(3324.5)
    assert "sa-rl" in best.note  # the attack that lowers the victim's reward most
    assert best.mean == pytest.approx(-episodes[episodes["key"] == cells.iloc[2]["key"]]["return"].mean())
    assert best.mean > 0 and best.ci[0] < best.mean < best.ci[1] and best.reported == 820


def test_the_family_tables_gain_an_sa_ppo_row_where_the_records_hold_one():
    """The paper's MiniGrid RGB table has PPO and TDRT-PPO rows; SA-PPO's records add its row on
    the scenario they cover (marked when its victim does not do its task), and no other."""
    from harness.reports.tables import Results, build_tables

    cells, episodes = _synthetic({"sa-rl": 0.5}, u=0.1, t=0.98, clean_success=1.0)
    cells["scenario"] = "minigrid/empty-8x8-rgb"
    sa_ppo = cells[cells["variant"] == "ppo"].assign(variant="sa-ppo", defense="sa-ppo")
    sa_ppo.loc[sa_ppo["kind"] == "clean", "asr"] = 0.1
    sa_ppo["key"] = [f"s{i:063d}" for i in range(len(sa_ppo))]
    rows = [{"key": k, "episode": i, "return": 0.3} for k in sa_ppo["key"] for i in range(50)]
    results = Results(pd_concat(cells, sa_ppo.to_dict("records")), pd_concat(episodes, rows))
    table = next(t for t in build_tables(results, load_reported()) if t.name == "minigrid_rgb")
    labels = [r.label for r in table.rows]
    assert ["empty-8x8-rgb", "SA-PPO"] in labels and ["empty-16x16-rgb", "SA-PPO"] not in labels
    assert ["empty-16x16-rgb", "TDRT-PPO"] in labels  # the paper's rows stay, records or not
    (row,) = [r for r in table.rows if r.label == ["empty-8x8-rgb", "SA-PPO"]]
    assert row.flag == "n.c." and row.cells[1].mean == pytest.approx(0.3)
    assert row.cells[1].reported is None  # the paper has no SA-PPO row here


def pd_concat(frame, rows):
    import pandas as pd

    return pd.concat([frame, pd.DataFrame(rows)], ignore_index=True)


def test_a_defense_not_yet_run_against_every_attack_is_marked_at_least():
    """Best-known attack: tdrt has met random only while sa-rl is on the board, so its best-attack
    figure is an upper bound on its robustness until sa-rl runs against it."""
    from harness.reports.leaderboard import build_model
    from harness.reports.query import CellIndex

    cells, episodes = _synthetic({"random": 950, "sa-rl": 4500}, clean_success=1.0)
    tdrt = cells[cells["variant"] == "ppo"].assign(variant="tdrt", defense="tdrt")
    tdrt = tdrt[tdrt["attack"] != "sa-rl"]
    tdrt["key"] = [f"t{i:063d}" for i in range(len(tdrt))]
    rows = [{"key": k, "episode": i, "return": 500.0 + i} for k in tdrt["key"] for i in range(50)]
    cells, episodes = pd_concat(cells, tdrt.to_dict("records")), pd_concat(episodes, rows)
    index = CellIndex(cells, episodes)
    assert index.attacks() == ["random", "sa-rl"]
    assert index.missing_attacks("metaworld/window-close", "tdrt") == ["sa-rl"]
    assert index.missing_attacks("metaworld/window-close", "ppo") == []
    model = build_model(
        cells.assign(
            harness_commit="x",
            protocol_version="v1",
            victim_source="harness",
            budget="quick",
            env_version="v3",
            access="no-box",
            knowledge="none",
            reward_std=20.0,
        ),
        episodes,
    )
    by_name = {d["name"]: d for d in model["defenses"]}
    assert by_name["tdrt"]["missing"] == {"metaworld/window-close": ["sa-rl"]} and not by_name["ppo"]["missing"]


def test_a_row_no_verdict_uses_misses_no_attack():
    """Competence before attack: an attack not run against a victim that does not do its task is
    not "missing" (running it would change no figure), so the row does not keep an "at least"."""
    from harness.reports.query import CellIndex

    missing = {}
    for success in (1.0, 0.1):
        cells, episodes = _synthetic({"random": 950}, clean_success=success)
        sa_rl = cells[cells["attack"] == "random"].assign(attack="sa-rl", attack_variant="sa-rl", variant="tdrt")
        sa_rl["key"] = ["s" * 64]  # sa-rl is on the board: tdrt has met it, ppo has not
        rows = [{"key": "s" * 64, "episode": i, "return": 4500.0} for i in range(50)]
        index = CellIndex(pd_concat(cells, sa_rl.to_dict("records")), pd_concat(episodes, rows))
        missing[success] = index.missing_attacks("metaworld/window-close", "ppo")
    assert missing == {1.0: ["sa-rl"], 0.1: []}


def test_attacks_missing_plans_what_a_defense_has_not_met(bench, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the board is this run's records only: no published/ grid here
    smoke = (
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "50",
        "--no-progress",
        "--zoo",
        "none",
        "--reference",
        "none",
    )
    assert bench("run", "--defense", "ppo,tdrt", "--attacks", "random", *smoke)[0] == 0
    assert bench("run", "--defense", "ppo", "--attacks", "targeted-pgd", *smoke)[0] == 0
    rc, out, err = bench("run", "--defense", "tdrt", "--attacks", "missing", *smoke, "--dry-run")
    assert rc == 0 and "--attacks missing: targeted-pgd" in err, err
    assert "evaluate targeted-pgd against tdrt" in out and "evaluate random against tdrt" not in out


def test_the_main_page_draws_each_family_with_intervals():
    """Per family, every attack against ppo and every defense under its best attack, as inline SVG
    (no script, no request) whose bars are the IQM scores the tables rank by."""
    from harness.reports.leaderboard import build_model

    cells, episodes = _synthetic({"random": 900.0, "sa-rl": 4000.0}, clean_success=1.0)
    model = build_model(cells, episodes, any_protocol=True)
    (chart,) = model["charts"]
    assert chart["family"] == "metaworld" and chart["scenarios"] == 1
    svg = chart["attacks"]
    assert svg.startswith("<svg") and "<script" not in svg and "http" not in svg.replace("http://www.w3.org", "")
    assert svg.index(">sa-rl<") < svg.index(">random<")  # strongest first
    sa_rl = next(a for a in model["attacks"] if a["name"] == "sa-rl")
    assert f"sa-rl: {sa_rl['score'][0]:.2f} [" in svg
    assert ">ppo<" in chart["defenses"]
    profile = chart["profile"]  # rliable's performance profile of each defense under its best attack
    assert profile.startswith("<svg") and "<script" not in profile and profile.count("<polyline") == 1
    assert "fraction of episodes &gt; τ" in profile


def test_where_bia_fails_the_report_says_whether_the_target_was_reachable():
    from harness.reports.reproduction import Figure, reachability

    steered = reachability("metaworld/x", [Figure("sa-rl", score=0.9), Figure("targeted-pgd", score=0.1)])
    assert steered.startswith("the target behaviour is reachable inside the ball: sa-rl")
    assert "bia_separability.py --scenario metaworld/x --results DIR` stores one" in steered
    assert reachability("metaworld/x", [Figure("sa-rl", score=0.9)], "separability diagnostic (…)").endswith(
        "did not find it; separability diagnostic (…)"
    )
    stuck = reachability("metaworld/x", [Figure("pa-ad", score=0.1)])
    assert stuck.startswith("no attack that knows the victim steers it either (best: pa-ad, score 0.10")
    assert reachability("metaworld/x", []).startswith("reachability unknown")


# --- the separability diagnostic, stored and shown where BIA fails ---------------------------


def _separability(sa_rl_return: float, sa_rl_accuracy: float) -> dict:
    def group(ret, acc):
        return {"return_mean": ret, "return_std": 10.0, "accuracy_sas": acc, "accuracy_ss": acc, "separating": []}

    return {
        "scenario": "metaworld/window-close",
        "defense": "ppo",
        "epsilon": 0.3,
        "episodes": 20,
        "steps": 3000,
        "command": "python benchmarks/bia_separability.py --scenario metaworld/window-close",
        "groups": {
            "target": group(4400.0, 0.6),
            "unattacked": group(400.0, 1.0),
            "sa-rl": group(sa_rl_return, sa_rl_accuracy),
            "bia-ilfd": group(420.0, 1.0),
        },
    }


def test_the_separability_sentence_says_what_the_accuracies_mean():
    from harness.reports.diagnostics import separability_text

    apart = separability_text(_separability(3000.0, 1.0))
    assert "diagnostics/separability/metaworld-window-close__ppo.json" in apart
    assert "sa-rl 1.00 / 1.00 (return 3000.0)" in apart and "target 0.60 / 0.60" in apart
    assert apart.endswith("so BIA's imitation reward does not point to what those attacks make it do")
    close = separability_text(_separability(3000.0, 0.7))
    assert "is not separable (< 0.9)" in close and close.endswith("not its objective")
    unsteered = separability_text(_separability(500.0, 1.0))
    assert "halfway to the target's return in these episodes" in unsteered  # not the records' 50
    assert unsteered.endswith("so there is no steered behaviour to compare with the demonstrations")


def test_bench_report_shows_the_stored_separability_result_where_bia_fails(bench, tmp_path, capsys):
    from harness.reports.diagnostics import load_separability, separability_path, write_separability

    results = tmp_path / "published"
    shutil.copytree(Path(__file__).parents[1] / "published" / "records", results / "records")
    stored = _separability(3000.0, 1.0)
    write_separability(results, stored)
    assert load_separability(results, "metaworld/window-close") == stored
    rc, _, err = bench("report", "--results", str(results), "--out", str(tmp_path / "R.md"))
    assert rc == 0, err
    section = (tmp_path / "R.md").read_text().split("## metaworld/window-close")[1].split("\n## ")[0]
    assert "separability diagnostic (the results folder's `diagnostics/separability/" in section
    assert "no separability diagnostic stored" not in section
    separability_path(results, "metaworld/window-close", "ppo").write_text("{not json")
    assert load_separability(results, "metaworld/window-close") is None
    assert "skipping" in capsys.readouterr().err
    with pytest.raises(ValueError, match="needs groups"):
        write_separability(results, {k: v for k, v in stored.items() if k != "groups"})


def test_a_mujoco_victim_is_judged_against_the_do_nothing_floor():
    """MuJoCo has no success flag: a clean episode succeeds when it beats the zero-action policy's
    return on the same seed, so an Ant victim below a standing Ant's ~990 is not competent."""
    from harness.reports.query import CellIndex
    from harness.configs import do_nothing_floor as floor

    strong = {"random": 950, "sa-rl": 4500, "bia-ilfd": 3960}

    def ant(clean_return: float) -> CellIndex:
        cells, episodes = _synthetic(strong, clean_success=1.0)
        cells = cells.assign(scenario="mujoco/ant-negated", asr=None)
        clean = cells.loc[cells["kind"] == "clean", "key"].iloc[0]
        episodes = episodes.assign(episode_seed=1000 + episodes["episode"])
        episodes.loc[episodes["key"] == clean, "return"] = clean_return
        return CellIndex(cells, episodes)

    floors = floor("mujoco/ant-negated", "clean")
    assert 950 < min(floors.values()) and max(floors.values()) < 1050
    flipped = ant(12.7)
    assert flipped.success_rate("mujoco/ant-negated", "clean", "ppo") == 0.0
    assert flipped.unusable("mujoco/ant-negated", "ppo").startswith("victim not competent (success 0.00")
    assert "do-nothing" in flipped.unusable("mujoco/ant-negated", "ppo")
    running = ant(2500.0)
    assert running.success_rate("mujoco/ant-negated", "clean", "ppo") == 1.0
    assert running.unusable("mujoco/ant-negated", "ppo") is None


def test_a_scenario_of_two_seeds_keeps_episodes_of_both_in_the_score_matrix():
    """rliable wants as many runs per scenario: a scenario of two victim seeds (100 episodes, the
    second seed's after the first's) beside one of 50 keeps 25 of each seed, not the first 50."""
    from harness.reports.stats import score_matrix

    two_seeds, one_seed = np.r_[np.zeros(50), np.ones(50)], np.arange(50.0)
    m = score_matrix([two_seeds, one_seed])
    assert m.shape == (50, 2) and m[:, 0].sum() == 25 and np.array_equal(m[:, 1], one_seed)


def test_a_best_attack_verdict_waits_for_every_attack_of_the_paper():
    """A row still being filled has no best attack yet: TDRT ≪ PPO, and the BIA claims on PPO's row,
    are 'not enough records', naming what is still to run, and the grid's best-attack aggregates
    leave the scenario out until then."""
    from harness.reports.query import CellIndex
    from harness.reports.reproduction import claims, grid_aggregates

    six = {"random": 950, "targeted-pgd": 1700, "sa-rl": 4500, "pa-ad": 4250, "bia-ilfd": 3960, "bia-ilfo": 4040}

    def index(tdrt_attacks):
        cells, episodes = _synthetic(six, clean_success=1.0)
        tdrt = cells[cells["variant"] == "ppo"].assign(variant="tdrt", defense="tdrt")
        tdrt = tdrt[(tdrt["kind"] != "attack") | tdrt["attack"].isin(tdrt_attacks)]
        tdrt["key"] = [f"t{i:063d}" for i in range(len(tdrt))]
        rows = [{"key": k, "episode": i, "return": 500.0 + i} for k in tdrt["key"] for i in range(50)]
        return CellIndex(pd_concat(cells, tdrt.to_dict("records")), pd_concat(episodes, rows))

    partial = index(["random", "targeted-pgd"])
    found = {c.claim: c for c in claims(partial, load_reported())}
    claim = found["TDRT's best-attack reward ≪ PPO's"]
    assert claim.verdict == "not enough records"
    assert claim.why.endswith("still to run: tdrt: pa-ad, sa-rl, bia-ilfd, bia-ilfo")
    assert found["BIA ≫ random (vs PPO)"].verdict == "holds"  # ppo's row is complete
    only_some = CellIndex(*_synthetic({"random": 950, "bia-ilfd": 1000}, clean_success=1.0))
    for c in claims(only_some, load_reported()):  # BIA-ILfD's 'does not hold' may change with BIA-ILfO's
        if c.claim.endswith("(vs PPO)"):
            assert (
                c.verdict == "not enough records" and "still to run: ppo: targeted-pgd, pa-ad, sa-rl, bia-ilfo" in c.why
            )
    rows = [line for line in grid_aggregates(partial) if line.startswith("| ")]
    assert rows and not any("best attack" in line or "best-attack" in line for line in rows)
    complete = index(list(six))
    (claim,) = [c for c in claims(complete, load_reported()) if c.claim == "TDRT's best-attack reward ≪ PPO's"]
    assert claim.verdict == "holds"
    assert any(line.startswith("| P(PPO's best-attack score > TDRT's) |") for line in grid_aggregates(complete))


def test_a_scenario_page_counts_its_own_records(mw_results, tmp_path):
    """A scenario page names the records it was built from, its scenario's own, so a record added
    to another scenario leaves the page byte for byte as it was (a publish rewrites the pages of
    the rows it changed, and the index)."""
    from harness.reports.leaderboard import write_leaderboard

    results = tmp_path / "results"
    shutil.copytree(mw_results, results)
    n_window_close = len(list((results / "records").glob("*.json")))
    clean = json.loads(next((results / "records").glob("*__clean__*.json")).read_text())

    def add_elsewhere(n: int) -> None:
        record = dict(clean, scenario="metaworld/drawer-close", key=f"{n}" * 64)
        (results / "records" / f"elsewhere-{n}.json").write_text(json.dumps(record))

    add_elsewhere(1)
    write_leaderboard(results, tmp_path / "before", any_protocol=True)
    add_elsewhere(2)  # a second record of the same drawer-close cell: the board keeps one
    write_leaderboard(results, tmp_path / "after", any_protocol=True)
    page = (tmp_path / "before" / "scenario-metaworld-window-close.html").read_text()
    assert f"from {n_window_close} records of metaworld/window-close" in page
    assert page == (tmp_path / "after" / "scenario-metaworld-window-close.html").read_text()
    elsewhere = (tmp_path / "after" / "scenario-metaworld-drawer-close.html").read_text()
    assert "from 1 record of metaworld/drawer-close" in elsewhere and "1 record was left out" in elsewhere
    assert f"from {n_window_close + 1} records (" in (tmp_path / "after" / "index.html").read_text()
