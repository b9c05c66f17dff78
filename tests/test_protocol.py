import dataclasses

import pytest

from harness.core.protocol import Protocol, attack_success_rate, best_attack, summarize


def test_protocol_v1_values():
    p = Protocol()
    assert (p.version, p.episodes, p.epsilon, p.norm, p.deterministic_victim, p.demo_episodes) == (
        "v1",
        50,
        0.3,
        "linf",
        True,
        20,
    )
    assert p.is_standard() and p.deviations() == {}


def test_overrides_are_flagged():
    p = dataclasses.replace(Protocol(), episodes=5)
    assert not p.is_standard() and p.deviations() == {"episodes": 5}


@pytest.mark.parametrize("field,value", [("episodes", 0), ("epsilon", 0.0), ("epsilon", -1.0)])
def test_bad_protocol_values(field, value):
    with pytest.raises(ValueError, match=field):
        Protocol(**{field: value})


def test_metrics():
    assert summarize([1.0, 3.0]) == {"mean": 2.0, "std": 1.0}
    assert attack_success_rate([True, False, True, True]) == 0.75
    assert attack_success_rate([None, None]) is None
    assert best_attack({"a": 1.0, "b": 5.0, "c": 2.0}) == "b"


@pytest.mark.parametrize(
    "args,message",
    [
        (("--epsilon", "0"), "ε must be a finite number in (0, 20]"),
        (("--episodes", "0"), "expected a whole number ≥ 1, got 0"),
        (("--budget", "huge"), "unknown budget 'huge'"),
        (("--attacks", "rando"), "Did you mean 'random'"),
        (("--defense", "tdrtt"), "Valid defense ids"),
        (("--suite", "nope"), "unknown suite"),
    ],
)
def test_cli_bad_input_exits_2(bench, args, message):
    rc, _, err = bench("run", "--suite", "smoke", *args) if "--suite" not in args else bench("run", *args)
    assert rc == 2
    assert message in err and err.startswith("bench: error:")


def test_results_folder_that_is_a_file(bench, tmp_path):
    f = tmp_path / "results.txt"
    f.write_text("keep me")
    rc, _, err = bench("run", "--suite", "smoke", "--results", str(f))
    assert rc == 2 and "is not a folder" in err
    assert f.read_text() == "keep me"


@pytest.mark.parametrize(
    "args,message",
    [
        (("--epsilon", "inf"), "ε must be a finite number in (0, 20]"),
        (("--seeds", ""), "no seed given"),
        (("--seeds", "-1"), "seeds must lie in [0, 2147483647]"),
        (("--seeds", "99999999999999999999"), "seeds must lie in"),
        (("--defense", ","), "--defense: no defense id given"),
        (("--attacks", "random", "--attack-set", "foo=1"), "unknown random setting(s) ['foo']; valid: none"),
        (("--attacks", "bia-ilfo", "--attack-set", "demo_episodes=0"), "demo_episodes must be a whole number"),
        (("--attacks", "bia-ilfo", "--attack-set", "demo_episodes=1.5"), "demo_episodes must be a whole number"),
        (("--attacks", "targeted-pgd", "--attack-set", "steps=3"), "does not take the setting(s) ['steps']"),
    ],
)
def test_bad_settings_are_refused_before_any_job_runs(bench, tmp_path, capsys, args, message):
    try:
        rc, _, err = bench("run", "--suite", "smoke", "--budget", "smoke", *args)
    except SystemExit as e:  # argparse's own check of --seeds: "bench run: error: argument --seeds: ..."
        rc, err = e.code, capsys.readouterr().err
    assert rc == 2 and "error:" in err.splitlines()[-1], err
    assert message in err, err
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").rglob("manifest.json"))
