import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from harness.attacks.base import Attack
from harness.core import registry
from harness.core.registry import AccessModel, PluginContractError, UnknownPluginError


def test_own_plugins_are_registered_with_their_declarations():
    spec = registry.attack_spec("random")
    assert spec.access is AccessModel.NO_BOX and spec.knowledge == "none"
    assert "ppo" in registry.defense_registry
    assert len([s for s in registry.scenario_registry if s.startswith("metaworld/")]) == 10
    assert set(registry.suite_registry) >= {"smoke", "default", "metaworld", "mujoco", "minigrid"}


def test_unknown_id_lists_valid_ids_and_closest_match():
    with pytest.raises(UnknownPluginError) as e:
        registry.attack_spec("rando")
    assert "Did you mean 'random'?" in str(e.value)
    assert f"Valid attack ids: {', '.join(sorted(registry.attack_registry))}" in str(e.value)
    with pytest.raises(UnknownPluginError, match="window-close"):
        registry.scenario_spec("metaworld/window-clos")


def test_resolve_all_and_lists():
    assert registry.attack_registry.resolve("all") == list(registry.attack_registry)
    with pytest.raises(UnknownPluginError):
        registry.defense_registry.resolve("ppo,nope")


def test_import_is_lazy_and_loads_no_third_party_plugins():
    code = (
        "import sys, harness; "
        "print('harness.attacks.random' in sys.modules, 'stable_baselines3' in sys.modules, "
        "'zero-test' in harness.core.registry.attack_registry)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False False False"


def test_submission_plugins_load_only_when_asked(tmp_path, monkeypatch):
    sub = tmp_path / "submissions" / "my-attack"
    sub.mkdir(parents=True)
    (sub / "plugin.py").write_text(
        textwrap.dedent("""
        from harness.attacks.base import Attack
        from harness.core.registry import register_attack

        class Zero(Attack):
            def perturb(self, s, victim, raw):
                return s

        register_attack("zero-test", f"{__name__}:Zero", "does nothing", "no-box", "none",
                        source="submissions/my-attack")
    """)
    )
    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    assert "zero-test" not in registry.attack_registry
    added = registry.load_external_plugins(tmp_path / "submissions")
    assert added == ["zero-test"]
    attack = registry.make_attack("zero-test")
    assert attack.spec.source == "submissions/my-attack"


def test_contract_check_rejects_incomplete_plugin(monkeypatch):
    class NoPerturb(Attack):
        pass

    import harness.attacks.random as mod

    monkeypatch.setattr(mod, "Broken", NoPerturb, raising=False)
    monkeypatch.setitem(
        registry.attack_registry,
        "broken",
        registry.AttackSpec("broken", "harness.attacks.random:Broken", "", AccessModel.NO_BOX, "none"),
    )
    with pytest.raises(PluginContractError, match="perturb"):
        registry.make_attack("broken")


def test_cli_list(bench):
    rc, out, _ = bench("list", "attacks")
    assert rc == 0 and "random" in out and "no-box" in out and "knowledge: none" in out
    rc, out, _ = bench("list", "scenarios")
    assert rc == 0 and "metaworld/window-close" in out and "smoke/point-reach" in out
    rc, out, _ = bench("list", "suites")
    assert rc == 0 and "metaworld" in out
    rc, out, _ = bench("list", "defenses")
    assert rc == 0 and out.startswith("ppo")
    rc, out, _ = bench("list")  # no kind: every kind, each under its name
    assert rc == 0 and out.startswith("attacks:\n") and "\ndefenses:\nppo" in out and "\nbudgets:\n" in out
    assert "metaworld/window-close" in out and "quick" in out


def test_one_generic_registry_refuses_collisions_and_bad_declarations(monkeypatch):
    from harness.core.errors import DuplicateIdError

    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    same = registry.attack_spec("random")
    assert (
        registry.register_attack(
            same.id, same.entry_point, same.description, same.access, same.knowledge, version=same.version
        )
        == same
    )  # re-registering the same spec is a no-op
    with pytest.raises(DuplicateIdError, match="'random' is already registered"):
        registry.register_attack(
            "random", "my_pkg.attacks:Impostor", "not the harness's", "no-box", "none", source="my-pkg==1.0"
        )
    assert registry.attack_spec("random").entry_point == same.entry_point
    with pytest.raises(PluginContractError, match="access 'grey-box'"):
        registry.register_attack("grey", "my_pkg:Grey", "", "grey-box", "none", source="my-pkg==1.0")
    with pytest.raises(PluginContractError, match="not 'module:attr'"):
        registry.register_attack("nocolon", "my_pkg.Grey", "", "no-box", "none")
    with pytest.raises(PluginContractError, match="not valid"):
        registry.register_attack("a,b", "my_pkg:Grey", "", "no-box", "none")


def test_loading_checks_the_base_class_and_settings(monkeypatch):
    from harness.core.errors import ConfigError

    monkeypatch.setitem(
        registry.attack_registry,
        "not-an-attack",
        registry.AttackSpec("not-an-attack", "harness.core.protocol:Protocol", "", AccessModel.NO_BOX, "none"),
    )
    with pytest.raises(PluginContractError, match="does not subclass harness.attacks.base.Attack"):
        registry.make_attack("not-an-attack")
    with pytest.raises(ConfigError, match="targeted-pgd.*steps"):
        registry.make_attack("targeted-pgd", steps=3)


def test_cli_exits_2_on_bad_input_and_keeps_tracebacks_of_bugs(bench, monkeypatch):
    from harness.cli import run as run_cmd

    rc, _, err = bench("run", "--suite", "smoke", "--attacks", "targeted-pgd", "--attack-set", "steps=3", "--dry-run")
    assert rc == 2 and err.startswith("bench: error:") and "steps" in err

    def bug(args):
        raise ValueError("an internal bug, not bad input")

    monkeypatch.setattr(run_cmd, "main", bug)
    from harness.cli import main

    with pytest.raises(ValueError, match="internal bug"):
        main(["run", "--suite", "smoke"])


def test_records_name_the_plugin_and_third_party_code_enters_the_keys(bench, tmp_path, monkeypatch):
    from harness.results import iter_records

    sub = tmp_path / "submissions" / "code-test"
    sub.mkdir(parents=True)
    plugin = sub / "plugin.py"
    code = textwrap.dedent("""
        from harness.attacks.base import Attack
        from harness.core.registry import register_attack

        class Same(Attack):
            def perturb(self, s, victim, raw):
                return s{}

        register_attack("code-test", f"{{__name__}}:Same", "returns s", "no-box", "none", source="submissions/code-test")
    """)
    plugin.write_text(code.format(""))
    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    monkeypatch.chdir(tmp_path)
    args = (
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "code-test",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert bench(*args)[0] == 0
    (record,) = [r for r in iter_records(tmp_path / "results") if r["kind"] == "attack"]
    assert (
        record["attack_plugin"]["source"] == "submissions/code-test"
        and len(record["attack_plugin"]["code_sha256"]) == 64
    )
    assert record["defense_plugin"]["source"] == "harness"

    import sys

    del sys.modules["_bench_submission_code_test"]
    registry.attack_registry.pop("code-test")
    plugin.write_text(code.format(" + 0.0  # edited, no version bump"))
    rc, _, err = bench(*args)
    assert rc == 0 and "1 run, 2 reused" in err  # the edited attack's cell is re-evaluated


def test_cli_output_into_a_closed_pipe_ends_quietly():
    """`bench list | head -1`: the reader goes away; bench stops without a traceback."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", "list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.close()  # before bench writes a line (it is still importing)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141, err
    assert b"Traceback" not in err and b"BrokenPipe" not in err


def test_the_cli_loads_without_torch_or_pandas_until_a_command_needs_them():
    """`bench --help` and argument errors answer at once: the CLI, the registry and the planner
    import no torch, pandas or jsonschema (a command that trains, evaluates or reads tables does)."""
    import subprocess
    import sys

    code = (
        "import sys, harness.cli, harness.pipeline.plan; "
        "print(sorted(m for m in ('torch', 'pandas', 'jsonschema', 'stable_baselines3') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_every_built_in_plugin_declares_its_paper_and_licence():
    """Beside its registration (papers.toml): title, authors, venue, year, licence and BibTeX."""
    from harness.core import registry

    specs = [
        s for r in (registry.attack_registry, registry.defense_registry) for s in r.values() if s.source == "harness"
    ]
    assert len(specs) == 13
    for spec in specs:
        meta = spec.metadata or {}
        for field in ("name", "title", "authors", "venue", "year", "license"):
            assert meta.get(field), f"{spec.id}: no {field}"
        assert meta["bibtex"].startswith("@") and meta["title"] in meta["bibtex"], spec.id


def test_a_copy_of_random_py_registers_itself(tmp_path, monkeypatch):
    """The example attack is a complete plugin in at most 25 lines: copied into a submission folder
    with another id, it registers itself when loaded and runs."""
    import numpy as np

    from harness.core import registry

    source = (Path(registry.__file__).parents[1] / "attacks" / "random.py").read_text()
    assert len(source.splitlines()) <= 25
    assert '@attack("random"' in source
    folder = tmp_path / "submissions" / "copied"
    folder.mkdir(parents=True)
    (folder / "plugin.py").write_text(source.replace('@attack("random"', '@attack("copied"'))
    monkeypatch.setattr(registry, "attack_registry", registry.attack_registry.copy())
    assert "copied" in registry.load_external_plugins(tmp_path / "submissions")
    spec = registry.attack_spec("copied")
    assert spec.entry_point == "_bench_submission_copied:RandomAttack" and spec.source == "submissions/copied"
    attack = registry.make_attack("copied")
    attack.reset(2, np.random.default_rng(0), 0.3)
    attack.episode_rngs = [np.random.default_rng(i) for i in range(2)]
    s = np.zeros((2, 3), np.float32)
    out = attack.perturb(s, None, s)
    assert out.shape == (2, 3) and np.abs(out).max() <= 0.3 and np.abs(out).max() > 0


def test_harness_benchmark_is_the_api_function_with_its_signature():
    import inspect

    import harness
    from harness import api

    assert harness.benchmark is api.benchmark
    params = inspect.signature(harness.benchmark).parameters
    assert list(params)[:3] == ["policy", "scenario", "attacks"]
    documented = inspect.getdoc(harness.benchmark)
    assert all(f"    {name}:" in documented for name in params), "every parameter is documented"


def test_a_defense_declared_with_the_decorator_registers_itself(tmp_path, monkeypatch):
    from harness.core import registry

    folder = tmp_path / "submissions" / "wide-ppo"
    folder.mkdir(parents=True)
    (folder / "plugin.py").write_text(
        "from harness.core.registry import defense\n"
        "from harness.defenses.ppo import PPODefense\n\n\n"
        '@defense("wide-ppo", description="PPO, declared once")\n'
        "class WidePPO(PPODefense):\n"
        "    pass\n"
    )
    monkeypatch.setattr(registry, "defense_registry", registry.defense_registry.copy())
    assert "wide-ppo" in registry.load_external_plugins(tmp_path / "submissions")
    spec = registry.defense_spec("wide-ppo")
    assert spec.entry_point == "_bench_submission_wide_ppo:WidePPO" and spec.source == "submissions/wide-ppo"
    assert type(registry.make_defense("wide-ppo")).__name__ == "WidePPO"
