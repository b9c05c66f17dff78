import json
import shutil
from pathlib import Path

import pytest
import torch
from conftest import SMOKE_RUN

from harness.results import load_episodes, load_records, read_record


def _records(results: Path):
    return sorted(results.glob("records/*.json"))


def test_run_writes_valid_records_and_reuses_cache(bench, tmp_path):
    rc, out, err = bench(*SMOKE_RUN)
    assert rc == 0, err
    assert "smoke/point-reach" in out and "random" in out  # the summary table
    files = _records(tmp_path / "results")
    assert len(files) == 2  # clean + random
    records = [read_record(f) for f in files]
    kinds = {r["kind"]: r for r in records}
    attack = kinds["attack"]
    assert attack["attack"] == "random" and attack["access"] == "no-box"
    assert attack["metrics"]["episodes"] == 6 and len(attack["episodes"]) == 6
    assert attack["metrics"]["max_linf"] <= 0.3 + 1e-6 and attack["metrics"]["ball_violations"] == 0
    assert attack["is_standard_protocol"] is False and attack["protocol_deviations"] == {"episodes": 6}
    assert attack["provenance"]["packages"]["stable-baselines3"].startswith("2.9")
    hardware = attack["provenance"]["hardware"]  # what decides how the forward pass rounds
    assert hardware["cpu"] and hardware["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert attack["artifacts"]["victim"] == kinds["clean"]["artifacts"]["victim"]
    assert list((tmp_path / "results" / "runs").glob("*.json"))
    victim = attack["artifacts"]["victim"]  # the machine that timed a build, for the dry run
    built = json.loads((tmp_path / "cache" / victim[:2] / victim / "manifest.json").read_text())["built"]
    assert built["seconds"] > 0 and built["hardware"] == hardware

    rc, _, err = bench(*SMOKE_RUN)
    assert rc == 0 and err.count("reused from cache") == 3 and "0 run, 3 reused" in err
    rc, _, err = bench(*SMOKE_RUN, "--force")
    assert rc == 0 and "3 run, 0 reused" in err

    df = load_records(tmp_path / "results")
    assert set(df["kind"]) == {"attack", "clean"} and len(df) == 2
    assert len(load_episodes(tmp_path / "results")) == 12


def test_same_seed_same_records(bench, tmp_path):
    for name in ("a", "b"):
        rc, _, err = bench(*SMOKE_RUN, cache=tmp_path / f"cache-{name}", results=tmp_path / f"res-{name}")
        assert rc == 0, err
    a = [read_record(f) for f in _records(tmp_path / "res-a")]
    b = [read_record(f) for f in _records(tmp_path / "res-b")]
    assert [r["key"] for r in a] == [r["key"] for r in b]
    for ra, rb in zip(a, b):
        assert ra["episodes"] == rb["episodes"] and ra["metrics"] == rb["metrics"]


def test_dry_run_prints_graph_and_writes_nothing(bench, tmp_path):
    rc, out, _ = bench(*SMOKE_RUN, "--dry-run")
    assert rc == 0
    assert "train_victim" in out and out.count("evaluate") >= 2 and "[to run]" in out
    assert not (tmp_path / "results" / "records").exists()
    assert not any((tmp_path / "cache").rglob("*.zip"))


def test_dry_run_estimates_the_cost_from_what_earlier_runs_measured(bench, tmp_path):
    """Before anything ran there is nothing to estimate from; after a run, the same plan for a new
    seed is costed from that run's wall times (its trainings' and evaluations')."""
    rc, out, _ = bench(*SMOKE_RUN, "--dry-run", "--zoo", "none")
    assert rc == 0 and "no measurement" in out and "train_victim ppo smoke ×1" in out
    assert bench(*SMOKE_RUN)[0] == 0
    rc, out, _ = bench(*SMOKE_RUN, "--dry-run")
    assert rc == 0 and "nothing to compute" in out
    rc, out, _ = bench(*SMOKE_RUN, "--dry-run", "--seeds", "1")
    assert rc == 0 and "no measurement" not in out, out
    line = next(x for x in out.splitlines() if x.strip().startswith("train_victim"))
    assert float(line.split()[-2]) > 0  # CPU time from the measured training
    assert "total" in out and "wall" in out


def test_no_adversary_is_fitted_against_a_row_no_verdict_uses(bench, tmp_path):
    """Records that show the victim failing its own task keep a later run from fitting adversaries
    against it (hours that no verdict would use); --all-rows fits them anyway; the smoke budget is
    never pruned."""
    assert bench("run", "--suite", "smoke", "--budget", "smoke", "--attacks", "random", "--no-progress")[0] == 0
    for path in (tmp_path / "results" / "records").glob("*.json"):  # the same row, as if at the quick budget
        record = json.loads(path.read_text())
        record["budget"] = "quick"
        if record["kind"] == "clean":
            record["metrics"]["asr"] = 0.1
        path.write_text(json.dumps(record))
    learned = ("--suite", "smoke", "--defense", "ppo", "--attacks", "random,sa-rl", "--dry-run")
    rc, out, err = bench("run", *learned, "--budget", "quick")
    assert rc == 0 and "fit sa-rl" not in out and "evaluate random" in out
    assert "not fitting 1 adversary" in err and "smoke/point-reach ppo (seed 0): victim not competent" in err
    rc, out, err = bench("run", *learned, "--budget", "quick", "--all-rows")
    assert rc == 0 and "fit sa-rl" in out and "not fitting" not in err
    rc, out, err = bench("run", *learned, "--budget", "smoke")
    assert rc == 0 and "fit sa-rl" in out and "not fitting" not in err


@pytest.mark.filterwarnings("error::FutureWarning")  # records without an asr beside published/'s with one
def test_no_adversary_is_fitted_against_a_mujoco_victim_below_the_do_nothing_floor(bench, tmp_path):
    """Without a success flag a run judges the victim by its episodes against the do-nothing
    policy's returns (the records of a smoke row, relabelled as a quick Hopper row whose victim
    falls at once: return 10 where standing still earns ~142)."""
    assert bench("run", "--suite", "smoke", "--budget", "smoke", "--attacks", "random", "--no-progress")[0] == 0
    for path in (tmp_path / "results" / "records").glob("*.json"):
        record = json.loads(path.read_text())
        record.update(budget="quick", scenario="mujoco/hopper-negated")
        record["metrics"]["asr"] = None
        if record["kind"] == "clean":
            record["metrics"]["reward_mean"] = 10.0
            for e in record["episodes"]:
                e.update({"return": 10.0, "success": None})
        path.write_text(json.dumps(record))
    learned = ("--scenarios", "mujoco/hopper-negated", "--defense", "ppo", "--attacks", "random,sa-rl", "--dry-run")
    rc, out, err = bench("run", *learned, "--budget", "quick")
    assert rc == 0 and "fit sa-rl" not in out and "evaluate random" in out
    assert "mujoco/hopper-negated ppo (seed 0): victim not competent (success 0.00" in err
    assert "do-nothing" in err


def test_several_results_folders_load_as_one_grid(bench, tmp_path):
    """Every folder's cells and episodes, a folder without records left out, an all-empty column
    of one folder (MuJoCo's asr) kept beside the other's values."""
    from harness.results import load_folders

    assert bench(*SMOKE_RUN)[0] == 0
    other = tmp_path / "other"
    shutil.copytree(tmp_path / "results" / "records", other / "records")
    for path in (other / "records").glob("*.json"):
        record = json.loads(path.read_text())
        record.update(scenario="mujoco/hopper-negated")
        record["metrics"]["asr"] = None
        path.write_text(json.dumps(record))
    cells, episodes = load_folders([tmp_path / "results", tmp_path / "nothing-here", other])
    assert len(cells) == 4 and len(episodes) == 24
    assert cells.groupby("scenario")["asr"].count().to_dict() == {"mujoco/hopper-negated": 0, "smoke/point-reach": 2}
    assert list(cells.columns) == list(load_records(other).columns)
    empty, none = load_folders([tmp_path / "nothing-here"])
    assert empty.empty and none.empty


def test_a_training_whose_cells_are_recorded_is_not_repeated(bench, tmp_path):
    """Records from another machine (or an adversary the zoo does not ship): the run evaluates
    what is not recorded and trains only what that needs; --artifacts trains the rest too."""
    learned = ("run", "--suite", "smoke", "--budget", "smoke", "--defense", "ppo", "--reference", "none",
               "--no-progress")  # fmt: skip
    assert bench(*learned, "--attacks", "sa-rl")[0] == 0
    (record,) = [p for p in _records(tmp_path / "results") if read_record(p)["kind"] == "attack"]
    adversary = read_record(record)["adversary"]["key"]
    from harness.pipeline.store import ArtifactStore

    shutil.rmtree(ArtifactStore(tmp_path / "cache").path(adversary))  # this cache never had it
    rc, out, err = bench(*learned, "--attacks", "sa-rl,random", "--dry-run")
    assert rc == 0 and "fit sa-rl" not in out and "evaluate random against ppo" in out, out
    assert "not computing 1 job(s) that no cell left to evaluate needs: fit sa-rl adversary" in err, err
    rc, out, err = bench(*learned, "--attacks", "sa-rl,random")
    assert rc == 0 and "1 run, 3 reused" in err, err  # random's cell; the victim, clean and sa-rl cells reused
    assert not ArtifactStore(tmp_path / "cache").has(adversary)
    rc, _, err = bench(*learned, "--attacks", "sa-rl", "--artifacts")
    assert rc == 0 and ArtifactStore(tmp_path / "cache").has(adversary) and "not computing" not in err, err


def test_corrupted_artifact_is_detected_and_recomputed(bench, tmp_path):
    assert bench(*SMOKE_RUN)[0] == 0
    (model,) = (tmp_path / "cache").rglob("model.zip")
    model.write_bytes(b"garbage")
    rc, _, err = bench(*SMOKE_RUN, "--artifacts")  # its cells are recorded: only asked for, it is rebuilt
    assert rc == 0 and "1 run, 2 reused" in err
    assert "does not match its hash" in err
    (model,) = (tmp_path / "cache").rglob("model.zip")
    assert model.read_bytes() != b"garbage"


def test_half_written_record_is_not_trusted(bench, tmp_path):
    assert bench(*SMOKE_RUN)[0] == 0
    (clean,) = [f for f in _records(tmp_path / "results") if "__clean__" in f.name]
    clean.write_text(clean.read_text()[:100])
    rc, _, err = bench(*SMOKE_RUN)
    assert rc == 0 and "1 run, 2 reused" in err
    assert json.loads(clean.read_text())["kind"] == "clean"


def test_failed_build_leaves_no_artifact(tmp_path):
    from harness.pipeline.store import ArtifactStore

    store = ArtifactStore(tmp_path)

    def crash(out: Path):
        (out / "model.zip").write_bytes(b"half")
        raise RuntimeError("killed mid-training")

    with pytest.raises(RuntimeError):
        store.build("ab" * 32, crash, meta={})
    assert not store.has("ab" * 32)
    assert not list(tmp_path.rglob("model.zip"))


def test_cache_keys_depend_only_on_the_budget_that_matters(monkeypatch):
    import dataclasses

    import harness.pipeline.jobs as specs
    from harness.configs import load_budget
    from harness.pipeline.plan import RunRequest, plan

    request = RunRequest((("ppo", {}),), (("sa-rl", {}), ("targeted-pgd", {})), ("smoke/point-reach",), "smoke")
    before = {j.kind: j.key for j in plan(request)}

    def more_adversary_steps(name, family):
        b = load_budget(name, family)
        return dataclasses.replace(b, adversary_steps=b.adversary_steps * 2)

    monkeypatch.setattr(specs, "load_budget", more_adversary_steps)
    after = {j.kind: j.key for j in plan(request)}
    assert before["train_victim"] == after["train_victim"] and before["train_target"] == after["train_target"]
    assert before["fit_adversary"] != after["fit_adversary"]


def test_a_hand_edited_record_is_not_a_result(bench, tmp_path):
    assert bench(*SMOKE_RUN)[0] == 0
    (attack,) = [f for f in _records(tmp_path / "results") if "__random__" in f.name]
    record = json.loads(attack.read_text())
    record["metrics"]["reward_mean"] = -999.0
    attack.write_text(json.dumps(record))
    df = load_records(tmp_path / "results")
    assert -999.0 not in set(df["reward_mean"]) and set(df["kind"]) == {"clean"}  # skipped, with a warning
    rc, _, err = bench(*SMOKE_RUN)
    assert rc == 0 and "do not match its episodes" in err and "1 run, 2 reused" in err  # re-evaluated


def test_the_undefended_reference_row_is_added_by_default(bench):
    args = ("run", "--defense", "tdrt", "--attacks", "random", "--suite", "smoke", "--budget", "smoke", "--dry-run")
    rc, out, _ = bench(*args)
    assert rc == 0 and "train ppo victim" in out and "evaluate random against ppo" in out
    rc, out, _ = bench(*args, "--reference", "none")
    assert rc == 0 and "ppo" not in out.replace("tdrt", "")
    rc, _, err = bench(*args, "--reference", "pop")
    assert rc == 2 and "Did you mean 'ppo'?" in err


def test_a_fresh_clone_costs_evaluations_from_the_published_records(bench):
    """With nothing in the cache, results or zoo, the published grid's records still measure the
    evaluations (the tests run from the checkout, where published/ is)."""
    assert any(Path("published/records").glob("*__*.json"))
    rc, out, _ = bench("run", "--defense", "ppo", "--attacks", "random", "--scenarios", "metaworld/window-close",
                       "--dry-run", "--zoo", "none")  # fmt: skip
    assert rc == 0 and "published/" in out
    unmeasured = next(line for line in out.splitlines() if "no measurement" in line)
    assert "train_victim ppo metaworld" in unmeasured and "evaluate random metaworld" not in unmeasured
