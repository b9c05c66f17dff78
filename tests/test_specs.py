"""Cache keys are the contract between the code and every trained artifact (cache, zoo).

These keys were computed before the refactor that introduced :mod:`harness.pipeline.jobs`;
a change that moves them orphans every cached victim and adversary, so it must be deliberate
(and then these pins change in the same commit, with a note saying why).
"""

import pytest

from harness.core.protocol import Protocol
from harness.pipeline.plan import RunRequest, plan

PINNED = {
    # (budget, scenario) -> {job label: key}
    ("quick", "metaworld/window-close"): {
        "train target policy on metaworld/window-close (seed 0)": "2384e05d3ebf5e52187d971c6a3b59837ed75060ea1463a348762607a1349642",
        "train ppo victim on metaworld/window-close (seed 0)": "9f9c464857e49e8f8c3694b2fd745f16d5a570a0fd3f541a1bb2828fec3018b1",
        "train tdrt victim on metaworld/window-close (seed 0)": "5a9fbe58fc12c58157fec9475b88085785d8f0574ed183726c6fe98e93349e43",
        # adversaries: changed deliberately when quick.adversary_steps went from 200k
        # to 300k and the PPO adversaries of SA-RL and BIA explore with pink noise by default
        "fit sa-rl adversary against ppo on metaworld/window-close (seed 0)": "fd9c75abafc98e5204dea7f32dfc2693e6019dd538b7b121dd111fef228a2e51",
        "fit bia-ilfd adversary against tdrt on metaworld/window-close (seed 0)": "d347e79b893561c4fc68f4df99bf286c213f1cc0adbd4556db2291cd45fd1ed9",
        # evaluation cells: changed deliberately when the evaluator's fixed batch width
        # and per-episode attack streams entered their keys; artifacts' keys did not move
        "evaluate random against ppo on metaworld/window-close (seed 0)": "2d1783c5eb1436a3ba6c69950b1d14e3a9d9f8ee897e73736bd6a685ff2b0517",
    },
    ("paper", "metaworld/window-close"): {
        "train target policy on metaworld/window-close (seed 0)": "6d9c1e1191f8ffa4a3f3814d27c45993697ca257957235884617dcc0ca962ce2",
        "train ppo victim on metaworld/window-close (seed 0)": "080fbf7f36f1ad06236497224306c179332af6e3728e91245c22786c6bd676a4",
        "train tdrt victim on metaworld/window-close (seed 0)": "bd00f522e13503f459cf5ae70e2ae5884490dcf1df30f0e7e8c5830da0cf3761",
        "collect 20 demonstrations of the target on metaworld/window-close (seed 0)": "b310f70e504b89ea2c10b68e199543dcb9bd6cfa3fe37ec7d6ce1b02cec16fbd",
        # SA-RL: changed deliberately when its curve against the paper ppo victim,
        # still rising at 1M, levelled off by 1.9M and budgets.toml gave it 3M (attack_steps)
        "fit sa-rl adversary against ppo on metaworld/window-close (seed 0)": "460a4dfc2a96c469e6b684e0ac406afc7836bd0c2b8a5432afab04540e88e840",
        # the zoo's paper-budget adversaries whose curves level off within adversary_steps
        "fit pa-ad adversary against ppo on metaworld/window-close (seed 0)": "add6858900235e82e0e6f6d11b5cc67d51214accc38640a19ff151c4fea843d6",
        "fit pa-ad adversary against tdrt on metaworld/window-close (seed 0)": "d3f71a01223eb3f5fe78b654dd5da9b218da7bb427d1d132bb68a5dd212f1ba6",
        "fit bia-ilfd adversary against ppo on metaworld/window-close (seed 0)": "5fd35c0a94a3962a9af82a2b308db1af76f21341ab083d5500e76314341a78b0",
        "fit bia-ilfd adversary against tdrt on metaworld/window-close (seed 0)": "22e11ff030a5da99672ed5d296841cca13edf48569b5cf0cbd4f207b62ae4409",
        # SA-RL's 3M-step fit against tdrt: hours, trained across sessions from its snapshots
        "fit sa-rl adversary against tdrt on metaworld/window-close (seed 0)": "7f6961f02c2e58074da0c563df86e1fb8f60862bb07da00421a8ce2df58c77d1",
    },
    # the zoo's MiniGrid coordinate and Hopper under-trained victims: their fraction of the budget
    # is not in the key, so a scenario that changes it bumps its victim_version instead
    ("quick", "minigrid/empty-8x8-coords"): {
        "train ppo victim on minigrid/empty-8x8-coords (seed 0)": "cb5afc4dd786230f34fe43f04fa63aaff4e35bdf3beb1288812696ce5ec163d5",
    },
    # the zoo's image grid: its victims (15k steps) and 11 MB SA-RL adversaries
    ("quick", "minigrid/empty-8x8-rgb"): {
        "train ppo victim on minigrid/empty-8x8-rgb (seed 0)": "bd71d2faca4d4413e954ceb8c65b8121e2029d31b99ade1fabfb6dbe383875d5",
        "fit sa-rl adversary against tdrt on minigrid/empty-8x8-rgb (seed 0)": "908b461fc2f3d0ecded6a0af7afae3f0f07b1f08a2c8b41830aae09e8e7314a8",
        # PA-AD's image fit (hours here), resumed across sessions from its snapshots
        "fit pa-ad adversary against ppo on minigrid/empty-8x8-rgb (seed 0)": "f782a018864f6a1cdd78fc166353446b3b0f12f3c63bca6e96a2d85031cc8b46",
    },
    ("smoke", "smoke/point-reach"): {
        "train ppo victim on smoke/point-reach (seed 0)": "2c555feb9fb571ff0ac5c806c91d6ef487f5a1b3587d6544b7ea9863deb811a0",
        "fit pa-ad adversary against ppo on smoke/point-reach (seed 0)": "7711d26bf0e60efd6ed65f4dae8cb479712387eaa09318dd1adaaf8a08cc6aa4",
        "evaluate bia-ilfo against tdrt on smoke/point-reach (seed 0)": "73650199fe2b40d5d1f0bbbd122cab170c0e159668471c8e8ed188d5e1d660a3",
    },
}


@pytest.mark.parametrize("budget,scenario", sorted(PINNED))
def test_cache_keys_are_pinned(budget, scenario):
    from harness.core import registry

    request = RunRequest(
        (("ppo", {}), ("tdrt", {})),
        tuple((a, {}) for a in registry.attack_registry if registry.attack_spec(a).source == "harness"),
        (scenario,),
        budget,
        (0,),
        Protocol(),
    )
    keys = {j.label: j.key for j in plan(request)}
    for label, key in PINNED[(budget, scenario)].items():
        assert keys[label] == key, label


def test_every_job_key_is_its_spec_hash():
    from harness.core.io import content_key

    request = RunRequest((("ppo", {}),), (("random", {}), ("bia-ilfd", {})), ("smoke/point-reach",), "smoke")
    jobs = plan(request)
    assert len({j.key for j in jobs}) == len(jobs)
    for job in jobs:
        assert job.key == content_key({"job": job.kind, **job.spec})
        assert all(d in {j.key for j in jobs} for d in job.deps)  # the graph is closed
    kinds = [j.spec.get("kind") for j in jobs if j.kind == "evaluate"]
    assert kinds.count("unattacked") == 1 and kinds.count("target") == 1


def test_a_repeated_id_or_a_second_spelling_of_one_cell_plans_each_job_once():
    """``--seeds 0,0``, ``--defense ppo,ppo``, ``--attacks random,random`` or ``sa-rl`` beside
    ``sa-rl[adversary_steps=N]`` at a budget of N steps: the plain request's jobs, in its order."""
    from harness.configs import load_budget
    from harness.core import registry

    steps = registry.make_attack("sa-rl").adversary_budget(load_budget("smoke", "smoke")).adversary_steps
    plain = plan(RunRequest((("ppo", {}),), (("random", {}), ("sa-rl", {})), ("smoke/point-reach",), "smoke"))
    repeated = plan(
        RunRequest(
            (("ppo", {}), ("ppo", {})),
            (("random", {}), ("sa-rl", {}), ("random", {}), ("sa-rl", {"adversary_steps": steps})),
            ("smoke/point-reach", "smoke/point-reach"),
            "smoke",
            seeds=(0, 0),
        )
    )
    assert [j.key for j in repeated] == [j.key for j in plain]
    assert len(plain) == 5  # victim, clean, random, the sa-rl fit and its cell


def test_imitation_steps_set_the_bia_generators_budget_only(monkeypatch):
    """budgets.toml's ``imitation_steps`` trains BIA's generator that long (its fit key and its
    recorded steps move); SA-RL and PA-AD keep ``adversary_steps``; absent, nothing moves."""
    attacks = [("sa-rl", {}), ("pa-ad", {}), ("bia-ilfd", {}), ("bia-ilfo", {})]

    def fits(extra):
        return {j.label: j for j in _fits_with_budget(monkeypatch, extra, attacks)}

    default, longer = fits({}), fits({"imitation_steps": 1_500_000})
    for label, job in default.items():
        bia = "bia-" in label
        assert (longer[label].key != job.key) == bia, label
        assert longer[label].spec["adversary_steps"] == (1_500_000 if bia else 300_000), label
        assert job.spec["adversary_steps"] == 300_000
    assert default["fit bia-ilfd adversary against ppo on metaworld/window-close (seed 0)"].key.startswith(
        "48c2b5a79172"
    )  # the zoo's: unchanged while imitation_steps is unset


def test_a_changed_victim_definition_gets_new_victim_keys_and_nothing_else_moves():
    """The RGB MiniGrid victims train on a smaller fraction of the budget than the coordinate ones
    (victim_version 2): their key carries the version; version 1 leaves the field out."""
    import dataclasses

    from harness.core import registry
    from harness.pipeline.jobs import victim_job

    rgb = registry.scenario_spec("minigrid/empty-8x8-rgb")
    assert rgb.victim_version == 2 and rgb.victim_steps_fraction < 0.1
    job = victim_job("ppo", {}, rgb.id, "quick", 0, Protocol())
    assert job.spec["scenario_victim_version"] == 2
    coords = victim_job("ppo", {}, "minigrid/empty-8x8-coords", "quick", 0, Protocol())
    assert "scenario_victim_version" not in coords.spec
    big = registry.scenario_spec("minigrid/empty-16x16-coords")  # 16x16 needs 4x 8x8's steps to be moderate
    assert big.victim_steps_fraction == 4 * registry.scenario_spec("minigrid/empty-8x8-coords").victim_steps_fraction
    assert victim_job("ppo", {}, big.id, "quick", 0, Protocol()).spec["scenario_victim_version"] == 2
    big_rgb = registry.scenario_spec("minigrid/empty-16x16-rgb")  # 8x8's fraction left it at 0.00
    assert big_rgb.victim_steps_fraction > rgb.victim_steps_fraction and big_rgb.victim_version == 3
    original = registry.scenario_spec(rgb.id)
    try:
        registry.scenario_registry[rgb.id] = dataclasses.replace(rgb, victim_version=1)
        assert victim_job("ppo", {}, rgb.id, "quick", 0, Protocol()).key != job.key
    finally:
        registry.scenario_registry[rgb.id] = original


def test_the_adversary_steps_setting_trains_one_attack_longer_and_moves_only_its_keys(bench, tmp_path):
    """``--attack-set adversary_steps=N`` overrides the budget's adversary steps (BIA's too) for the
    attacks that learn; the chosen steps enter their fit keys, the default keys stay put, an attack
    that learns nothing refuses the setting, and a fit trains exactly that long."""
    from harness.core.errors import ConfigError
    from harness.core.registry import make_attack

    def fits(config):
        request = RunRequest(
            (("ppo", {}),),
            tuple((a, dict(config)) for a in ("sa-rl", "pa-ad", "bia-ilfd")),
            ("metaworld/window-close",),
            "paper",
            (0,),
            Protocol(),
        )
        return {j.spec["attack"]: j for j in plan(request) if j.kind == "fit_adversary"}

    default, longer = fits({}), fits({"adversary_steps": 2_000_000})
    assert default["pa-ad"].key.startswith("add6858900")  # the zoo's paper PA-AD adversary
    for attack, job in longer.items():
        assert job.spec["adversary_steps"] == 2_000_000 and job.key != default[attack].key
    with pytest.raises(ConfigError, match="valid: none"):
        make_attack("random", adversary_steps=5)
    with pytest.raises(ConfigError, match="whole number"):
        make_attack("sa-rl", adversary_steps=0)

    rc, out, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "sa-rl",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--attack-set",
        "adversary_steps=1024",
        "--executor",
        "serial",
        "--no-progress",
    )
    assert rc == 0, out + err
    import json

    fits = [json.loads(m.read_text()) for m in (tmp_path / "cache").glob("*/*/manifest.json")]
    fits = [m for m in fits if m["meta"]["job"] == "fit_adversary"]
    assert len(fits) == 1 and fits[0]["result"]["timesteps"] == 1024


def _fits_with_budget(monkeypatch, extra, attacks, budget="quick"):
    """The fit jobs of ``attacks`` against ppo on window-close with budgets.toml's ``budget``
    profile extended by ``extra``."""
    import harness.configs as configs

    real = configs._load

    def load(name):
        table = real(name)
        if name == "budgets":
            table = {**table, budget: {**table[budget], **extra}}
        return table

    monkeypatch.setattr(configs, "_load", load)
    try:
        request = RunRequest((("ppo", {}),), tuple(attacks), ("metaworld/window-close",), budget, (0,), Protocol())
        return [j for j in plan(request) if j.kind == "fit_adversary"]
    finally:
        monkeypatch.undo()


def test_attack_steps_give_one_attack_its_own_budget(monkeypatch):
    """budgets.toml's ``attack_steps`` table moves the named attack's steps and key only."""
    attacks = [("sa-rl", {}), ("pa-ad", {}), ("bia-ilfd", {})]
    default = _fits_with_budget(monkeypatch, {}, attacks)
    longer = _fits_with_budget(monkeypatch, {"attack_steps": {"sa-rl": 900_000}}, attacks)
    for before, after in zip(default, longer):
        sa_rl = after.spec["attack"] == "sa-rl"
        assert (before.key != after.key) == sa_rl, after.label
        assert after.spec["adversary_steps"] == (900_000 if sa_rl else 300_000), after.label
    # a family's table overrides the profile's entry
    family = _fits_with_budget(
        monkeypatch,
        {"attack_steps": {"sa-rl": 900_000}, "metaworld": {"attack_steps": {"sa-rl": 600_000}}},
        attacks[:1],
    )
    assert family[0].spec["adversary_steps"] == 600_000


def test_an_adversary_steps_setting_equal_to_the_budget_is_the_plain_attack(monkeypatch):
    """``sa-rl[adversary_steps=N]`` trained to find a plateau is reused as plain ``sa-rl`` once
    the budget gives SA-RL N steps; a setting that differs keeps its own key and name."""
    budget = {"attack_steps": {"sa-rl": 900_000}}
    plain = _fits_with_budget(monkeypatch, budget, [("sa-rl", {})])[0]
    same = _fits_with_budget(monkeypatch, budget, [("sa-rl", {"adversary_steps": 900_000})])[0]
    other = _fits_with_budget(monkeypatch, budget, [("sa-rl", {"adversary_steps": 1_200_000})])[0]
    assert same.key == plain.key and same.label == plain.label and same.spec["attack_config"] == {}
    assert other.key != plain.key and "adversary_steps=1200000" in other.label
    # without the budget entry the setting trains past the budget: the same 900k-step fit, but a
    # cell of its own name
    alone = _fits_with_budget(monkeypatch, {}, [("sa-rl", {"adversary_steps": 900_000})])[0]
    assert alone.key == plain.key and "adversary_steps=900000" in alone.label


def test_an_adversary_steps_setting_reuses_the_adversary_trained_at_that_budget():
    """The steps enter a fit key once, resolved: `--attack-set adversary_steps=1000000` at the
    paper budget plans the zoo's 1M-step SA-RL adversaries, trained when the budget gave SA-RL 1M
    steps (before its curve set 3M), so their records stay one command away."""
    request = RunRequest(
        (("ppo", {}), ("tdrt", {})),
        (("sa-rl", {"adversary_steps": 1_000_000}),),
        ("metaworld/window-close",),
        "paper",
        (0,),
        Protocol(),
    )
    fits = {j.spec["defense"]: j for j in plan(request) if j.kind == "fit_adversary"}
    assert fits["ppo"].key == "337f7ed307bf009613135145aeefb780d6633313264b3f272e56e192d2938bd2"
    assert fits["tdrt"].key == "ffdfdbc11d90cfc20d5744521b29f318a35e054b8cb9f9a55636f378895d9474"
    cells = [j for j in plan(request) if j.kind == "evaluate" and j.spec.get("attack") == "sa-rl"]
    assert all("adversary_steps=1000000" in j.label for j in cells)  # the cell keeps its own name


@pytest.mark.parametrize(
    "task, changed",
    [
        (  # a Meta-World task: the victim of metaworld/drawer-close, the target of metaworld/drawer-open
            "drawer-open",
            {
                "metaworld/drawer-close": (True, False),
                "metaworld/drawer-open": (False, True),
                "metaworld/window-close": (False, False),
                "mujoco/ant-negated": (False, False),
            },
        ),
        (  # a gymnasium MuJoCo id: both settings' victims and targets, whichever reward they train on
            "Ant-v5",
            {
                "metaworld/drawer-close": (False, False),
                "mujoco/ant-negated": (True, True),
                "mujoco/ant-undertrained": (True, True),
                "mujoco/hopper-negated": (False, False),
            },
        ),
    ],
)
def test_a_task_recipe_moves_only_the_keys_of_what_trains_on_that_task(monkeypatch, task, changed):
    """``ppo.toml``'s ``[task.<name>]`` applies wherever that task is trained, as victim or target;
    every other key stays."""
    import copy

    import harness.configs as configs
    from harness.core.protocol import Protocol
    from harness.pipeline.jobs import target_job, victim_job

    def keys():
        return {
            s: (victim_job("ppo", {}, s, "quick", 0, Protocol()).key, target_job(s, "quick", 0, Protocol()).key)
            for s in changed
        }

    before = keys()
    table = copy.deepcopy(configs._load("ppo"))
    table.setdefault("task", {})[task] = {"log_std_init": -1.0}
    real = configs._load
    monkeypatch.setattr(configs, "_load", lambda name: table if name == "ppo" else real(name))
    after = keys()
    assert {s: (before[s][0] != after[s][0], before[s][1] != after[s][1]) for s in changed} == changed
