"""The zoo: committed artifacts seeded into the cache by key, checksummed, never used when wrong."""

import json

from harness.results import iter_records

RUN = ("--defense", "ppo", "--attacks", "random,sa-rl", "--suite", "smoke", "--budget", "smoke")


def _returns(results):
    return {r["key"]: [e["return"] for e in r["episodes"]] for r in iter_records(results)}


def test_zoo_round_trip_seeds_a_fresh_cache_with_identical_results(bench, tmp_path):
    zoo = tmp_path / "zoo"
    assert bench("run", *RUN, "--episodes", "3", "--no-progress", "--zoo", "none")[0] == 0
    rc, out, err = bench("zoo", "add", *RUN, "--episodes", "3", "--cache", str(tmp_path / "cache"), "--zoo-dir", str(zoo))
    assert rc == 0, err
    assert out.count("added") == 2  # the victim and the sa-rl adversary
    manifest = json.loads((zoo / "manifest.json").read_text())
    assert all(e["command"].startswith("bench run --defense ppo") and len(e["files"]) >= 2
               for e in manifest["artifacts"])
    rc, out, _ = bench("zoo", "verify", "--zoo-dir", str(zoo))
    assert rc == 0 and "2 artifacts" in out

    rc, _, err = bench("run", *RUN, "--episodes", "3", "--no-progress", "--zoo", str(zoo),
                       cache=tmp_path / "fresh", results=tmp_path / "fresh-results")
    assert rc == 0, err
    assert err.count("from the zoo (key") == 2 and "2 from the zoo" in err
    assert _returns(tmp_path / "fresh-results") == _returns(tmp_path / "results")  # the optimiser-less model acts the same
    attack = next(r for r in iter_records(tmp_path / "fresh-results") if r["attack"] == "sa-rl")
    assert set(attack["artifacts_from_zoo"]) == {attack["artifacts"]["victim"], attack["artifacts"]["adversary"]}


def test_a_wrong_checksum_is_refused_and_the_artifact_retrained(bench, tmp_path):
    zoo = tmp_path / "zoo"
    assert bench("run", *RUN, "--attacks", "random", "--episodes", "2", "--no-progress", "--zoo", "none")[0] == 0
    assert bench("zoo", "add", *RUN[:2], "--attacks", "random", *RUN[4:], "--cache", str(tmp_path / "cache"),
                 "--zoo-dir", str(zoo))[0] == 0
    (model,) = zoo.rglob("model.zip")
    model.write_bytes(model.read_bytes()[:-10] + b"tampered!!")
    rc, _, err = bench("zoo", "verify", "--zoo-dir", str(zoo))
    assert rc == 2 and "model.zip does not match its sha256" in err and "rebuild it with: bench run" in err
    rc, _, err = bench("run", *RUN[:2], "--attacks", "random", *RUN[4:], "--episodes", "2", "--no-progress",
                       "--zoo", str(zoo), cache=tmp_path / "fresh", results=tmp_path / "fresh-results")
    assert rc == 0 and "not used, the artifact will be retrained" in err and "from the zoo" not in err


def test_the_projects_zoo_is_intact(bench):
    rc, out, err = bench("zoo", "verify")
    assert rc == 0, err
