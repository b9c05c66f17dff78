"""The dry run's cost model (harness/pipeline/estimate.py) on measurements built by hand: which
measurement prices a job that no run of its own class measured."""

import json

import pytest

from harness.core import registry
from harness.pipeline.estimate import (
    FIT_COST_DIR,
    Measurements,
    TimedJob,
    cost_class,
    expected_seconds,
    family,
    leave_one_out,
    recorded_jobs,
)
from harness.pipeline.jobs import Job


def _fit(measured: Measurements, attack: str, scenario: str, seconds: float, steps: int = 1000) -> None:
    measured.add("fit_adversary", {"attack": attack, "scenario": scenario, "adversary_steps": steps}, "", seconds)


def test_cost_families_keep_rgb_frames_of_each_grid_size_apart():
    assert family("minigrid/empty-8x8-coords") == family("minigrid/empty-16x16-coords") == "minigrid"
    assert family("minigrid/empty-8x8-rgb") == "minigrid-rgb-8x8"
    assert family("minigrid/empty-16x16-rgb") == "minigrid-rgb-16x16"
    assert family("metaworld/window-close") == "metaworld" and family(None) == "?"


def test_a_plugin_new_to_a_family_is_scaled_by_what_the_family_costs_the_others():
    """BIA measured on coordinates only: its RGB fit is its coordinate rate times what the CNN
    costs SA-RL (×10) and PA-AD (×40), the median of the two (×25), not the mean of their RGB rates."""
    measured = Measurements()
    for attack, coords, rgb in (("sa-rl", 1.0, 10.0), ("pa-ad", 2.0, 80.0)):
        _fit(measured, attack, "minigrid/empty-8x8-coords", coords)
        _fit(measured, attack, "minigrid/empty-8x8-rgb", rgb)
    _fit(measured, "bia-ilfd", "minigrid/empty-8x8-coords", 3.0)
    rate, exact = measured.rate(("fit_adversary", "bia-ilfd", "minigrid-rgb-8x8"))
    assert not exact and rate == pytest.approx(3.0 / 1000 * 25)
    assert measured.rate(("fit_adversary", "sa-rl", "minigrid-rgb-8x8")) == (pytest.approx(0.01), True)


def _victim(measured: Measurements, defense: str, scenario: str, seconds: float) -> None:
    spec = {"defense": defense, "scenario": scenario, "budget": {"victim_steps": 1000}}
    measured.add("train_victim", spec, "", seconds)


def test_a_plugin_that_tracks_another_across_families_is_priced_from_it_alone():
    """SA-PPO's regulariser costs what TDRT's does in every family both ran in, PPO's cost moves
    differently: the CNN's ×10 for TDRT prices SA-PPO's RGB training, not the median with PPO's ×2."""
    measured = Measurements()
    for scenario, ppo, tdrt, sa_ppo in (
        ("metaworld/window-close", 1.0, 2.0, 2.2),
        ("mujoco/hopper-negated", 1.0, 3.0, 2.7),
        ("minigrid/empty-8x8-coords", 0.5, 1.0, 1.0),
    ):
        _victim(measured, "ppo", scenario, ppo)
        _victim(measured, "tdrt", scenario, tdrt)
        _victim(measured, "sa-ppo", scenario, sa_ppo)
    _victim(measured, "ppo", "minigrid/empty-8x8-rgb", 1.0)
    _victim(measured, "tdrt", "minigrid/empty-8x8-rgb", 10.0)
    tdrt_rgb, _ = measured.rate(("train_victim", "tdrt", "minigrid-rgb-8x8"))
    rate, exact = measured.rate(("train_victim", "sa-ppo", "minigrid-rgb-8x8"))
    assert not exact and rate == pytest.approx(tdrt_rgb * 1.0)  # × the median of 1.1, 0.9, 1.0


def test_a_sibling_family_prices_a_new_grid_size_alone():
    """TDRT costs PPO ×2 on coordinates and ×10 on 8x8 RGB: its 16x16 RGB training is PPO's there
    ×10 (the same frames, larger), not the median over every family TDRT ran in."""
    measured = Measurements()
    for scenario, ppo, tdrt in (
        ("metaworld/window-close", 1.0, 2.0),
        ("mujoco/hopper-negated", 1.0, 2.0),
        ("minigrid/empty-8x8-coords", 0.5, 1.0),
        ("minigrid/empty-8x8-rgb", 1.0, 10.0),
    ):
        _victim(measured, "ppo", scenario, ppo)
        _victim(measured, "tdrt", scenario, tdrt)
    _victim(measured, "ppo", "minigrid/empty-16x16-rgb", 3.0)
    ppo_16, _ = measured.rate(("train_victim", "ppo", "minigrid-rgb-16x16"))
    rate, exact = measured.rate(("train_victim", "tdrt", "minigrid-rgb-16x16"))
    assert not exact and rate == pytest.approx(ppo_16 * 10)


def test_without_a_shared_plugin_of_its_kind_the_scale_comes_from_other_kinds():
    """A target on a new family where only a victim's training was measured on both: the victim's
    ratio prices it, not an evaluation's (episodes that run longer when the victim fails); with
    nothing measured in the family at all the job is unmeasured."""
    measured = Measurements()
    measured.add("train_target", {"scenario": "minigrid/empty-8x8-rgb", "budget": {"target_steps": 100}}, "", 50.0)
    for scenario, seconds in (("minigrid/empty-8x8-rgb", 10.0), ("minigrid/empty-16x16-rgb", 400.0)):
        measured.add("evaluate", {"attack": "mad", "scenario": scenario, "protocol": {"episodes": 50}}, "", seconds)
    for scenario, seconds in (("minigrid/empty-8x8-rgb", 10.0), ("minigrid/empty-16x16-rgb", 40.0)):
        measured.add(
            "train_victim", {"defense": "ppo", "scenario": scenario, "budget": {"victim_steps": 100}}, "", seconds
        )
    rate, exact = measured.rate(("train_target", "target", "minigrid-rgb-16x16"))
    # a victim is priced per step it trains: the scenario's fraction of the budget's victim steps
    small, large = (registry.scenario_spec(f"minigrid/empty-{n}-rgb").victim_steps_fraction for n in ("8x8", "16x16"))
    assert not exact and rate == pytest.approx(0.5 * (40.0 / large) / (10.0 / small))
    assert measured.rate(("fit_adversary", "pa-ad", "minigrid-rgb-16x16")) is None


def test_with_nothing_to_scale_from_another_plugin_of_the_family_prices_the_job():
    measured = Measurements()
    _fit(measured, "sa-rl", "metaworld/window-close", 4.0)
    _fit(measured, "pa-ad", "metaworld/window-close", 8.0)
    rate, exact = measured.rate(("fit_adversary", "bia-ilfd", "metaworld"))
    assert not exact and rate == pytest.approx(0.006)


def _timed(attack: str, scenario: str, seconds: float | None) -> TimedJob:
    return TimedJob("fit_adversary", scenario, ("fit_adversary", attack, family(scenario)), 1000.0, seconds)


def test_leave_one_out_prices_each_job_from_the_others_alone():
    """Three SA-RL fits: each is priced at the median of the other two; a BIA fit, the only one of
    its class, by another plugin of its family; a job with no time still gets its estimate and
    leaves the others' untouched."""
    jobs = [
        _timed("sa-rl", "metaworld/window-close", 100.0),
        _timed("sa-rl", "metaworld/door-lock", 200.0),
        _timed("sa-rl", "metaworld/faucet-open", 600.0),
        _timed("bia-ilfd", "metaworld/window-close", 50.0),
        _timed("pa-ad", "metaworld/window-close", None),
    ]
    (a, b, c, bia, untimed) = leave_one_out(jobs)
    assert a == (pytest.approx(400.0), True) and b == (pytest.approx(350.0), True) and c == (pytest.approx(150.0), True)
    assert bia == (pytest.approx(200.0), False)  # the SA-RL fits' median, approximate
    assert untimed[0] == pytest.approx(150.0) and not untimed[1]  # the median of all four fits
    assert leave_one_out([_timed("pa-ad", "mujoco/ant-negated", 10.0)]) == [(None, False)]


def test_recorded_jobs_count_each_named_artifact_once_timed_by_the_zoo(tmp_path):
    """Two records naming one victim: two evaluations and one victim training, timed by the zoo's
    manifest; an artifact the zoo does not list is a job with no time."""
    import json

    (tmp_path / "records").mkdir()
    config = {"scenario": "metaworld/window-close", "kind": "attack", "attack": "random", "protocol": {"episodes": 50}}
    for name, artifacts in (("a", {"victim": "v" * 64}), ("b", {"victim": "v" * 64, "adversary": "x" * 64})):
        record = {
            "scenario": "metaworld/window-close",
            "config": config,
            "artifacts": artifacts,
            "provenance": {"wall_time_s": 5.0},
        }
        (tmp_path / "records" / f"{name}.json").write_text(json.dumps(record))
    victim = {
        "key": "v" * 64,
        "job": "train_victim",
        "label": "train ppo victim on metaworld/window-close (seed 0)",
        "meta": {"defense": "ppo", "scenario": "metaworld/window-close", "budget": {"victim_steps": 1000}},
        "result": {"train_wall_time_s": 300.0},
    }
    (tmp_path / "zoo").mkdir()
    (tmp_path / "zoo" / "manifest.json").write_text(json.dumps({"artifacts": [victim]}))
    jobs = recorded_jobs(tmp_path, tmp_path / "zoo")
    assert sorted((j.kind, j.seconds) for j in jobs) == [
        ("evaluate", 5.0),
        ("evaluate", 5.0),
        ("fit_adversary", None),
        ("train_victim", 300.0),
    ]
    assert next(j for j in jobs if j.kind == "train_victim").units == 1000.0


def test_a_projection_prices_a_family_nothing_measured_and_scales_its_other_jobs():
    """benchmarks/fit_cost.py's projections of SA-RL and PA-AD on 16x16 RGB price those fits (marked
    approximate), scale BIA's 8x8 fit by their ratio to 8x8 (×4 and ×6: ×5), and give way to a
    measured fit of their class."""
    measured = Measurements()
    for attack, small, large in (("sa-rl", 10.0, 40.0), ("pa-ad", 20.0, 120.0)):
        _fit(measured, attack, "minigrid/empty-8x8-rgb", small)
        measured.add_projection(attack, "minigrid/empty-16x16-rgb", 1000, large)
    _fit(measured, "bia-ilfd", "minigrid/empty-8x8-rgb", 6.0)
    assert measured.rate(("fit_adversary", "pa-ad", "minigrid-rgb-16x16")) == (pytest.approx(0.12), False)
    rate, exact = measured.rate(("fit_adversary", "bia-ilfd", "minigrid-rgb-16x16"))
    assert not exact and rate == pytest.approx(0.006 * 5)
    _fit(measured, "pa-ad", "minigrid/empty-16x16-rgb", 90.0)
    assert measured.rate(("fit_adversary", "pa-ad", "minigrid-rgb-16x16")) == (pytest.approx(0.09), True)


def test_projections_are_read_from_a_results_folder_and_a_broken_one_is_skipped(tmp_path):
    folder = tmp_path / "published" / FIT_COST_DIR
    folder.mkdir(parents=True)
    (folder / "minigrid-empty-16x16-rgb.json").write_text(
        json.dumps(
            {
                "scenario": "minigrid/empty-16x16-rgb",
                "budget": "quick",
                "attacks": {"pa-ad": {"adversary_steps": 300000, "projected_s": 18000.0}, "sa-rl": {"oops": 1}},
            }
        )
    )
    (folder / "broken.json").write_text("{")
    measured = Measurements.gather(None, None, tmp_path / "published")
    assert measured.projected == {("fit_adversary", "pa-ad", "minigrid-rgb-16x16"): [pytest.approx(0.06)]}
    assert measured.rates == {}


def test_an_under_trained_victim_is_priced_for_the_steps_it_trains():
    """MuJoCo setting A trains a tenth of the budget's victim steps: its job costs a tenth of a
    fully trained victim's of the same family and defense."""
    from harness.core.protocol import Protocol
    from harness.pipeline.jobs import victim_job

    full = victim_job("ppo", {}, "mujoco/hopper-negated", "quick", 0, Protocol())
    measured = Measurements()
    measured.add("train_victim", full.spec, full.label, 1000.0)
    assert measured.expect(full)[1:] == (pytest.approx(1000.0), True)
    under = victim_job("ppo", {}, "mujoco/hopper-undertrained", "quick", 0, Protocol())
    assert measured.expect(under)[1:] == (pytest.approx(100.0), True)


def test_an_interrupted_training_is_priced_for_the_steps_it_has_left(tmp_path):
    """A snapshot in the cache (100 steps in 50 s) prices its own job for the steps it has left at
    its rate, and its class's other jobs at that rate, as a measurement would."""
    from harness.sb3.checkpoint import Checkpoint, Resumed

    spec = {"defense": "tdrt", "scenario": "minigrid/empty-8x8-rgb", "budget": {"victim_steps": 10000}}
    stopped = Job("train_victim", {**spec, "seed": 0}, label="train tdrt victim on minigrid/empty-8x8-rgb (seed 0)")
    fresh = Job("train_victim", {**spec, "seed": 1}, label="train tdrt victim on minigrid/empty-8x8-rgb (seed 1)")
    Checkpoint(tmp_path / stopped.key[:2] / f".ckpt-{stopped.key}.pt").write({"steps": 100}, Resumed(), 50.0)
    measured = Measurements.gather(tmp_path, None)
    _, units = cost_class("train_victim", spec)
    assert units > 100
    expected = expected_seconds([stopped, fresh], measured)
    assert expected == {stopped.key: pytest.approx(0.5 * (units - 100)), fresh.key: pytest.approx(0.5 * units)}
    assert measured.expect(fresh)[2]  # measured, not approximate
    assert Measurements.gather(None, None).expect(stopped)[1] is None  # no cache: no snapshot, nothing measured


def test_a_class_timed_on_another_cpu_only_is_scaled_by_the_jobs_timed_on_both():
    """On an AVX2 machine a PPO victim took 1.6× its AVX512 time and an evaluation 3×: a TDRT
    victim timed on AVX512 only is priced at its time ×1.6 (trainings scale by trainings), said so
    in the estimate, not counted approximate; a CPU with no job timed on both is left unscaled."""
    from harness.pipeline.estimate import estimate

    measured = Measurements(here="AVX2")
    spec = {"scenario": "metaworld/window-close", "budget": {"victim_steps": 1000}}
    measured.add("train_victim", {**spec, "defense": "ppo"}, "", 1000.0, "AVX512")
    measured.add("train_victim", {**spec, "defense": "ppo"}, "", 1600.0, "AVX2")
    measured.add("train_victim", {**spec, "defense": "tdrt"}, "", 2000.0, "AVX512")
    episodes = {"scenario": "metaworld/window-close", "kind": "clean", "protocol": {"episodes": 50}}
    measured.add("evaluate", episodes, "", 10.0, "AVX512")
    measured.add("evaluate", episodes, "", 30.0, "AVX2")
    tdrt = ("train_victim", "tdrt", "metaworld")
    assert measured.elsewhere(tdrt) == ["AVX512"] and measured.elsewhere(("train_victim", "ppo", "metaworld")) == []
    assert measured.speedup("AVX512", "train_victim") == pytest.approx(1.6)
    assert measured.speedup("AVX512", "evaluate") == pytest.approx(3.0)
    alone_eval = Measurements(here="AVX2")  # evaluations timed on both say nothing of a training
    alone_eval.add("evaluate", episodes, "", 10.0, "AVX512")
    alone_eval.add("evaluate", episodes, "", 30.0, "AVX2")
    assert alone_eval.speedup("AVX512", "train_victim") is None
    assert measured.rate(tdrt) == (pytest.approx(3.2), False)
    job = Job("train_victim", {**spec, "defense": "tdrt"}, label="train tdrt victim on metaworld/window-close")
    cost = estimate([job], measured, 1, 1)
    assert cost.per_kind["train_victim"] == pytest.approx(3200.0) and not cost.approximate
    assert "this machine: AVX2" in cost.text() and "AVX512, steps ×1.60" in cost.text()
    alone = Measurements(here="AVX2")
    alone.add("train_victim", {**spec, "defense": "tdrt"}, "", 2000.0, "AVX512")
    assert alone.rate(tdrt) == (pytest.approx(2.0), False)
    assert "unscaled (no job timed on both)" in estimate([job], alone, 1, 1).text()
    ignoring = Measurements()  # no CPU of its own: every time counts as timed here
    ignoring.add("train_victim", {**spec, "defense": "tdrt"}, "", 2000.0, "AVX512")
    assert ignoring.rate(tdrt) == (pytest.approx(2.0), True)


def test_an_artifact_without_its_cpu_takes_that_of_the_earliest_record_naming_it(tmp_path):
    """A zoo entry built before artifacts kept their hardware is timed on the CPU of the first
    record naming it (the run that built it), not of a later run that reused it; an entry's own
    ``hardware`` wins."""
    (tmp_path / "published" / "records").mkdir(parents=True)
    for name, created, cpu in (
        ("a", "2026-12-01T00:00:00+00:00", "AVX512"),
        ("b", "2026-12-02T00:00:00+00:00", "AVX2"),
    ):
        record = {
            "created": created,
            "config": {"scenario": "metaworld/window-close", "kind": "clean", "protocol": {"episodes": 50}},
            "artifacts": {"victim": "v" * 64},
            "provenance": {"wall_time_s": 5.0, "hardware": {"cpu_capability": cpu}},
        }
        (tmp_path / "published" / "records" / f"{name}.json").write_text(json.dumps(record))
    meta = {"scenario": "metaworld/window-close", "budget": {"victim_steps": 1000}}
    entries = [
        {"key": "v" * 64, "job": "train_victim", "meta": {**meta, "defense": "ppo"}, "seconds": 1000.0},
        {"key": "w" * 64, "job": "train_victim", "meta": {**meta, "defense": "tdrt"}, "seconds": 3000.0,
         "hardware": {"cpu_capability": "AVX2"}},
    ]  # fmt: skip
    (tmp_path / "zoo").mkdir()
    (tmp_path / "zoo" / "manifest.json").write_text(json.dumps({"artifacts": entries}))
    measured = Measurements.gather(None, tmp_path / "zoo", tmp_path / "published", here="AVX2")
    assert measured.foreign["AVX512"][("train_victim", "ppo", "metaworld")] == [pytest.approx(1.0)]
    assert measured.rates[("train_victim", "tdrt", "metaworld")] == [pytest.approx(3.0)]
    assert measured.rates[("evaluate", "clean", "metaworld")] == [pytest.approx(0.1)]


def test_a_time_of_unknown_cpu_prices_jobs_here_but_not_the_speed_ratio():
    measured = Measurements(here="AVX2")
    spec = {"scenario": "metaworld/window-close", "budget": {"victim_steps": 1000}, "defense": "ppo"}
    measured.add("train_victim", spec, "", 1000.0, "AVX512")
    measured.add("train_victim", spec, "", 1200.0)  # an old artifact: its CPU unknown
    assert measured.rate(("train_victim", "ppo", "metaworld")) == (pytest.approx(1.2), True)
    assert measured.speedup("AVX512", "train_victim") is None


def test_a_cache_entry_copied_from_the_zoo_is_not_a_measurement():
    """Its build took milliseconds (the copy) on this machine; the zoo's entry times its job."""
    measured = Measurements(here="AVX2")
    meta = {"job": "collect_demos", "scenario": "metaworld/window-close", "episodes": 20}
    copied = {"meta": {**meta, "from_zoo": {"command": "bench run …"}}, "result": {"episodes": 20}}
    measured.add_manifest({**copied, "built": {"seconds": 0.001, "hardware": {"cpu_capability": "AVX2"}}})
    assert measured.rates == {} and measured.foreign == {}
    measured.add_manifest({"meta": meta, "result": {"episodes": 20}, "built": {"seconds": 6.0}})
    assert measured.rates == {("collect_demos", "demos", "metaworld"): [pytest.approx(0.3)]}
