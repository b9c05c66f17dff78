"""`bench submission validate|evaluate`: what a careless or hostile submission cannot get past."""

import json
import shutil
import textwrap
from pathlib import Path

import pytest

from harness.core.errors import ConfigError
from harness.pipeline import jail
from harness.pipeline.submissions import validate
from harness.results import iter_records

ROOT = Path(__file__).resolve().parents[1]

ATTACK_TOML = """
id = "{id}"
kind = "attack"
name = "test attack"
authors = ["a tester"]
license = "MIT"
access = "{access}"
knowledge = "none"
entry_point = "plugin.py"
version = "1"
"""

ATTACK_PY = """
import numpy as np
from harness.attacks.base import Attack
from harness.core.registry import register_attack

class A(Attack):
    def perturb(self, s, victim, raw):
{body}

register_attack("{id}", f"{{__name__}}:A", "test", "{access}", "none", source="submissions/{id}")
"""


def submission(
    tmp_path: Path, body: str, id: str = "sub-test", access: str = "no-box", toml: str | None = None
) -> Path:
    folder = tmp_path / "submissions" / id
    folder.mkdir(parents=True)
    (folder / "submission.toml").write_text(toml if toml is not None else ATTACK_TOML.format(id=id, access=access))
    (folder / "plugin.py").write_text(ATTACK_PY.format(id=id, access=access, body=textwrap.indent(body, " " * 8)))
    return folder


def failed(checks) -> dict[str, str]:
    return {c.name: c.detail for c in checks if not c.ok}


@pytest.mark.parametrize(
    "body, check, needle",
    [
        ("s[:, 0] -= 5\nreturn s", "batches", "changed s or raw in place"),
        ("return s + 3 * self.epsilon * np.sign(np.ones_like(s))", "batches", "> ε = 0.3"),
        (
            "return s + np.random.uniform(-self.epsilon, self.epsilon, s.shape).astype(np.float32)",
            "batches",
            "not deterministic",
        ),
        ("return s[:1]", "batches", "returned shape (1, 2), expected (4, 2)"),
        ("return (s > 0).astype(np.int64)", "batches", "expected a float array"),
        ("return s * np.nan", "batches", "NaN or inf"),
        ("victim.act(s)\nreturn s", "access", "declared no-box but"),
        ("raise ZeroDivisionError('a bug')", "batches", "perturb raised ZeroDivisionError: a bug"),
    ],
)
def test_a_submission_that_breaks_the_contract_is_named_and_fails(tmp_path, body, check, needle):
    checks = validate(submission(tmp_path, body))
    assert needle in failed(checks).get(check, ""), [c.line() for c in checks]
    assert "smoke" not in {c.name for c in checks}  # later checks are skipped


def test_a_plugin_that_kills_its_process_cannot_take_the_harness_down(tmp_path):
    folder = submission(tmp_path, "return s")
    (folder / "plugin.py").write_text("import os\nos._exit(3)\n")
    checks = validate(folder)
    assert "the plugin's process exited with 3" in failed(checks)["import"]


def test_an_import_error_is_reported_with_its_file(tmp_path):
    folder = submission(tmp_path, "return s")
    (folder / "plugin.py").write_text("import not_a_module_anywhere\n")
    assert "ModuleNotFoundError" in failed(validate(folder))["import"]


def test_the_metadata_is_schema_checked_field_by_field(tmp_path):
    bad = (
        ATTACK_TOML.format(id="sub-test", access="grey-box").replace('authors = ["a tester"]\n', "")
        + 'paper_url = "not a url"\n'
    )
    detail = failed(validate(submission(tmp_path, "return s", toml=bad)))["metadata"]
    for needle in (
        "'authors' is a required property",
        "access: 'grey-box' is not one of",
        "paper_url: 'not a url' does not match",
    ):
        assert needle in detail, detail


def test_the_registered_plugin_must_be_the_declared_one(tmp_path):
    folder = submission(tmp_path, "return s")
    (folder / "submission.toml").write_text(ATTACK_TOML.format(id="sub-test", access="black-box"))
    assert "registered access 'no-box' (submission.toml: 'black-box')" in failed(validate(folder))["contract"]
    folder = submission(tmp_path, "return s", id="other-test")
    (folder / "submission.toml").write_text(ATTACK_TOML.format(id="renamed-test", access="no-box"))
    assert (
        "declares attack 'renamed-test' but the plugin registered ['other-test']"
        in failed(validate(folder))["contract"]
    )


def test_an_id_that_collides_with_a_built_in_is_refused(tmp_path):
    detail = failed(validate(submission(tmp_path, "return s", id="random")))["import"]
    assert "DuplicateIdError" in detail and "random" in detail


FORGETFUL_DEFENSE = """
from stable_baselines3 import PPO
from harness.core.registry import register_defense
from harness.defenses.ppo import PPODefense
from harness.sb3.victim import Victim


class Forgetful(PPODefense):
    def load_victim(self, folder, protocol):
        model = PPO.load(folder / "model.zip", env=None, device="cpu")
        model.env.num_envs  # the bug of the issue: env=None leaves no env
        return Victim.from_sb3(model, None)


register_defense("forgetful-test", f"{__name__}:Forgetful", "loads without env", source="submissions/forgetful-test")
"""


def test_a_defense_whose_load_breaks_fails_the_smoke_evaluation(tmp_path):
    folder = tmp_path / "submissions" / "forgetful-test"
    folder.mkdir(parents=True)
    (folder / "submission.toml").write_text(
        textwrap.dedent("""
        id = "forgetful-test"
        kind = "defense"
        name = "forgetful"
        authors = ["a tester"]
        license = "MIT"
        entry_point = "plugin.py"
        version = "1"
    """)
    )
    (folder / "plugin.py").write_text(FORGETFUL_DEFENSE)
    detail = failed(validate(folder))["smoke"]
    assert "bench run exited with 1" in detail and "'NoneType' object has no attribute 'num_envs'" in detail


@pytest.mark.slow  # minutes: trains every counterpart at the smoke budget; CI validates the examples (Makefile)
@pytest.mark.parametrize("name", ["mad", "noisy-ppo"])
def test_the_example_submissions_validate_and_evaluate(tmp_path, name, bench, monkeypatch, isolated_registries):
    checks = validate(ROOT / "submissions" / name)
    assert all(c.ok for c in checks), [c.line() for c in checks]
    assert {c.name for c in checks} >= {"metadata", "import", "contract", "smoke"}
    shutil.copytree(ROOT / "submissions" / name, tmp_path / "submissions" / name)
    monkeypatch.chdir(tmp_path)  # the CLI loads submissions/ from the working folder
    rc, _, err = bench(
        "submission",
        "evaluate",
        str(tmp_path / "submissions" / name),
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--results",
        str(tmp_path / "results"),
        "--cache",
        str(tmp_path / "cache"),
        "--no-progress",
    )
    assert rc == 0, err
    records = list(iter_records(tmp_path / "results"))
    mine = [r for r in records if name in (r["attack"], r["defense"])]
    counterparts = {r["defense"] if name == "mad" else r["attack"] for r in mine}
    assert counterparts >= ({"ppo", "sa-ppo", "tdrt"} if name == "mad" else {"random", "targeted-pgd"})
    plugin = mine[0]["attack_plugin" if name == "mad" else "defense_plugin"]
    assert plugin["source"] == f"submissions/{name}" and plugin["version"] == "1" and plugin["code_sha256"]


@pytest.fixture
def isolated_registries(monkeypatch):
    """Submissions loaded by an in-process CLI call stay out of the other tests' registries."""
    import sys

    from harness.core import registry

    for kind in ("attack_registry", "defense_registry"):  # without what earlier in-process runs loaded
        fresh = getattr(registry, kind).copy()
        for id in [i for i, spec in fresh.items() if spec.entry_point.startswith("_bench_submission_")]:
            del fresh[id]
        monkeypatch.setattr(registry, kind, fresh)
    for name in [m for m in sys.modules if m.startswith("_bench_submission_")]:
        monkeypatch.delitem(sys.modules, name)
    yield
    for name in [m for m in sys.modules if m.startswith("_bench_submission_")]:
        del sys.modules[name]


def test_the_leaderboard_shows_a_submissions_name_authors_and_paper(tmp_path, monkeypatch, bench, isolated_registries):
    shutil.copytree(ROOT / "submissions", tmp_path / "submissions")
    monkeypatch.chdir(tmp_path)
    rc, _, err = bench(
        "run",
        "--defense",
        "ppo,noisy-ppo",
        "--attacks",
        "random,mad",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    mad = [r for r in iter_records(tmp_path / "results") if r["attack"] == "mad"]
    assert mad and mad[0]["attack_plugin"]["submission"]["paper_url"] == "https://arxiv.org/abs/2003.08938"
    rc, _, err = bench(
        "leaderboard", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "lb"), "--any-protocol"
    )
    assert rc == 0, err
    html = (tmp_path / "lb" / "index.html").read_text()
    assert '<a href="https://arxiv.org/abs/2003.08938">MAD (maximal action difference)</a> (Huan Zhang' in html
    assert "PPO with observation noise (bench maintainers)" in html


@pytest.mark.parametrize(
    "edit, reason",
    [
        (
            lambda r: (
                r["metrics"].update(episodes=49)
                or r["episodes"].pop()
                and r["metrics"].update(reward_mean=sum(e["return"] for e in r["episodes"]) / 49)
            ),
            "49 episodes, not 50",
        ),
        (lambda r: r.update(epsilon=0.5), "ε = 0.5, not 0.3"),
        (lambda r: r["seeds"].update(eval_episodes=list(range(50))), "not the protocol's seeds"),
        (lambda r: r["protocol"].update(obs_std_floor=1e-9), "its protocol is not v1's"),
        (lambda r: r["provenance"].update(harness_commit=None), "no provenance"),
        (
            lambda r: r.update(attack_plugin={**r["attack_plugin"], "source": "submissions/x", "sandboxed": False}),
            "ran without the jail",
        ),
        (
            lambda r: r.update(
                attack_plugin={
                    **r["attack_plugin"],
                    "source": "submissions/x",
                    "sandboxed": {"boundary": "process", "jail": None},
                }
            ),
            "ran without the jail",
        ),
        (lambda r: r.update(attack_plugin={**r["attack_plugin"], "sandboxed": True}), "ran without the jail"),
    ],
)
def test_the_record_checker_keeps_false_protocol_claims_off_the_leaderboard(tmp_path, caplog, edit, reason, v1_record):
    import json

    from harness.results import load_records

    results = tmp_path / "results"
    shutil.copytree(v1_record, results)
    assert load_records(results)["is_standard_protocol"].all()
    (path,) = (results / "records").glob("*random*.json")
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    df = load_records(results)
    assert not df[df["attack"] == "random"]["is_standard_protocol"].any()
    assert reason in caplog.text and "kept off the leaderboard" in caplog.text


@pytest.fixture(scope="module")
def v1_record(tmp_path_factory):
    """A protocol-v1 results folder (50 episodes of random on the smoke scenario)."""
    from harness.cli import main

    root = tmp_path_factory.mktemp("v1")
    assert (
        main(
            [
                "run",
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
                str(root / "cache"),
                "--results",
                str(root / "results"),
            ]
        )
        == 0
    )
    return root / "results"


def test_records_whose_artifacts_do_not_resolve_are_kept_off_with_the_reason(v1_record, tmp_path, bench):
    import json

    results, cache = tmp_path / "results", tmp_path / "cache"
    shutil.copytree(v1_record, results)
    shutil.copytree(v1_record.parent / "cache", cache)
    out = ("--out", str(tmp_path / "lb"))
    rc, _, err = bench("leaderboard", "--results", str(results), "--cache", str(cache), *out)
    assert rc == 0 and "kept off" not in err  # every artifact resolves
    victim = json.loads(next((results / "records").glob("*random*.json")).read_text())["artifacts"]["victim"]
    model = next((cache / victim[:2] / victim).glob("*.zip"))
    model.write_bytes(model.read_bytes() + b"tampered")
    rc, _, err = bench("tables", "--results", str(results), "--cache", str(cache), "--out", str(tmp_path / "t"))
    assert (
        rc == 0 and f"its victim does not resolve (artifact {victim[:12]}: {model.name} does not match its hash)" in err
    )
    shutil.rmtree(cache / victim[:2] / victim)
    rc, _, err = bench("leaderboard", "--results", str(results), "--cache", str(cache), *out)
    assert f"artifact {victim[:12]} is not in {cache}" in err and "kept off the leaderboard" in err
    rc, _, err = bench("leaderboard", "--results", str(results), "--cache", str(tmp_path / "nowhere"), *out)
    assert rc == 2 and "no cache at" in err


def test_bench_tables_has_a_table_of_every_attack_and_defense_in_the_records(v1_record, tmp_path, bench):
    rc, _, err = bench("tables", "--results", str(v1_record), "--out", str(tmp_path / "tables"))
    assert rc == 0, err
    tex = (tmp_path / "tables" / "all_plugins.tex").read_text()
    assert "smoke/point-reach" in tex and "random" in tex and "ppo" in tex


def test_a_submission_folder_anywhere_validates_and_plans_from_any_folder(tmp_path):
    """`bench submission validate|evaluate PATH` for a folder outside the checkout, run from a third
    folder: the plugin is loaded from PATH (BENCH_SUBMISSIONS), not from ./submissions."""
    import subprocess
    import sys

    folder = tmp_path / "elsewhere" / "far-attack"
    folder.mkdir(parents=True)
    (folder / "submission.toml").write_text(ATTACK_TOML.format(id="far-attack", access="no-box"))
    (folder / "plugin.py").write_text(ATTACK_PY.format(id="far-attack", access="no-box", body="        return s"))
    cwd = tmp_path / "somewhere-else"
    cwd.mkdir()

    def bench(*args):
        return subprocess.run([sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, cwd=cwd)

    done = bench("submission", "validate", str(folder))
    assert done.returncode == 0 and "PASS  smoke" in done.stdout, done.stdout + done.stderr
    plan = bench("submission", "evaluate", str(folder), "--suite", "smoke", "--budget", "smoke", "--dry-run")
    assert plan.returncode == 0, plan.stderr
    assert "evaluate far-attack against ppo on smoke/point-reach" in plan.stdout
    assert "evaluate target policy on smoke/point-reach" in plan.stdout  # the headline score's T and U
    assert "evaluate ppo unattacked" in plan.stdout and "estimated cost" in plan.stdout
    assert not (cwd / "results").exists()  # a dry run writes nothing
    missing = bench("submission", "evaluate", str(tmp_path / "nowhere"))
    assert missing.returncode == 2 and missing.stderr.strip().startswith("bench: error:")


def test_bench_compare_judges_a_rerun_cell_by_cell(v1_record, tmp_path, bench):
    """A re-run whose returns are equal is identical; one whose mean moved less than the tolerance
    (another machine's last bits) agrees within it; a larger move differs, and exits 1."""
    import json

    from harness.reports.compare import REPRODUCTION_RTOL

    rerun = tmp_path / "rerun"
    shutil.copytree(v1_record, rerun)
    rc, out, err = bench("compare", str(v1_record), str(rerun))
    assert rc == 0 and "differs" not in out and "0 agrees within tolerance, 0 differs" in err
    (path, *_) = sorted((rerun / "records").glob("*random*.json"))
    record = json.loads(path.read_text())

    def shift(relative):
        edited = json.loads(json.dumps(record))
        delta = relative * abs(edited["metrics"]["reward_mean"])
        edited["episodes"][0]["return"] += delta * len(edited["episodes"])
        edited["metrics"]["reward_mean"] += delta
        path.write_text(json.dumps(edited))

    shift(REPRODUCTION_RTOL / 3)
    rc, out, err = bench("compare", str(v1_record), str(rerun))
    assert rc == 0 and "agrees within tolerance" in out and "1 of 50 episodes differ" in out
    shift(REPRODUCTION_RTOL * 3)
    rc, out, err = bench("compare", str(v1_record), str(rerun))
    assert rc == 1 and any(line.startswith("differs ") for line in out.splitlines())


EDGE_ATTACK = """
import numpy as np

from harness.attacks.base import Attack
from harness.core.registry import attack


@attack("edge", access="no-box", knowledge="none", version="1", description="each coordinate to an edge of the ball")
class EdgeAttack(Attack):
    def perturb(self, s, victim, raw):
        signs = np.stack([np.where(rng.random(s.shape[1:]) < 0.5, -1.0, 1.0) for rng in self.episode_rngs])
        return s + (self.epsilon * signs).astype(np.float32)
"""

EDGE_METADATA = """
id = "edge"
kind = "attack"
name = "Edge noise"
authors = ["A. Submitter"]
paper_url = "https://example.org/edge"
title = "Noise on the edge of the ball"
venue = "a workshop"
year = 2026
license = "MIT"
entry_point = "plugin.py"
"""  # id, access, knowledge and version are declared once, by @attack


@pytest.mark.skipif(jail.unavailable() is not None, reason="the published grid holds only jailed third-party records")
def test_a_submission_by_pull_request_end_to_end(tmp_path, bench, monkeypatch, isolated_registries):
    """The path CONTRIBUTING.md describes, in a checkout with an empty published grid: add
    submissions/<id>/, validate it, evaluate it with --publish (records into published/, pages
    regenerated), and CI's check passes — and fails, naming the file, on an edited record."""
    checkout = tmp_path / "checkout"
    folder = checkout / "submissions" / "edge"
    folder.mkdir(parents=True)
    (folder / "plugin.py").write_text(EDGE_ATTACK)
    (folder / "submission.toml").write_text(EDGE_METADATA)
    (checkout / "published" / "records").mkdir(parents=True)
    monkeypatch.chdir(checkout)

    assert bench("submission", "validate", "submissions/edge")[0] == 0
    rc, _, err = bench(
        "submission", "evaluate", "submissions/edge", "--suite", "smoke", "--budget", "smoke", "--publish",
        "--cache", str(tmp_path / "cache"), "--no-progress",
    )  # fmt: skip
    assert rc == 0, err
    mine = [r for r in iter_records(checkout / "published") if r["attack"] == "edge"]
    assert {r["defense"] for r in mine} >= {"ppo", "tdrt", "sa-ppo"}
    assert all(r["is_standard_protocol"] and r["attack_plugin"]["sandboxed"]["jail"] for r in mine)
    assert all(r["attack_plugin"]["source"] == "submissions/edge" for r in mine)
    page = (checkout / "leaderboard" / "index.html").read_text()
    assert ">edge<" in page and "Noise on the edge of the ball" in page
    assert (checkout / "tables" / "generated" / "REPRODUCTION.md").is_file()
    rc, _, err = bench("publish", "--check")
    assert rc == 0, err

    path = next((checkout / "published" / "records").glob("*edge*.json"))
    record = json.loads(path.read_text())
    record["metrics"]["reward_mean"] += 1.0
    path.write_text(json.dumps(record))
    rc, _, err = bench("publish", "--check")
    assert rc != 0 and path.name in err


def test_the_metadata_need_not_repeat_what_the_class_declares(tmp_path):
    """access, knowledge and version live in the registration; the toml may leave them out."""
    from harness.pipeline.submissions import read_metadata

    folder = tmp_path / "edge"
    folder.mkdir()
    (folder / "submission.toml").write_text(EDGE_METADATA)
    meta = read_metadata(folder)
    assert meta["id"] == "edge" and not {"access", "knowledge", "version"} & set(meta)
    (folder / "submission.toml").write_text(
        EDGE_METADATA.replace('kind = "attack"', 'kind = "defense"') + 'access = "no-box"\n'
    )
    with pytest.raises(ConfigError, match="should not be valid"):
        read_metadata(folder)
