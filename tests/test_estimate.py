"""The dry run's cost model (harness/pipeline/estimate.py) on measurements built by hand: which
measurement prices a job that no run of its own class measured."""

import pytest

from harness.pipeline.estimate import Measurements, family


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


def test_without_a_shared_plugin_of_its_kind_the_scale_comes_from_other_kinds():
    """A target on a new family where only a victim's training was measured on both: the victim's
    ratio prices it; with nothing measured in the family at all the job is unmeasured."""
    measured = Measurements()
    measured.add("train_target", {"scenario": "minigrid/empty-8x8-rgb", "budget": {"target_steps": 100}}, "", 50.0)
    for scenario, seconds in (("minigrid/empty-8x8-rgb", 10.0), ("minigrid/empty-16x16-rgb", 40.0)):
        measured.add(
            "train_victim", {"defense": "ppo", "scenario": scenario, "budget": {"victim_steps": 100}}, "", seconds
        )
    rate, exact = measured.rate(("train_target", "target", "minigrid-rgb-16x16"))
    assert not exact and rate == pytest.approx(0.5 * 4)
    assert measured.rate(("fit_adversary", "pa-ad", "minigrid-rgb-16x16")) is None


def test_with_nothing_to_scale_from_another_plugin_of_the_family_prices_the_job():
    measured = Measurements()
    _fit(measured, "sa-rl", "metaworld/window-close", 4.0)
    _fit(measured, "pa-ad", "metaworld/window-close", 8.0)
    rate, exact = measured.rate(("fit_adversary", "bia-ilfd", "metaworld"))
    assert not exact and rate == pytest.approx(0.006)
