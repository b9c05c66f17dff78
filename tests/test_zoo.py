"""The zoo: committed artifacts seeded into the cache by key, checksummed, never used when wrong."""

import json
import time
import zipfile
from pathlib import Path

import pytest

from harness.results import iter_records

ROOT = Path(__file__).resolve().parents[1]

RUN = ("--defense", "ppo", "--attacks", "random,sa-rl", "--suite", "smoke", "--budget", "smoke")


def _returns(results):
    return {r["key"]: [e["return"] for e in r["episodes"]] for r in iter_records(results)}


def test_zoo_round_trip_seeds_a_fresh_cache_with_identical_results(bench, tmp_path):
    zoo = tmp_path / "zoo"
    assert bench("run", *RUN, "--episodes", "3", "--no-progress", "--zoo", "none")[0] == 0
    rc, out, err = bench(
        "zoo", "add", *RUN, "--episodes", "3", "--cache", str(tmp_path / "cache"), "--zoo-dir", str(zoo), "--dry-run"
    )
    assert rc == 0 and out.count("would add") == 2 and not zoo.exists()  # --dry-run writes nothing
    rc, out, err = bench(
        "zoo", "add", *RUN, "--episodes", "3", "--cache", str(tmp_path / "cache"), "--zoo-dir", str(zoo)
    )
    assert rc == 0, err
    assert out.count("added") == 2  # the victim and the sa-rl adversary
    manifest = json.loads((zoo / "manifest.json").read_text())
    assert all(
        e["command"].startswith("bench run --defense ppo") and len(e["files"]) >= 2 for e in manifest["artifacts"]
    )
    assert all(e["seconds"] > 0 for e in manifest["artifacts"])  # its job's wall time, for --dry-run
    models = [zipfile.ZipFile(m) for m in zoo.glob("*/*.zip")]
    assert models and all(i.compress_type == zipfile.ZIP_DEFLATED for z in models for i in z.infolist())
    time.sleep(2.1)  # past the zip format's two-second resolution: a second export is dated otherwise
    again = tmp_path / "zoo-again"  # exported a second time, a model is the same bytes (no zip dates)
    assert (
        bench("zoo", "add", *RUN, "--episodes", "3", "--cache", str(tmp_path / "cache"), "--zoo-dir", str(again))[0]
        == 0
    )
    assert {e["key"]: e["files"] for e in json.loads((again / "manifest.json").read_text())["artifacts"]} == {
        e["key"]: e["files"] for e in manifest["artifacts"]
    }
    rc, out, _ = bench("zoo", "verify", "--zoo-dir", str(zoo))
    assert rc == 0 and "2 artifacts" in out
    # a second run's export keeps what the zoo holds: its files and the command that built it
    before = (zoo / "manifest.json").read_text()
    rc, out, err = bench(
        "zoo",
        "add",
        "--defense",
        "ppo",
        "--attacks",
        "random,sa-rl,pa-ad",
        *RUN[4:],
        "--episodes",
        "3",
        "--cache",
        str(tmp_path / "cache"),
        "--zoo-dir",
        str(zoo),
    )
    assert rc == 0, err
    assert out.count("kept") == 2 and (zoo / "manifest.json").read_text() == before

    rc, _, err = bench(
        "run",
        *RUN,
        "--episodes",
        "3",
        "--no-progress",
        "--zoo",
        str(zoo),
        cache=tmp_path / "fresh",
        results=tmp_path / "fresh-results",
    )
    assert rc == 0, err
    assert err.count("from the zoo (key") == 2 and "2 from the zoo" in err
    assert _returns(tmp_path / "fresh-results") == _returns(
        tmp_path / "results"
    )  # the optimiser-less model acts the same
    attack = next(r for r in iter_records(tmp_path / "fresh-results") if r["attack"] == "sa-rl")
    assert set(attack["artifacts_from_zoo"]) == {attack["artifacts"]["victim"], attack["artifacts"]["adversary"]}


def test_a_wrong_checksum_is_refused_and_the_artifact_retrained(bench, tmp_path):
    zoo = tmp_path / "zoo"
    assert bench("run", *RUN, "--attacks", "random", "--episodes", "2", "--no-progress", "--zoo", "none")[0] == 0
    assert (
        bench(
            "zoo",
            "add",
            *RUN[:2],
            "--attacks",
            "random",
            *RUN[4:],
            "--cache",
            str(tmp_path / "cache"),
            "--zoo-dir",
            str(zoo),
        )[0]
        == 0
    )
    (model,) = zoo.rglob("model.zip")
    model.write_bytes(model.read_bytes()[:-10] + b"tampered!!")
    rc, _, err = bench("zoo", "verify", "--zoo-dir", str(zoo))
    assert rc == 2 and "model.zip does not match its sha256" in err and "rebuild it with: bench run" in err
    rc, _, err = bench(
        "run",
        *RUN[:2],
        "--attacks",
        "random",
        *RUN[4:],
        "--episodes",
        "2",
        "--no-progress",
        "--zoo",
        str(zoo),
        cache=tmp_path / "fresh",
        results=tmp_path / "fresh-results",
    )
    assert rc == 0 and "not used, the artifact will be retrained" in err and "from the zoo" not in err


def test_the_projects_zoo_is_intact(bench):
    rc, out, err = bench("zoo", "verify")
    assert rc == 0, err


def test_prune_drops_what_its_own_command_no_longer_plans(bench, tmp_path):
    import json
    import shutil

    from harness.pipeline.zoo import ZOO_DIR, Zoo

    zoo_dir = tmp_path / "zoo"
    shutil.copytree(ZOO_DIR, zoo_dir)
    manifest = json.loads((zoo_dir / "manifest.json").read_text())
    live = [e for e in manifest["artifacts"] if e["job"] == "train_victim"][0]
    stale = {**live, "key": "00" * 32, "label": "an adversary of a recipe that changed"}
    (zoo_dir / stale["key"]).mkdir()
    manifest["artifacts"].append(stale)
    (zoo_dir / "manifest.json").write_text(json.dumps(manifest))
    rc, out, _ = bench("zoo", "prune", "--zoo-dir", str(zoo_dir), "--dry-run")
    assert rc == 0 and "would remove 000000000000" in out and stale["key"] in Zoo(zoo_dir).entries()
    rc, out, _ = bench("zoo", "prune", "--zoo-dir", str(zoo_dir))
    entries = Zoo(zoo_dir).entries()
    assert rc == 0 and stale["key"] not in entries and live["key"] in entries and not (zoo_dir / stale["key"]).exists()


def test_zoo_add_takes_the_runs_selection_and_records_it_in_the_rebuild_command(bench, tmp_path):
    """`bench zoo add` accepts what `bench run` selected cells with (--reference, --attack-set,
    --defense-set), exports what that run trained, and its rebuild command (with --episodes, which enters
    every key of the run) plans the same keys, so `bench zoo prune` keeps them."""
    from harness.cli.zoo import planned_keys
    from harness.pipeline.zoo import Zoo

    zoo = tmp_path / "zoo"
    run = (
        "--defense",
        "tdrt",
        "--reference",
        "none",
        "--attacks",
        "sa-rl",
        "--attack-set",
        "adversary_steps=1024",
        *RUN[4:],
    )
    run += ("--episodes", "2")
    assert bench("run", *run, "--no-progress", "--zoo", "none")[0] == 0
    rc, out, err = bench("zoo", "add", *run, "--cache", str(tmp_path / "cache"), "--zoo-dir", str(zoo))
    assert rc == 0, err
    assert out.count("added") == 2 and "against ppo" not in out  # the tdrt victim and its 1,024-step adversary
    entries = Zoo(zoo).entries()
    (command,) = {e["command"] for e in entries.values()}
    assert "--reference none" in command and "--attack-set=adversary_steps=1024" in command
    assert set(entries) <= planned_keys(command)  # so `bench zoo prune` keeps them
    rc, out, _ = bench("zoo", "prune", "--zoo-dir", str(zoo), "--dry-run")
    assert rc == 0 and "would remove" not in out


def test_zoo_add_names_the_run_that_trains_what_the_cache_lacks(bench, tmp_path):
    """What `bench zoo add` cannot export it names, with the `bench run` that trains it: the run plans
    every training the selection names, as zoo add does, whatever the records say of its rows."""
    rc, _, err = bench("zoo", "add", *RUN, "--cache", str(tmp_path / "empty"), "--zoo-dir", str(tmp_path / "zoo"))
    assert rc == 0 and not (tmp_path / "zoo" / "manifest.json").exists(), err
    line = next(x for x in err.splitlines() if "skipped (not in the cache): fit sa-rl adversary" in x)
    command = line.split("; run: ")[1]
    assert command.startswith("bench run --defense ppo") and command.endswith(" --artifacts --all-rows")
    rc, out, _ = bench(*command.split()[1:], "--dry-run")
    assert rc == 0 and "fit sa-rl adversary against ppo" in out


def test_pack_ships_victims_first_and_lists_the_rest_for_zoo_build(bench, tmp_path):
    """Within the size limit the victim ships and the adversary is listed but not shipped: zoo list says
    so, verify passes, a run seeds the victim from the zoo and trains the adversary, and a second
    `zoo add` leaves the manifest as pack left it unless told --reship."""
    from harness.pipeline.zoo import Zoo

    zoo = tmp_path / "zoo"
    assert bench("run", *RUN, "--episodes", "3", "--no-progress", "--zoo", "none")[0] == 0
    assert (
        bench("zoo", "add", *RUN, "--episodes", "3", "--cache", str(tmp_path / "cache"), "--zoo-dir", str(zoo))[0] == 0
    )
    entries = json.loads((zoo / "manifest.json").read_text())["artifacts"]
    victim = next(e for e in entries if e["job"] == "train_victim")
    victim_bytes = sum((zoo / victim["key"] / n).stat().st_size for n in victim["files"])
    limit_mb = (victim_bytes + (zoo / "manifest.json").stat().st_size) * 1.01 / 2**20  # the manifest counts too
    rc, out, err = bench("zoo", "pack", "--zoo-dir", str(zoo), "--limit-mb", str(limit_mb))
    assert rc == 0 and "no longer shipped" in out and "fit sa-rl adversary" in out, err
    assert sum(f.stat().st_size for f in zoo.rglob("*") if f.is_file()) <= limit_mb * 2**20  # the whole folder fits
    rc, out, err = bench("zoo", "list", "--zoo-dir", str(zoo))
    assert "listed, not shipped" in out and "1 listed but not shipped" in err
    assert bench("zoo", "verify", "--zoo-dir", str(zoo))[0] == 0
    rc, _, err = bench(
        "run",
        *RUN,
        "--episodes",
        "3",
        "--no-progress",
        "--zoo",
        str(zoo),
        cache=tmp_path / "fresh",
        results=tmp_path / "fresh-results",
    )
    assert rc == 0 and "1 from the zoo" in err, err
    # a second `zoo add` keeps the listed-only adversary as pack left it; --reship exports it again
    add = ("zoo", "add", *RUN, "--episodes", "3", "--cache", str(tmp_path / "cache"), "--zoo-dir", str(zoo))
    manifest = (zoo / "manifest.json").read_bytes()
    rc, out, err = bench(*add)
    assert rc == 0 and "listed, not shipped; --reship" in out and "0 artifacts added" in err, err
    assert (zoo / "manifest.json").read_bytes() == manifest
    rc, out, err = bench(*add, "--reship")
    assert rc == 0 and "1 artifacts added" in err and "added" in out and "fit sa-rl adversary" in out, err
    assert len(Zoo(zoo).shipped()) == len(entries) and not Zoo(zoo).verify_all()


def test_pack_ships_the_most_non_default_adversaries_that_fit(tmp_path):
    """Past the victims and the default scenario's adversaries, the smaller artifacts ship first: a
    large adversary whose label sorts first does not crowd out two small ones."""
    from harness.pipeline.zoo import Zoo, file_sha256, pack

    zoo = Zoo(tmp_path / "zoo")
    entries = {}
    for key, label, job, size in [
        ("a" * 64, "train ppo victim on metaworld/door-lock (seed 0)", "train_victim", 1000),
        ("b" * 64, "fit bia-ilfd adversary against ppo on metaworld/window-close (seed 0)", "fit_adversary", 1000),
        ("c" * 64, "fit bia-ilfd adversary against ppo on minigrid/empty-8x8-rgb (seed 0)", "fit_adversary", 5000),
        ("d" * 64, "fit pa-ad adversary against ppo on mujoco/hopper-negated (seed 0)", "fit_adversary", 2000),
        ("e" * 64, "fit sa-rl adversary against tdrt on mujoco/hopper-negated (seed 0)", "fit_adversary", 2000),
    ]:
        (zoo.root / key).mkdir(parents=True)
        (zoo.root / key / "model.zip").write_bytes(b"x" * size)
        files = {"model.zip": file_sha256(zoo.root / key / "model.zip")}
        entries[key] = {"key": key, "label": label, "job": job, "files": files, "meta": {"budget": "quick"}}
    zoo._write(entries)
    limit = zoo.size_bytes() - 4000 + 100  # room for the 5,000-byte adversary or both 2,000-byte ones
    dropped = pack(zoo, limit, "metaworld/window-close")
    assert [e["key"] for e in dropped] == ["c" * 64]
    assert set(zoo.shipped()) == set(entries) - {"c" * 64} and zoo.size_bytes() <= limit
    assert not zoo.verify_all()


def test_pack_ships_the_default_jobs_adversaries_before_the_default_scenarios_others(tmp_path):
    """Among the default scenario's adversaries, those the default job plans ship first, so that a
    full zoo still runs the README's main job without training: here the seed-1 adversary, whose
    label sorts first, is the one dropped."""
    from harness.pipeline.zoo import Zoo, file_sha256, pack

    zoo = Zoo(tmp_path / "zoo")
    entries = {}
    for key, label in [
        ("a" * 64, "fit bia-ilfd adversary against ppo on metaworld/window-close (seed 1)"),
        ("b" * 64, "fit sa-rl adversary against tdrt on metaworld/window-close (seed 0)"),
    ]:
        (zoo.root / key).mkdir(parents=True)
        (zoo.root / key / "model.zip").write_bytes(b"x" * 1000)
        files = {"model.zip": file_sha256(zoo.root / key / "model.zip")}
        entries[key] = {"key": key, "label": label, "job": "fit_adversary", "files": files, "meta": {"budget": "quick"}}
    zoo._write(entries)
    limit = zoo.size_bytes() - 1000 + 100  # room for one of the two
    assert [e["key"] for e in pack(zoo, limit, "metaworld/window-close", dry_run=True)] == ["b" * 64]
    assert [e["key"] for e in pack(zoo, limit, "metaworld/window-close", default_job={"b" * 64})] == ["a" * 64]
    assert set(zoo.shipped()) == {"b" * 64}


def test_default_job_plans_the_shipped_adversaries_of_the_default_scenario():
    """The keys the CLI ranks first are real: of the committed zoo's adversaries, the main job
    plans the default scenario's seed-0 ones against its victim and the reference victim."""
    from harness.cli.zoo import DEFAULT_JOB, planned_keys
    from harness.core import registry
    from harness.pipeline.zoo import Zoo

    keys = planned_keys(DEFAULT_JOB)
    fits = [e for e in Zoo(ROOT / "zoo").entries().values() if e["job"] == "fit_adversary" and e["key"] in keys]
    scenario = registry.suite("default")[0]
    assert all(f" on {scenario} (seed 0)" in e["label"] for e in fits)
    assert {e["label"].split(" against ")[1].split()[0] for e in fits} == {"tdrt", "ppo"}


def test_pack_ships_the_default_jobs_artifacts_then_the_smallest_victims(tmp_path):
    """The default job's artifacts ship before every other victim, and among those the smallest
    first: a victim too large for what is left stays listed, with its size."""
    from harness.pipeline.zoo import Zoo, file_sha256, pack

    zoo = Zoo(tmp_path / "zoo")
    entries = {}
    for key, size in [("a" * 64, 3000), ("b" * 64, 1000), ("c" * 64, 2000)]:
        (zoo.root / key).mkdir(parents=True)
        (zoo.root / key / "model.zip").write_bytes(b"x" * size)
        files = {"model.zip": file_sha256(zoo.root / key / "model.zip")}
        label = f"train ppo victim on metaworld/task-{key[0]} (seed 0)"
        entries[key] = {"key": key, "label": label, "job": "train_victim", "files": files, "meta": {"budget": "quick"}}
    zoo._write(entries)
    limit = zoo.size_bytes() - 2000 + 100  # room for 4,100 of their 6,000 bytes
    dropped = pack(zoo, limit, "metaworld/window-close", default_job={"a" * 64})
    assert [e["key"] for e in dropped] == ["c" * 64] and set(zoo.shipped()) == {"a" * 64, "b" * 64}
    assert zoo.entries()["c" * 64]["bytes"] == 2000


@pytest.mark.slow
def test_zoo_build_rebuilds_an_adversary_against_a_row_no_verdict_uses(bench, tmp_path, monkeypatch):
    """An adversary fitted with --all-rows against a victim that does not do its task is rebuilt by
    `bench zoo build`, although `bench run` (its rebuild command) no longer plans such fits."""
    from harness.pipeline.store import ArtifactStore
    from harness.pipeline.zoo import Zoo

    monkeypatch.chdir(tmp_path)  # the rebuild reads ./results and ./published
    run = ("--defense", "ppo", "--reference", "none", "--attacks", "sa-rl", "--suite", "smoke", "--budget", "quick")
    run += ("--attack-set", "adversary_steps=2048")
    assert bench("run", *run, "--no-progress", "--zoo", "none")[0] == 0
    assert bench("zoo", "add", *run, "--cache", str(tmp_path / "cache"), "--zoo-dir", "zoo")[0] == 0
    for path in (tmp_path / "results" / "records").glob("*__clean__*.json"):  # as if the victim failed its task
        record = json.loads(path.read_text())
        for episode in record["episodes"]:
            episode["success"] = False
        record["metrics"]["asr"] = 0.0
        path.write_text(json.dumps(record))
    rc, out, err = bench("run", *run, "--dry-run", "--cache", str(tmp_path / "empty"))
    assert rc == 0 and "not fitting 1 adversary" in err  # what the rebuild command alone would leave out
    rc, _, err = bench("zoo", "build", "--zoo-dir", "zoo", "--cache", str(tmp_path / "rebuilt"), "--no-progress")
    assert rc == 0, err
    fit = next(e for e in Zoo(tmp_path / "zoo").entries().values() if e["job"] == "fit_adversary")
    assert ArtifactStore(tmp_path / "rebuilt").has(fit["key"])
