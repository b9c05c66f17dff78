"""Learning curves of learned adversaries (harness/engine/curves.py)."""

import dataclasses
import json

import numpy as np

from harness.engine.curves import still_rising


def _points(values):
    return [{"steps": 1000 * (i + 1), "attack_reward": float(v)} for i, v in enumerate(values)]


def test_convergence_rule():
    assert still_rising(_points([1, 2, 3])) is None  # too few points to say
    assert still_rising(_points([430, 431, 429, 430, 431, 430, 429, 430])) is False  # flat
    assert still_rising(_points([430, 440, 600, 900, 1500, 2000, 2400, 2700])) is True  # SA-RL at 1M steps
    assert still_rising(_points([430, 1500, 2600, 2700, 2690, 2710, 2705, 2700])) is False  # a plateau


def test_curves_are_recorded_in_the_artifact_and_the_records(bench, tmp_path):
    from harness.results import iter_records

    rc, _, err = bench(
        "run",
        "--defense",
        "ppo",
        "--attacks",
        "random,sa-rl,bia-ilfo",
        "--suite",
        "smoke",
        "--budget",
        "smoke",
        "--episodes",
        "2",
        "--no-progress",
    )
    assert rc == 0, err
    records = {r["attack"]: r for r in iter_records(tmp_path / "results") if r["kind"] == "attack"}
    assert records["random"]["adversary"] is None
    for attack in ("sa-rl", "bia-ilfo"):
        adversary = records[attack]["adversary"]
        points = adversary["curve"]["points"]
        steps = [p["steps"] for p in points]
        assert len(points) >= 2 and steps == sorted(steps) and steps[-1] == adversary["training"]["timesteps"]
        assert all(np.isfinite(p["attack_reward"]) and p["action_std"] > 0 for p in points)
        assert adversary["curve"]["seeds"][0] >= 100_000  # never the protocol's evaluation episodes
        assert adversary["still_rising"] in (True, False, None) and "rule" in adversary["curve"]
        (curve_file,) = (tmp_path / "cache").rglob(f"{adversary['key']}/curve.json")
        assert json.loads(curve_file.read_text())["points"] == points
    assert all("disc_acc" in p for p in records["bia-ilfo"]["adversary"]["curve"]["points"])

    # a record whose adversary was still rising is marked in the tables and on the page
    from harness.reports.leaderboard import write_leaderboard
    from harness.reports.tables import Results
    from harness.results import load_episodes, load_records, record_path

    marked = records["sa-rl"]
    marked["adversary"]["still_rising"] = marked["adversary"]["curve"]["still_rising"] = True
    record_path(tmp_path / "results", marked).write_text(json.dumps(marked))
    results = Results(load_records(tmp_path / "results"), load_episodes(tmp_path / "results"), standard_only=False)
    assert results.cell("smoke/point-reach", "attack", "ppo", "sa-rl").unconverged
    assert not results.cell("smoke/point-reach", "attack", "ppo", "random").unconverged
    write_leaderboard(tmp_path / "results", tmp_path / "site", any_protocol=True)
    page = (tmp_path / "site" / "scenario-smoke-point-reach.html").read_text()
    assert page.count('<svg class="curve"') == 2 and "not converged" in page  # a sparkline per learned cell
    figure = page[page.index('<figure class="curves">') :]  # and the curves drawn in full, one line each
    assert figure.count("<polyline") == 2 and "sa-rl (seed 0) — still rising" in figure


def test_recording_the_curve_does_not_change_the_adversary(tmp_path, monkeypatch):
    import torch
    from stable_baselines3 import PPO

    import harness.pipeline.runners as runners
    from harness.configs import load_budget
    from harness.core.protocol import Protocol
    from harness.pipeline.plan import RunRequest, plan
    from harness.pipeline.runners import JobContext, execute

    request = RunRequest((("ppo", {}),), (("sa-rl", {}),), ("smoke/point-reach",), "smoke", (0,), Protocol(episodes=2))
    jobs = [j for j in plan(request) if j.kind in ("train_victim", "fit_adversary")]
    params = {}
    for name, points in (("with", None), ("without", 0)):
        if points is not None:
            monkeypatch.setattr(
                runners, "load_budget", lambda n, f: dataclasses.replace(load_budget(n, f), curve_points=0)
            )
        ctx = JobContext(str(tmp_path / name), str(tmp_path / f"results-{name}"), show_progress=False)
        for job in jobs:
            execute(job, ctx)
        folder = ctx.store.path(jobs[-1].key)
        assert (folder / "curve.json").exists() == (points is None)
        params[name] = PPO.load(folder / "adversary.zip", device="cpu").policy.state_dict()
    assert all(torch.equal(params["with"][k], params["without"][k]) for k in params["with"])


def test_episode_noise_is_not_a_rising_curve():
    noisy = [
        {"steps": i, "attack_reward": v, "attack_reward_std": 1.2}
        for i, v in enumerate([-36.78, -36.77, -36.75, -36.74])
    ]  # 2-episode points on the smoke scenario
    assert still_rising(noisy, episodes=2) is False
    sharp = [{"steps": i, "attack_reward": v, "attack_reward_std": 50.0} for i, v in enumerate([430, 600, 1400, 2700])]
    assert still_rising(sharp, episodes=5) is True
