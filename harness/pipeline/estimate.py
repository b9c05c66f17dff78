"""What a planned run will cost, estimated from what earlier runs measured (``bench run --dry-run``).

Every built artifact keeps its job's spec and wall time (the cache's and the zoo's manifests:
``result.train_wall_time_s`` for trainings, ``built.seconds`` — in the zoo ``seconds`` — for the rest) and every record its
evaluation's wall time (``provenance.wall_time_s``).  A job to run is matched to those
measurements by its *cost class* — job kind, the plugin that does the work (defense, attack,
``target``, ``demos``, or the evaluated cell's kind) and the scenario family — and the class's
seconds per unit of work (training steps — a victim's: the budget's times the share its scenario
trains —, or episodes) are scaled to the job's size: the median
over the measurements, so one run on a loaded machine does not decide it.  A class with no
measurement is *scaled*: the plugin's rate in another family times what that family change costs
the plugins measured in both (an RGB MiniGrid fit costs its coordinate fit times what the CNN costs
SA-RL and PA-AD, the median of their ratios; a plugin that tracks this one across two or more
families prices it alone), marked approximate.  Failing that it falls back to
the same kind and family under any plugin (also approximate), else it is counted as unmeasured and
named.

A family too costly to run here can still be priced from a *projection*: ``benchmarks/fit_cost.py``
times a short fit apart from its learning curve and stores what a whole fit at the budget would take
(``<results>/diagnostics/fit_cost/*.json``, :data:`FIT_COST_DIR`).  A projection prices its own
class, and scales the family's other classes as a measurement would, but only where nothing of the
class was measured, and always marked approximate.

A training interrupted part-way (its snapshot in the cache, :mod:`harness.sb3.checkpoint`) is
priced for the steps it has left at the rate it ran so far, and that rate counts as a measurement
of its class: a long fit stopped at the end of a session prices itself, and its siblings, from
what it did.

A measurement keeps the CPU it was timed on (its ``cpu_capability``: a record's
``provenance.hardware``, an artifact's ``built.hardware`` — in the zoo ``hardware`` —, else that
of the earliest record naming the artifact, which the run that built it wrote).  Measured on
another CPU than this machine's only, a class is priced from those times times the ratio of this
machine's times to that CPU's over the classes of its unit timed on both (their median; trainings
and evaluations apart), and said so: the same victim trains 1.5–1.9× slower on an AVX2 core than
on an AVX512 one.

The figures are wall seconds on the machine (and at the load) where they were measured; a job
keeps its share of the cores (:mod:`harness.core.cores`), so CPU time is its wall time × the cores
per job, and the run's wall time is the total spread over the jobs that run at a time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
import statistics
from pathlib import Path
from typing import Any, Iterable

from harness.pipeline.jobs import Job
from harness.pipeline.store import ArtifactStore

_ON = re.compile(r" on (\S+)")


_GRID = re.compile(r"(\d+x\d+)-rgb$")

FIT_COST_DIR = Path("diagnostics") / "fit_cost"
"""Where a results folder keeps ``benchmarks/fit_cost.py``'s projections, one JSON file per
scenario: ``{"scenario", "budget", "attacks": {attack id: {"adversary_steps", "projected_s", …}}}``."""


def family(scenario: str | None) -> str:
    """The cost family of a scenario id: its suite prefix, RGB MiniGrid apart (a CNN) and by grid
    size (its frames grow with the grid: 16x16's have four times 8x8's pixels)."""
    if not scenario:
        return "?"
    prefix = scenario.split("/")[0]
    grid = _GRID.search(scenario)
    return f"{prefix}-rgb-{grid.group(1)}" if grid else prefix


def _unit(kind: str) -> str:
    """What a job kind's work is counted in: training steps, or episodes (whose length follows
    the behaviour, so an evaluation's family change says little of a training's)."""
    return "episodes" if kind in ("evaluate", "collect_demos") else "steps"


def _stem(fam: str) -> str:
    """A cost family without its grid size (``minigrid-rgb``); a family without one is its own stem."""
    return re.sub(r"-\d+x\d+$", "", fam)


def _victim_steps_fraction(scenario: str | None) -> float:
    """The share of the budget's victim steps the scenario trains (under 1 for the paper's
    deliberately under-trained victims); 1 for a scenario this checkout does not know."""
    from harness.core import registry
    from harness.core.errors import BenchError

    try:
        return registry.scenario_spec(scenario).victim_steps_fraction if scenario else 1.0
    except BenchError:
        return 1.0


def cost_class(kind: str, spec: dict[str, Any], label: str = "") -> tuple[tuple[str, str, str], float]:
    """``((job kind, plugin, family), units of work)`` of a job from its spec (or an artifact's meta)."""
    match = _ON.search(label)
    fam = family(spec.get("scenario") or (match.group(1) if match else None))
    budget = spec.get("budget") if isinstance(spec.get("budget"), dict) else {}
    if kind == "train_victim":
        steps = float(budget.get("victim_steps") or 1) * _victim_steps_fraction(spec.get("scenario"))
        return (kind, str(spec.get("defense")), fam), steps
    if kind == "train_target":
        return (kind, "target", fam), float(budget.get("target_steps") or 1)
    if kind == "fit_adversary":
        return (kind, str(spec.get("attack")), fam), float(spec.get("adversary_steps") or 1)
    if kind == "collect_demos":
        return (kind, "demos", fam), float(spec.get("episodes") or 1)
    episodes = (spec.get("protocol") or {}).get("episodes") or 50
    return (kind, str(spec.get("attack") or spec.get("kind")), fam), float(episodes)


@dataclasses.dataclass
class Measurements:
    """Seconds per unit of work, per cost class, from a cache, a zoo and a results folder."""

    rates: dict[tuple[str, str, str], list[float]] = dataclasses.field(default_factory=dict)
    projected: dict[tuple[str, str, str], list[float]] = dataclasses.field(default_factory=dict)
    """Rates projected by ``benchmarks/fit_cost.py`` (:data:`FIT_COST_DIR`), not measured whole."""
    foreign: dict[str, dict[tuple[str, str, str], list[float]]] = dataclasses.field(default_factory=dict)
    """Rates timed on another CPU than :attr:`here`, by that CPU's capability."""
    here: str | None = None
    """This machine's CPU capability (None: every measurement counts as timed here)."""
    timed_here: dict[tuple[str, str, str], list[float]] = dataclasses.field(default_factory=dict)
    """The rates known to be timed on :attr:`here` (``rates`` adds those of unknown CPU), the
    speed ratios' side of this machine."""
    cache: Path | None = None
    """The cache whose training snapshots price the jobs they belong to (None: no snapshots)."""
    _snapshots: dict[str, tuple[float, float] | None] = dataclasses.field(default_factory=dict, repr=False)
    _counted: set[str] = dataclasses.field(default_factory=set, repr=False)

    def snapshot(self, key: str) -> tuple[float, float] | None:
        """(steps done, wall seconds spent) of the interrupted training ``key`` in the cache, or None."""
        if key not in self._snapshots:
            self._snapshots[key] = None
            path = ArtifactStore(self.cache).checkpoint_path(key) if self.cache and self.cache.is_dir() else None
            if path is not None and path.is_file():
                from harness.sb3.checkpoint import Checkpoint

                state = Checkpoint(path).load() or {}
                steps, wall = float(state.get("steps") or 0), float(state.get("wall_time_s") or 0)
                if steps > 0 and wall > 0:
                    self._snapshots[key] = steps, wall
        return self._snapshots[key]

    def count_snapshots(self, jobs: Iterable[Job]) -> None:
        """Add the rate of each of ``jobs`` that has a snapshot to its class's measurements (once)."""
        for job in jobs:
            done = self.snapshot(job.key) if job.key not in self._counted else None
            if done is not None:
                self._counted.add(job.key)
                cls, _ = cost_class(job.kind, job.spec, job.label)
                self.rates.setdefault(cls, []).append(done[1] / done[0])

    def add(self, kind: str, spec: dict[str, Any], label: str, seconds: float | None, cpu: str | None = None) -> None:
        """A job that took ``seconds`` on a CPU of capability ``cpu`` (None: not known, counted as here)."""
        if not seconds or seconds <= 0:
            return
        cls, units = cost_class(kind, spec, label)
        rates = self.rates if cpu is None or self.here is None or cpu == self.here else self.foreign.setdefault(cpu, {})
        rates.setdefault(cls, []).append(seconds / units)
        if cpu is not None and cpu == self.here:
            self.timed_here.setdefault(cls, []).append(seconds / units)

    def speedup(self, cpu: str, kind: str) -> float | None:
        """How many times slower this machine ran what was also timed on ``cpu``: the median over
        the classes counted in ``kind``'s unit (trainings, or evaluations: a CPU change costs them
        differently) timed on both (known to be, here) of their ratio; None without one."""
        there = self.foreign.get(cpu, {})
        both = [c for c in there if c in self.timed_here and _unit(c[0]) == _unit(kind)]
        ratios = [statistics.median(self.timed_here[c]) / statistics.median(there[c]) for c in both]
        return statistics.median(ratios) if ratios else None

    def elsewhere(self, cls: tuple[str, str, str]) -> list[str]:
        """The CPUs ``cls`` was timed on when this machine never ran it (empty: it did, or nothing did)."""
        return [] if cls in self.rates else sorted(cpu for cpu, rates in self.foreign.items() if cls in rates)

    def add_projection(self, attack: str, scenario: str, adversary_steps: int, seconds: float) -> None:
        """A fit of ``attack`` on ``scenario`` projected to take ``seconds`` for ``adversary_steps``."""
        if seconds and seconds > 0:
            cls, units = cost_class(
                "fit_adversary", {"attack": attack, "scenario": scenario, "adversary_steps": adversary_steps}
            )
            self.projected.setdefault(cls, []).append(seconds / units)

    def _known(self) -> dict[tuple[str, str, str], list[float]]:
        """Every class's rates: its measurements, else its projections."""
        return {**self.projected, **self.rates}

    def add_manifest(self, manifest: dict[str, Any], cpu: str | None = None) -> None:
        """An artifact's manifest (the cache's or a zoo entry); ``cpu``: where it was built, if
        the manifest does not say.  A cache entry copied from the zoo counts for nothing: its
        build took the copy's milliseconds on this machine, and the zoo's entry holds its job's time."""
        meta = manifest.get("meta") or {}
        if meta.get("from_zoo"):
            return
        result = manifest.get("result") or {}
        built = manifest.get("built")
        built = built if isinstance(built, dict) else {}
        seconds = result.get("train_wall_time_s") or built.get("seconds") or manifest.get("seconds")  # a zoo entry's
        hardware = built.get("hardware") or manifest.get("hardware")
        cpu = (hardware.get("cpu_capability") if isinstance(hardware, dict) else None) or cpu
        kind = manifest.get("job") or meta.get("job")
        if kind:
            self.add(kind, meta, manifest.get("label", ""), seconds, cpu)

    def rate(self, cls: tuple[str, str, str]) -> tuple[float, bool] | None:
        """(median seconds per unit, exact class?) or None when nothing comparable was measured."""
        if cls in self.rates:
            return statistics.median(self.rates[cls]), True
        cpus = self.elsewhere(cls)
        if cpus:
            factors = {cpu: self.speedup(cpu, cls[0]) or 1.0 for cpu in cpus}
            return statistics.median(r * factors[cpu] for cpu in cpus for r in self.foreign[cpu][cls]), False
        if cls in self.projected:
            return statistics.median(self.projected[cls]), False
        scaled = self._scaled(cls)
        if scaled is not None:
            return scaled, False
        near = [r for (kind, _, fam), rates in self._known().items() if kind == cls[0] and fam == cls[2] for r in rates]
        return (statistics.median(near), False) if near else None

    def _scaled(self, cls: tuple[str, str, str]) -> float | None:
        """The plugin's rate in another family × (another job's rate here / its rate there), from
        the jobs of the same kind measured in this family and another where the plugin was, else
        from jobs of any kind (the family change costs a victim's training what it costs a
        target's); None without one.  Where some of those jobs share two or more families with the
        plugin, the one whose cost tracks the plugin's most closely (the narrowest spread of their
        ratios) prices it alone, from the median of its ratios; otherwise the median over every
        pair of a job and a family.  The plugin's *sibling* families (the same frames at another
        grid size) come first, alone, when a job was measured in one of them and here: 8x8 RGB,
        not the coordinate suites, says what 16x16 RGB costs a regulariser that grows with the CNN."""
        kind, plugin, fam = cls
        median = {c: statistics.median(r) for c, r in self._known().items()}
        anywhere = {f: r for (k, p, f), r in median.items() if k == kind and p == plugin and f != fam}
        siblings = {f: r for f, r in anywhere.items() if _stem(f) == _stem(fam)}
        for there, same_kind in ((siblings, True), (siblings, False), (anywhere, True), (anywhere, False)):
            ratios: dict[tuple[str, str], list[float]] = {}
            for k, p, g in median:
                if g == fam and (k, p) != (kind, plugin) and (k == kind) == same_kind and _unit(k) == _unit(kind):
                    shared = [rate / median[k, p, f] for f, rate in there.items() if (k, p, f) in median]
                    if shared:
                        ratios[k, p] = shared
            spread = {job: math.log(max(r) / min(r)) for job, r in ratios.items() if len(r) >= 2}
            if spread:
                tightest = min(spread, key=spread.__getitem__)
                return median[(*tightest, fam)] * statistics.median(ratios[tightest])
            guesses = [median[(*job, fam)] * r for job, shared in ratios.items() for r in shared]
            if guesses:
                return statistics.median(guesses)
        return None

    def expect(self, job: Job) -> tuple[str, float | None, bool]:
        """(its cost class as text, the job's expected wall seconds or None when nothing comparable
        was measured, whether the class itself was measured)."""
        cls, units = cost_class(job.kind, job.spec, job.label)
        done = self.snapshot(job.key)
        if done is not None:  # the steps it has left, at its own rate so far
            steps, wall = done
            return " ".join(cls), wall / steps * max(units - steps, 0.0), True
        found = self.rate(cls)
        if found is None:
            return " ".join(cls), None, False
        return " ".join(cls), found[0] * units, found[1]

    @classmethod
    def gather(
        cls, cache: str | Path | None, zoo: str | Path | None, *results: str | Path | None, here: str | None = None
    ) -> "Measurements":
        """The measurements of a cache, a zoo and any number of results folders (each may be None),
        compared with the CPU capability ``here`` (None: every measurement counts as timed here)."""
        out = cls(cache=Path(cache) if cache else None, here=here)
        built_on: dict[str, tuple[str, str]] = {}  # artifact key -> (earliest record naming it, its CPU)
        seen: set[str] = set()
        for folder in results:
            records = Path(folder) / "records" if folder else None
            for path in records.glob("*.json") if records and records.is_dir() else ():
                if path.name in seen:  # the same record copied into two folders counts once
                    continue
                seen.add(path.name)
                record = _read(path) or {}
                spec = record.get("config") or {}
                provenance = record.get("provenance") or {}
                cpu = (provenance.get("hardware") or {}).get("cpu_capability")
                out.add("evaluate", spec, "", provenance.get("wall_time_s"), cpu)
                created = str(record.get("created") or "")
                for key in (record.get("artifacts") or {}).values() if cpu else ():
                    if key not in built_on or created < built_on[key][0]:
                        built_on[key] = created, cpu
        for root in (cache,):
            for path in Path(root).glob("*/*/manifest.json") if root and Path(root).is_dir() else ():
                manifest = _read(path) or {}
                out.add_manifest(manifest, built_on.get(str(manifest.get("key")), ("", None))[1])
        zoo_manifest = _read(Path(zoo) / "manifest.json") if zoo and Path(zoo).is_dir() else None
        for entry in (zoo_manifest or {}).get("artifacts", []) if isinstance(zoo_manifest, dict) else []:
            out.add_manifest(entry, built_on.get(str(entry.get("key")), ("", None))[1])
        for folder in results:
            projections = Path(folder) / FIT_COST_DIR if folder else None
            for path in sorted(projections.glob("*.json")) if projections and projections.is_dir() else ():
                data = _read(path)
                attacks = data.get("attacks") if isinstance(data, dict) else None
                for attack, figures in attacks.items() if isinstance(attacks, dict) else ():
                    with contextlib.suppress(KeyError, TypeError, ValueError):
                        out.add_projection(
                            attack, data["scenario"], int(figures["adversary_steps"]), float(figures["projected_s"])
                        )
        return out


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@dataclasses.dataclass
class Estimate:
    per_kind: dict[str, float]  # job kind -> wall seconds of its jobs, one after another
    counts: dict[str, int]
    unmeasured: dict[str, int]  # "kind plugin family" -> jobs with no measurement
    approximate: dict[str, int]  # likewise, estimated from other families or other plugins (above)
    cores_per_job: int
    workers: int
    elsewhere: dict[str, int] = dataclasses.field(default_factory=dict)  # "kind plugin family on CPU" -> jobs
    here: str | None = None  # this machine's CPU capability
    speedups: dict[str, float | None] = dataclasses.field(default_factory=dict)  # "CPU, kind" -> its ×

    @property
    def wall_s(self) -> float:
        return sum(self.per_kind.values()) / max(1, self.workers)

    def cpu_hours(self, seconds: float) -> float:
        return seconds * self.cores_per_job / 3600

    def text(self) -> str:
        lines = [
            f"estimated cost of the {sum(self.counts.values())} job(s) to run ({self.workers} at a time, "
            f"{self.cores_per_job} core(s) each; from the wall times measured in this cache, the zoo, "
            "the results and published/):"
        ]
        for kind, seconds in sorted(self.per_kind.items(), key=lambda kv: -kv[1]):
            lines.append(f"  {kind:<14} {self.counts[kind]:>4} job(s)  {_cpu(self.cpu_hours(seconds))}")
        lines.append(
            f"  total                    {_cpu(self.cpu_hours(sum(self.per_kind.values())))}, "
            f"~{_hours(self.wall_s)} wall"
        )
        if self.approximate:
            lines.append(
                "  approximate (no measurement of the plugin in its family; scaled from its other families "
                "by the plugins measured in both, else another plugin's in the family, or projected by "
                "benchmarks/fit_cost.py): " + ", ".join(f"{c} ×{n}" for c, n in sorted(self.approximate.items()))
            )
        if self.elsewhere:
            scales = ", ".join(
                f"{name} ×{factor:.2f}" if factor else f"{name} unscaled (no job timed on both)"
                for name, factor in sorted(self.speedups.items())
            )
            lines.append(
                f"  timed on another CPU only (this machine: {self.here}; scaled by how much slower it ran the "
                f"jobs timed on both — {scales}): " + ", ".join(f"{c} ×{n}" for c, n in sorted(self.elsewhere.items()))
            )
        if self.unmeasured:
            lines.append(
                "  no measurement (not in the totals): "
                + ", ".join(f"{c} ×{n}" for c, n in sorted(self.unmeasured.items()))
            )
        return "\n".join(lines)


def _cpu(hours: float) -> str:
    return f"{hours:7.2f} CPU-h" if hours >= 0.1 else f"{hours * 60:7.2f} CPU-min"


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.1f} min"


def expected_seconds(jobs: Iterable[Job], measured: Measurements) -> dict[str, float | None]:
    """Each job's expected wall seconds by its cost class (None: nothing comparable measured), the
    figures :func:`estimate` sums and the run's progress line counts down."""
    jobs = list(jobs)
    measured.count_snapshots(jobs)
    return {job.key: measured.expect(job)[1] for job in jobs}


def estimate(jobs: Iterable[Job], measured: Measurements, workers: int, cores: int) -> Estimate:
    """The cost of running ``jobs`` (those not yet done) with ``workers`` jobs at a time on ``cores``."""
    per_kind: dict[str, float] = {}
    counts: dict[str, int] = {}
    unmeasured: dict[str, int] = {}
    approximate: dict[str, int] = {}
    elsewhere: dict[str, int] = {}
    speedups: dict[str, float | None] = {}
    jobs = list(jobs)
    measured.count_snapshots(jobs)
    for job in jobs:
        counts[job.kind] = counts.get(job.kind, 0) + 1
        per_kind.setdefault(job.kind, 0.0)
        name, seconds, exact = measured.expect(job)
        if seconds is None:
            unmeasured[name] = unmeasured.get(name, 0) + 1
            continue
        cpus = (
            measured.elsewhere(cost_class(job.kind, job.spec, job.label)[0])
            if measured.snapshot(job.key) is None
            else []
        )
        if cpus:
            where = f"{name} on {'/'.join(cpus)}"
            elsewhere[where] = elsewhere.get(where, 0) + 1
            for cpu in cpus:
                speedups[f"{cpu}, {_unit(job.kind)}"] = measured.speedup(cpu, job.kind)
        elif not exact:
            approximate[name] = approximate.get(name, 0) + 1
        per_kind[job.kind] += seconds
    workers = max(1, workers)
    return Estimate(
        per_kind, counts, unmeasured, approximate, max(1, cores // workers), workers, elsewhere, measured.here, speedups
    )


@dataclasses.dataclass(frozen=True)
class TimedJob:
    """One job whose output a set of records uses, with the wall seconds it took there."""

    kind: str  # train_victim, train_target, collect_demos, fit_adversary or evaluate
    scenario: str
    cls: tuple[str, str, str]
    units: float
    seconds: float | None  # None: no time stored for it


def recorded_jobs(results: str | Path, zoo: str | Path) -> list[TimedJob]:
    """Every job the records of ``results`` rest on: each record's evaluation (timed by the
    record) and, once each, every artifact a record names (victim, target, demonstrations,
    adversary), timed by the zoo's manifest — an artifact the zoo does not list has no time."""
    entries = {}
    manifest = _read(Path(zoo) / "manifest.json")
    for entry in manifest.get("artifacts", []) if isinstance(manifest, dict) else []:
        entries[entry.get("key")] = entry
    jobs, artifacts = [], {}
    for path in sorted((Path(results) / "records").glob("*.json")):
        record = _read(path) or {}
        spec = record.get("config") or {}
        cls, units = cost_class("evaluate", spec)
        seconds = (record.get("provenance") or {}).get("wall_time_s")
        jobs.append(TimedJob("evaluate", str(record.get("scenario")), cls, units, seconds))
        for role, key in sorted((record.get("artifacts") or {}).items()):
            artifacts.setdefault(key, (role, str(record.get("scenario"))))
    kinds = {"victim": "train_victim", "target": "train_target", "demos": "collect_demos"}
    for key, (role, scenario) in sorted(artifacts.items()):
        entry = entries.get(key) or {}
        kind = entry.get("job") or kinds.get(role, "fit_adversary")
        cls, units = cost_class(kind, entry.get("meta") or {"scenario": scenario}, entry.get("label", ""))
        result = entry.get("result") or {}
        jobs.append(TimedJob(kind, scenario, cls, units, result.get("train_wall_time_s") or entry.get("seconds")))
    return jobs


def leave_one_out(jobs: list[TimedJob]) -> list[tuple[float | None, bool]]:
    """What :meth:`Measurements.expect` would have said of each timed job from the others' times
    alone ((None, False) when nothing else comparable was timed; the flag: its class measured)."""
    measured = Measurements()
    for job in jobs:
        if job.seconds:
            measured.rates.setdefault(job.cls, []).append(job.seconds / job.units)
    out: list[tuple[float | None, bool]] = []
    for job in jobs:
        own = job.seconds / job.units if job.seconds else None
        if own is not None:
            measured.rates[job.cls].remove(own)
            if not measured.rates[job.cls]:
                del measured.rates[job.cls]
        found = measured.rate(job.cls)
        out.append((None, False) if found is None else (found[0] * job.units, found[1]))
        if own is not None:
            measured.rates.setdefault(job.cls, []).append(own)
    return out


def recorded_cost(results: str | Path, zoo: str | Path) -> list[dict[str, Any]]:
    """The rows :func:`harness.reports.cost.write_cost` renders: per job the records rest on, its
    kind, scenario, stored wall seconds and the leave-one-out estimate of them."""
    jobs = recorded_jobs(results, zoo)
    return [
        {"kind": job.kind, "scenario": job.scenario, "seconds": job.seconds, "estimate": guess, "exact": exact}
        for job, (guess, exact) in zip(jobs, leave_one_out(jobs))
    ]
