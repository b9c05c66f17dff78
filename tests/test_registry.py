import subprocess
import sys
import textwrap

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
    assert registry.resolve_ids("attack", "all", registry.attack_registry) == list(registry.attack_registry)
    with pytest.raises(UnknownPluginError):
        registry.resolve_ids("defense", "ppo,nope", registry.defense_registry)


def test_import_is_lazy_and_loads_no_third_party_plugins():
    code = ("import sys, harness; "
            "print('harness.attacks.random' in sys.modules, 'stable_baselines3' in sys.modules, "
            "'zero-test' in harness.core.registry.attack_registry)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False False False"


def test_submission_plugins_load_only_when_asked(tmp_path, monkeypatch):
    sub = tmp_path / "submissions" / "my-attack"
    sub.mkdir(parents=True)
    (sub / "plugin.py").write_text(textwrap.dedent("""
        from harness.attacks.base import Attack
        from harness.core.registry import register_attack

        class Zero(Attack):
            def perturb(self, s, victim, raw):
                return s

        register_attack("zero-test", f"{__name__}:Zero", "does nothing", "no-box", "none",
                        source="submissions/my-attack")
    """))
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
    monkeypatch.setitem(registry.attack_registry, "broken",
                        registry.AttackSpec("broken", "harness.attacks.random:Broken", "", AccessModel.NO_BOX, "none"))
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
