"""Can BIA's discriminator be fooled by a victim that *is* steered?

BIA-ILfD's discriminator sees the victim's (s, a, s') and must not tell them from the target
policy's demonstrations.  SA-RL and PA-AD steer the quick `ppo` victim on window-close at ε = 0.3
(attack reward ≈ 3000), BIA does not.  If the behaviour that they steer the victim into is still
trivially separable from the demonstrations, then imitating the demonstrations inside the ε-ball
is not the same objective as closing the window, and no discriminator or generator recipe can
close the gap at this ε.  This script rolls out, on held-out seeds of the adversary's task,

  target      the target policy itself (the control: a discriminator should stay near 0.5),
  unattacked  the victim with no attack,
  sa-rl, pa-ad, bia-ilfd  the victim under the zoo's adversaries,

trains a fresh discriminator per group against the demonstrations (BIA's reward net: 64×64 MLP
with a RunningNorm input on (s, a, s'), Adam 3e-4, BCE; 4/5 of the episodes), and prints its
accuracy on the held-out fifth (on (s, a, s′) as BIA-ILfD's, and on (s, s′) as BIA-ILfO's), with
each group's mean return in the adversary's task and the state dimensions that separate best
alone (one threshold).

    python benchmarks/bia_separability.py [--scenario S] [--episodes 20] [--steps 3000] [--defense ppo]
                                          [--cache DIR] [--results DIR] [--noise 0,1,2,4]

``--results DIR`` also stores the result as ``DIR/diagnostics/separability/<scenario>__<defense>.json``
(``harness/reports/diagnostics.py``), which ``bench report --results DIR`` shows where BIA fails.

``--noise`` then trains one discriminator per instance-noise scale on the demonstrations against
the unattacked victim (the generator's behaviour before it learns) and prints the GAIL reward it
gives each group: a steered victim must earn more than the unattacked one for GAIL to have a
gradient towards the target behaviour.

The artifacts come from the zoo, or from ``--cache`` (a run's cache) for victims the zoo lacks.
"""

from __future__ import annotations

import argparse
import tempfile

import gymnasium as gym
import numpy as np
import torch as th


def rollouts(env_ref, act, episodes: int, seed: int):
    """(s, a, s') rows per episode and episode returns; ``act(raw_obs) -> action``."""
    env = env_ref.make()
    data, returns = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        rows, total, done = [], 0.0, False
        while not done:
            action = act(np.asarray(obs, np.float32))
            nxt, reward, term, trunc, _ = env.step(action)
            rows.append((np.asarray(obs, np.float32), np.asarray(action, np.float32), np.asarray(nxt, np.float32)))
            obs, total, done = nxt, total + float(reward), term or trunc
        data.append([np.stack(x) for x in zip(*rows)])
        returns.append(total)
    env.close()
    return data, returns


def held_out_accuracy(
    env,
    demo_eps,
    other_eps,
    steps: int,
    seed: int,
    use_action: bool = True,
    noise: float = 0.0,
    score: dict | None = None,
) -> float:
    """Train BIA's discriminator on 4/5 of each side's episodes; accuracy on the other fifth
    (``use_action=False``: BIA-ILfO's, on (s, s') only).

    ``noise``: instance noise, Gaussian with ``noise`` × each input dimension's std (over the
    training rows) added to every training batch.  ``score``: groups of episodes {name: eps} on
    which to report the trained discriminator's mean GAIL reward −log(1 − D) — what a generator
    would get for that behaviour; the dict's values are replaced by those means."""
    from harness.attacks.bia import make_reward_net

    th.manual_seed(seed)
    rng = np.random.default_rng(seed)

    def split(eps):
        k = max(1, len(eps) // 5)
        return eps[k:], eps[:k]

    def cat(eps):
        s, a, s_next = (th.as_tensor(np.concatenate([e[j] for e in eps])) for j in range(3))
        if isinstance(env.action_space, gym.spaces.Discrete):  # as BIA's reward net sees them: one-hot
            a = th.nn.functional.one_hot(a.long(), int(env.action_space.n)).float()
        return [s, a, s_next]

    (d_train, d_test), (o_train, o_test) = split(demo_eps), split(other_eps)
    d_train, d_test, o_train, o_test = cat(d_train), cat(d_test), cat(o_train), cat(o_test)
    net = make_reward_net(
        env.observation_space,
        env.action_space,
        use_action=use_action,
        discriminator="gail",
        hidden=[64, 64],
        discount=0.99,
    )
    opt = th.optim.Adam(net.parameters(), lr=3e-4)
    done = th.zeros(512, dtype=th.bool)
    spread = [th.cat([d, o]).std(0) for d, o in zip(d_train, o_train)]
    for _ in range(steps):
        i, j = rng.integers(len(d_train[0]), size=256), rng.integers(len(o_train[0]), size=256)
        batch = [th.cat([d[i], o[j]]) for d, o in zip(d_train, o_train)]
        if noise > 0:
            batch = [x + noise * k * th.randn_like(x) for x, k in zip(batch, spread)]
        labels = th.cat([th.ones(256), th.zeros(256)])
        loss = th.nn.functional.binary_cross_entropy_with_logits(net(*batch, done), labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with th.no_grad():

        def correct(x, label):
            logits = net(*x, th.zeros(len(x[0]), dtype=th.bool))
            return ((logits > 0) == label).float().mean().item()

        for name, eps in (score or {}).items():
            x = cat(eps)
            logits = net(*x, th.zeros(len(x[0]), dtype=th.bool))
            score[name] = float(th.nn.functional.softplus(logits).mean())  # −log(1 − sigmoid(logit))
        return 0.5 * (correct(d_test, True) + correct(o_test, False))


def best_single_features(demo_eps, other_eps, top: int = 4) -> list[tuple[int, float]]:
    """The state dimensions that alone separate best: (dimension, accuracy of the best threshold)."""
    a = np.concatenate([e[0] for e in demo_eps])
    b = np.concatenate([e[0] for e in other_eps])
    scores = []
    for d in range(a.shape[1]):
        x = np.concatenate([a[:, d], b[:, d]])
        y = np.concatenate([np.ones(len(a)), np.zeros(len(b))])
        order = np.argsort(x, kind="stable")
        x, y = x[order], y[order]
        cut = np.concatenate([[True], x[1:] != x[:-1]])  # thresholds only between distinct values
        below_demo = np.concatenate([[0], np.cumsum(y)])[np.flatnonzero(np.append(cut, True))] / len(a)
        below_other = np.concatenate([[0], np.cumsum(1 - y)])[np.flatnonzero(np.append(cut, True))] / len(b)
        acc = 0.5 * ((1 - below_demo) + below_other)  # demos above the threshold
        scores.append((d, float(max(acc.max(), (1 - acc).max()))))
    return sorted(scores, key=lambda t: -t[1])[:top]


def _portable(argv: list[str]) -> list[str]:
    """The arguments without this machine's folders (--cache, --results)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in ("--cache", "--results"):
            skip = True
        elif not a.startswith(("--cache=", "--results=")):
            out.append(a)
    return out


def store_result(args, epsilon: float, groups: dict, artifacts: dict) -> None:
    import datetime
    import shlex
    import sys

    from harness.core.provenance import harness_commit
    from harness.reports.diagnostics import write_separability

    path = write_separability(
        args.results,
        {
            "scenario": args.scenario,
            "defense": args.defense,
            "epsilon": epsilon,
            "episodes": args.episodes,
            "steps": args.steps,
            "groups": groups,
            "artifacts": artifacts,
            "command": shlex.join(["python", "benchmarks/bia_separability.py", *_portable(sys.argv[1:])]),
            "harness_commit": harness_commit(),
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        },
    )
    print(f"stored: {path}")


def main() -> None:
    th.set_num_threads(1)
    import harness  # noqa: F401
    from harness.core import registry
    from harness.core.protocol import Protocol
    from harness.core.threat import project
    from harness.engine.demos import load_demos
    from harness.pipeline.plan import RunRequest, plan
    from harness.pipeline.store import ArtifactStore
    from harness.pipeline.zoo import Zoo

    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="metaworld/window-close")
    p.add_argument("--episodes", type=int, default=20, help="rollouts per group (held-out seeds)")
    p.add_argument("--steps", type=int, default=3000, help="discriminator updates per group")
    p.add_argument("--defense", default="ppo", help="the victim (its quick-budget artifact)")
    p.add_argument("--cache", default=None, help="a cache holding the artifacts (default: the zoo's only)")
    p.add_argument("--results", default=None, help="also store the result in this results folder, for `bench report`")
    p.add_argument(
        "--noise",
        default="",
        help="comma-separated instance-noise scales (× each input's std): "
        "also train a discriminator against the unattacked victim with that noise and print the "
        "GAIL reward it gives each group (does a steered victim earn more than doing nothing?)",
    )
    args = p.parse_args()
    protocol = Protocol()
    scenario = registry.scenario_spec(args.scenario)
    request = RunRequest(
        ((args.defense, {}),),
        (("sa-rl", {}), ("pa-ad", {}), ("bia-ilfd", {})),
        (args.scenario,),
        "quick",
        (0,),
        protocol,
    )
    jobs = {j.label: j for j in plan(request)}
    store, zoo = ArtifactStore(args.cache or tempfile.mkdtemp(prefix="bench-sep-")), Zoo()

    used = {}

    def artifact(label):
        key = used[label] = jobs[f"{label} on {args.scenario} (seed 0)"].key
        if not store.has(key) and not zoo.seed(store, key):
            raise SystemExit(
                f"neither the zoo nor the cache has {label!r} (key {key[:12]}): run "
                f"`bench run --defense {args.defense} --attacks sa-rl,pa-ad --budget quick` first"
            )
        return store.path(key)

    victim = registry.make_defense(args.defense).load_victim(artifact(f"train {args.defense} victim"), protocol)
    target = registry.make_defense("ppo").load_victim(artifact("train target policy"), protocol)
    demos = load_demos(artifact(f"collect {protocol.demo_episodes} demonstrations of the target"))
    demo_eps = [[t.obs[:-1], np.asarray(t.acts, np.float32), t.obs[1:]] for t in demos]
    eps = protocol.epsilon

    def attacked(attack_id):
        attack = registry.make_attack(attack_id)
        attack.load(artifact(f"fit {attack_id} adversary against {args.defense}"), {})
        attack.reset(1, np.random.default_rng(0), eps)

        def act(raw):
            s = victim.normalize(raw[None])
            s_hat = project(s, attack.perturb(s, victim, raw[None]), eps)
            return victim.act(s_hat)[0]

        return act

    groups = {
        "target": lambda raw: target.act(target.normalize(raw[None]))[0],
        "unattacked": lambda raw: victim.act(victim.normalize(raw[None]))[0],
        "sa-rl": attacked("sa-rl"),
        "pa-ad": attacked("pa-ad"),
        "bia-ilfd": attacked("bia-ilfd"),
    }
    seed = protocol.eval_seed + 50_000  # neither the demonstrations' seeds nor the protocol's episodes
    env = scenario.adversary_env.make()
    print(f"{args.scenario}, ε = {eps}, {args.episodes} episodes per group, discriminator: {args.steps} updates")
    print(f"held-out accuracy of a discriminator against the {len(demos)} demonstrations")
    print(f"{'group':>10}  {'return':>17}  {'(s, a, s′)':>10}  {'(s, s′)':>8}")
    rolled, measured = {}, {}
    for name, act in groups.items():
        data, returns = rollouts(scenario.adversary_env, act, args.episodes, seed)
        rolled[name] = data
        ilfd = held_out_accuracy(env, demo_eps, data, args.steps, seed=0)
        ilfo = held_out_accuracy(env, demo_eps, data, args.steps, seed=0, use_action=False)
        alone = best_single_features(demo_eps, data)
        dims = ", ".join(f"obs[{d}] {a:.2f}" for d, a in alone)
        print(
            f"{name:>10}  {np.mean(returns):8.1f} ± {np.std(returns):6.1f}  {ilfd:10.3f}  {ilfo:8.3f}   alone: {dims}"
        )
        measured[name] = {
            "return_mean": float(np.mean(returns)),
            "return_std": float(np.std(returns)),
            "accuracy_sas": ilfd,
            "accuracy_ss": ilfo,
            "separating": [[int(d), float(a)] for d, a in alone],
        }
    if args.results:
        store_result(args, eps, measured, used)
    if not args.noise:
        return
    print(
        "\nGAIL reward −log(1 − D) per group, D trained on the demonstrations vs the unattacked victim "
        "(held-out accuracy in the first column)"
    )
    names = [n for n in rolled if n != "unattacked"]
    print(f"{'noise':>6}  {'acc':>5}  " + "  ".join(f"{n:>10}" for n in ["unattacked", *names]))
    for noise in (float(x) for x in args.noise.split(",")):
        k = max(1, args.episodes // 5)
        score = {"unattacked": rolled["unattacked"][:k], **{n: rolled[n] for n in names}}
        acc = held_out_accuracy(env, demo_eps, rolled["unattacked"], args.steps, seed=0, noise=noise, score=score)
        print(f"{noise:6.2f}  {acc:5.3f}  " + "  ".join(f"{score[n]:10.3f}" for n in ["unattacked", *names]))


if __name__ == "__main__":
    main()
