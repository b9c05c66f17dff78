"""The published grid: committed records, pages generated from them, and the check that keeps them true."""

import json
import shutil

import pytest

from harness.cli import main
from harness.core.limits import ZOO_LIMIT_BYTES


@pytest.fixture()
def checkout(tmp_path, monkeypatch, capsys):
    """A folder laid out as the checkout: published/records from a real protocol-v1 smoke run."""
    args = [
        "--defense",
        "ppo",
        "--attacks",
        "random",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--no-progress",
        "--cache",
        str(tmp_path / "cache"),
        "--results",
        str(tmp_path / "published"),
        "--zoo",
        "none",
    ]
    assert main(["run", *args]) == 0
    shutil.rmtree(tmp_path / "published" / "runs")
    (tmp_path / "grid.toml").write_text(GRID)
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    return tmp_path


GRID = """
[[part]]
name = "smoke, two attacks"
run = "--defense ppo --reference none --attacks random,targeted-pgd --suite smoke"
"""
"""The grid COST.md prices the rest of (the paper's would plan a thousand jobs at every publish)."""


def _publish(capsys, *args):
    rc = main(["publish", *args, "--grid", "grid.toml"])
    out, err = capsys.readouterr()
    return rc, out, err


def test_publish_generates_the_pages_and_check_finds_them_fresh(checkout, capsys):
    rc, out, err = _publish(capsys)
    assert rc == 0, err
    assert (checkout / "leaderboard" / "index.html").is_file()
    assert (checkout / "tables" / "generated" / "REPRODUCTION.md").is_file()
    assert "smoke/point-reach" in (checkout / "tables" / "generated" / "REPRODUCTION.md").read_text()
    cost = (checkout / "tables" / "generated" / "COST.md").read_text()  # no zoo here: only evaluations timed
    evaluations = len(list((checkout / "published" / "records").glob("*.json")))
    assert f"| evaluations (records) | {evaluations} | 0 |" in cost and "| `smoke/point-reach` |" in cost
    assert "| victims | 1 | 1 |" in cost  # named by the records, not in a zoo: no time stored
    # left: targeted PGD's cell and what it needs on a fresh clone: the victim again (no zoo ships it),
    # the target policy, its cell and the unattacked cell; the two trainings are timed nowhere
    left = cost.split("## What is left")[1]
    assert "| smoke, two attacks | `bench run --defense ppo --reference none --attacks random,targeted-pgd " in left
    assert "--suite smoke --budget smoke` | 5 |" in left and "| 2 in smoke |" in left
    rc, out, err = _publish(capsys, "--check")
    assert rc == 0 and "up to date" in out, err


def test_check_fails_on_a_record_whose_artifacts_the_zoo_does_not_list_or_ship(checkout, capsys):
    """With a zoo beside the records, every artifact a record names must be listed in it, and the
    victims, targets and demonstrations shipped: the check names the record and the artifact."""
    (checkout / "zoo").mkdir()
    (checkout / "zoo" / "manifest.json").write_text('{"format": 1, "artifacts": []}')
    assert _publish(capsys)[0] == 0
    rc, _, err = _publish(capsys, "--check")
    assert rc == 1 and "its victim" in err and "is not in zoo/manifest.json (bench zoo add)" in err
    add = ["zoo", "add", "--defense", "ppo", "--attacks", "random", "--suite", "smoke", "--budget", "smoke"]
    assert main([*add, "--cache", "cache", "--zoo-dir", "zoo"]) == 0
    assert _publish(capsys)[0] == 0  # COST.md now times the victim from the zoo
    rc, _, err = _publish(capsys, "--check")
    assert rc == 0, err
    assert main(["zoo", "pack", "--zoo-dir", "zoo", "--limit-mb", "0.001"]) == 0  # nothing fits: listed only
    rc, _, err = _publish(capsys, "--check")
    assert rc == 1 and "its victim" in err and "is listed but not shipped in zoo" in err
    # an artifact larger than the zoo's free room may stay listed (a 16x16 RGB victim): pack kept its size
    manifest = json.loads((checkout / "zoo" / "manifest.json").read_text())
    assert all(e["bytes"] > 0 for e in manifest["artifacts"] if e.get("shipped") is False)
    for e in manifest["artifacts"]:
        e["bytes"] = ZOO_LIMIT_BYTES + 1
    (checkout / "zoo" / "manifest.json").write_text(json.dumps(manifest))
    assert _publish(capsys)[0] == 0  # COST.md: what is left now has the victim to train again
    rc, _, err = _publish(capsys, "--check")
    assert rc == 0, err


def test_check_names_a_stale_page_a_missing_one_and_an_extra_one(checkout, capsys):
    assert _publish(capsys)[0] == 0
    (checkout / "leaderboard" / "index.html").write_text("edited by hand")
    (checkout / "tables" / "generated" / "asr.tex").unlink()
    (checkout / "leaderboard" / "notes.html").write_text("not generated")
    rc, _, err = _publish(capsys, "--check")
    assert rc == 1
    assert "leaderboard/index.html: out of date" in err
    assert "tables/generated/asr.tex: missing" in err
    assert "leaderboard/notes.html: not generated from the records" in err
    assert _publish(capsys)[0] == 0 and _publish(capsys, "--check")[0] == 0  # regenerated whole


def test_a_changed_record_makes_its_pages_stale_and_a_bad_record_fails_the_check(checkout, capsys):
    assert _publish(capsys)[0] == 0
    records = sorted((checkout / "published" / "records").glob("*.json"))
    attack = next(p for p in records if "__random__" in p.name)
    record = json.loads(attack.read_text())
    record["episodes"] = record["episodes"][:-1]  # fewer episodes: its metrics no longer match
    attack.write_text(json.dumps(record))
    rc, _, err = _publish(capsys, "--check")
    assert rc == 1 and attack.name in err and "do not match its episodes" in err
    rc, _, err = _publish(capsys)
    assert rc == 1 and "nothing generated" in err


def test_a_row_whose_cells_name_two_victims_fails_the_check(checkout, capsys):
    """A retrained victim's new cells published beside its predecessor's old ones would read as one
    row: the check names the row and both victims."""
    assert _publish(capsys)[0] == 0
    records = sorted((checkout / "published" / "records").glob("*.json"))
    attack = next(p for p in records if "__random__" in p.name)
    record = json.loads(attack.read_text())
    old_victim = "f" * 64
    assert record["artifacts"]["victim"] != old_victim
    record["artifacts"]["victim"] = old_victim
    attack.write_text(json.dumps(record))
    rc, _, err = _publish(capsys, "--check")
    assert rc == 1 and "victim smoke/point-reach ppo (seed 0): its records name 2 different victims" in err
    assert f"ffffffffffff in {attack.name}" in err


def test_add_brings_in_newer_cells_and_drops_those_of_a_retrained_victim(checkout, capsys):
    """`bench publish --add results`: cells new to the grid are added and a newer record of a
    published cell replaces it; once a results folder's clean cell names another victim (a
    retrained one), the published cells of the old victim leave, and the check stays clean."""
    assert _publish(capsys)[0] == 0
    run = ["run", "--defense", "ppo", "--attacks", "random,targeted-pgd", "--suite", "smoke", "--budget", "smoke"]
    run += [
        "--no-progress",
        "--cache",
        str(checkout / "cache"),
        "--results",
        str(checkout / "results"),
        "--zoo",
        "none",
    ]
    assert main(run) == 0
    published = checkout / "published" / "records"
    before = {p.name for p in published.glob("*.json")}
    rc, _, err = _publish(capsys, "--add", "results")
    assert rc == 0, err
    after = {p.name for p in published.glob("*.json")}
    new = {n.split("__")[2] for n in after - before}
    assert new == {"targeted-pgd", "unattacked", "target"} and before <= after  # a targeted attack needs a target
    assert "3 cell(s) added, 2 replaced by a newer record, 0 of an older victim or target removed" in err
    assert _publish(capsys, "--check")[0] == 0  # the pages were regenerated with the new cell

    clean = next((checkout / "results" / "records").glob("*__ppo__clean__*.json"))
    record = json.loads(clean.read_text())
    record["artifacts"]["victim"], record["created"] = "e" * 64, "2999-01-01T00:00:00+00:00"
    clean.write_text(json.dumps(record))
    rc, _, err = _publish(capsys, "--add", "results")
    assert rc == 0, err
    attacks = [p for p in published.glob("*.json") if "__ppo__random__" in p.name or "__ppo__targeted-pgd__" in p.name]
    assert not attacks and "of an older victim or target removed" in err  # they measured the old victim
    assert json.loads(next(published.glob("*__ppo__clean__*.json")).read_text())["artifacts"]["victim"] == "e" * 64
    assert _publish(capsys, "--check")[0] == 0

    rc, _, err = _publish(capsys, "--add", "results", "--check")
    assert rc == 2 and err.count("\n") == 1 and "--add" in err and "--check" in err


def test_a_grid_file_that_is_not_one_is_refused_in_one_line(checkout, capsys):
    (checkout / "bad.toml").write_text('[[part]]\nname = "no run"\n')
    for grid in ("bad.toml", "missing.toml"):
        rc = main(["publish", "--grid", grid])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and grid in err and "not a grid file" in err
    assert not (checkout / "tables").exists()  # nothing generated


def test_a_grid_part_naming_a_plugin_this_checkout_lacks_is_shown_not_planned(checkout, capsys):
    """The paper's grid names the example submission; a checkout without a plugin a part names
    still publishes, and the page says which part it could not plan and why."""
    part = '\n[[part]]\nname = "elsewhere"\nrun = "--defense ppo --attacks not-here"\n'
    (checkout / "grid2.toml").write_text(GRID + part)
    assert main(["publish", "--grid", "grid2.toml"]) == 0
    left = (checkout / "tables" / "generated" / "COST.md").read_text().split("## What is left")[1]
    assert "| elsewhere | `bench run --defense ppo --attacks not-here --budget smoke` | not planned here: " in left
    assert "unknown attack 'not-here'" in left and "| smoke, two attacks |" in left


def test_a_grid_part_with_all_rows_prices_the_fits_against_rows_no_verdict_uses(checkout):
    """Records that show the victim failing its own task keep a part's adversary fits off COST.md, as
    they keep them out of `bench run`; the same part with --all-rows prices them."""
    from harness.cli.grid import grid_left

    for path in (checkout / "published" / "records").glob("*.json"):  # the same row, as if at the quick budget
        record = json.loads(path.read_text())
        record["budget"] = "quick"
        if record["kind"] == "clean":
            for episode in record["episodes"]:
                episode["success"] = False
            record["metrics"]["asr"] = 0.0
        path.write_text(json.dumps(record))
    run = "--defense ppo --reference none --attacks random,sa-rl --suite smoke"
    parts = f'[[part]]\nname = "pruned"\nrun = "{run}"\n\n[[part]]\nname = "every row"\nrun = "{run} --all-rows"\n'
    (checkout / "grid3.toml").write_text(parts)
    pruned, every = grid_left(checkout / "published", checkout / "zoo", checkout / "grid3.toml")
    assert pruned["command"].endswith("--budget quick") and every["command"].endswith("--all-rows --budget quick")
    assert pruned["jobs"] >= 1 and every["jobs"] == pruned["jobs"] + 2  # the SA-RL fit and its cell
