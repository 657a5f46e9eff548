"""Monte Carlo runs of the scenarios through the calibrated detectors: what the IDS observes.

Each run varies what a test campaign would: the seed (noise, setpoint profile, bus phase), the
attack's magnitude around +10 % and its start, and the load's torque and timing. A run's record
holds only observations (alarm flags, delays, the context indicator around the first alarm) and
the ground truth it is judged by; the table is derived from records (table.py), never written.

Runs of one kind of attack go through the testbed in lockstep batches (sim/batch.py, equal to the
event simulator bit for bit) and their detectors' recursions run once per batch; where the
batch does not apply, runs go one by one, with the same records.
"""

from __future__ import annotations

import contextlib
import functools
import json
import multiprocessing
import os
import signal
import threading
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..detectors.artifact import ids_alarms, load_detectors, load_model, loop_signals
from ..detectors.detector import baseline_detector, decision_latency
from ..errors import InputError
from ..logs import SampledLog
from ..sim import sampled, scenario, simulate
from ..sim.batch import Unsupported, attack_kind, supports, takes_unattacked
from ..sim.many import simulate_batch
from ..sim.model_testbed import model_testbed
from ..sim.scenarios import LoadEpisode, default_magnitude
from ..sim.testbed import ideal_clocks, with_clocks
from ..system import SystemDescription, load_system, scenario_defaults, with_platform
from .table import PATTERN_WINDOW

__all__ = ["AFTERMATH", "ATTACK_SCENARIOS", "BATCH_RUNS", "BLAS_THREAD_VARIABLES", "CALENDAR_BATCH_RUNS", "LOAD_SPREAD",
           "MAGNITUDE_SPREAD", "MIN_BATCH", "MODEL_TESTBED", "RUN_DURATION", "SCENARIOS", "SIMULATED_IN_LOCKSTEP", "Campaign",
           "Evaluator", "LocalizeOptions", "RunSpec", "batches", "plan", "run_all", "truth"]

ATTACK_SCENARIOS = tuple(f"S{k}" for k in range(2, 14))
SCENARIOS = ("nominal", "S1") + ATTACK_SCENARIOS
# the paper's baseline is run as it always was: its first 5 s muted while its filter converges (the
# IDS itself is judged from the first sample, its filters starting time-varying); the context's quantile
# leaves the same start out (the context model's own transient)
BASELINE_WARMUP_SECONDS = 5.0
AFTERMATH = 40  # samples after an attack ends whose alarms are its consequence, not false alarms
RUN_DURATION = 30.0  # s
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
MAGNITUDE_SPREAD = 0.3  # attack magnitudes within +-30 % of the system's default (the DC motor: 7-13 %)
BATCH_RUNS = 100  # runs simulated in lockstep (a campaign worker peaks at 280 MB with 60 s runs)
CALENDAR_BATCH_RUNS = 600  # runs each on its own calendar (drifting clocks): a step's numpy cost is
# theirs to share; a batch of 400 takes a quarter less time a run than one of 200, and the unattacked
# runs joining a bias's 400 save a tenth more (a worker peaks at 1.1 GB with 600 masquerade runs of 60 s,
# 850 MB with 400, 610 MB with 600 others)
MIN_BATCH = 8  # a lockstep period costs about what 4-6 runs' events do one by one: fewer go one by one
SIMULATED_IN_LOCKSTEP = "in lockstep batches"
MODEL_TESTBED = "on the model-based testbed"
LOAD_SPREAD = 0.25  # load magnitudes within +-25 % of S1's (the DC motor: 0.3-0.5 N m)


@dataclass(frozen=True)
class RunSpec:
    """One Monte Carlo run: scenario, seed, duration, attack magnitude and window, and load."""

    scenario: str
    seed: int
    duration: float
    magnitude: float
    attack_window: tuple[float, float]
    load: tuple[float, float, float]  # (start, stop, torque); used when the scenario has a load
    held_out: bool  # True: judged by the table the other runs built


def _decimals(value: float, digits: int) -> int:
    """Decimals that keep `digits` significant digits of numbers near `value` (0.1, 4 -> 4)."""
    return digits - int(np.floor(np.log10(abs(value)))) - 1 if value else digits


def plan(runs: int, seed: int, scenarios: tuple[str, ...] = SCENARIOS, duration: float = RUN_DURATION,
         system: SystemDescription | None = None, magnitudes: dict[str, float] | None = None) -> list[RunSpec]:
    """`runs` runs per scenario, alternately building the table and held out for judging it;
    each attack's magnitude spread around `magnitudes`' (localize.sensitivity), else the system's
    default."""
    rng = np.random.default_rng(seed)
    load = scenario_defaults(system).load
    load_lo, load_hi = load * (1 - LOAD_SPREAD), load * (1 + LOAD_SPREAD)
    out = []
    for name in scenarios:
        default = (magnitudes or {}).get(name) or default_magnitude(name, system) or 0.10
        lo, hi = default * (1 - MAGNITUDE_SPREAD), default * (1 + MAGNITUDE_SPREAD)
        for i in range(runs):
            start = float(np.round(rng.uniform(duration / 3.0 - 3.0, duration / 3.0 + 3.0), 2))
            stop = float(np.round(start + duration / 3.0, 2))
            load_start = float(np.round(rng.uniform(duration / 10.0, duration / 5.0), 2))
            out.append(RunSpec(name, int(rng.integers(2 ** 31)), duration,
                               float(np.round(rng.uniform(lo, hi), _decimals(default, 4))), (start, stop),
                               (load_start, float(np.round(duration - load_start, 2)),
                                float(np.round(rng.uniform(load_lo, load_hi), _decimals(load, 3)))), bool(i % 2)))
    return out


def truth(system: SystemDescription, name: str) -> dict:
    """(target, class) of a scenario's attack and whether it runs under load."""
    scen = scenario(name, RUN_DURATION, system=system)
    if not scen.attacks:
        return {"target": None, "class": None, "load": bool(scen.loads)}
    attack = scen.attacks[0]
    measured = attack.signal in system.roles.plant_outputs or attack.signal in system.roles.context
    victim = next((e.role for e in system.ecus.values() if attack.signal in e.sends),
                  "sensor" if measured else "actuator")  # a system without ECUs: the attacked signal's kind
    target, klass = attack.target_and_class(victim)
    return {"target": target, "class": klass, "load": bool(scen.loads)}


class Evaluator:
    """Runs specs through the calibrated detectors (one per process when spread over jobs)."""

    def __init__(self, system_path: str, calibration: str, model: str, platform: tuple[str, ...] = (),
                 clocks: str | None = None, testbed: str = "physics"):
        self.system = with_platform(load_system(system_path), list(platform))
        if clocks is not None:
            self.system = with_clocks(self.system, clocks)
        self.model_testbed = model_testbed(self.system, calibration, model) if testbed == "model" else None
        self.model_data = load_model(model, self.system)
        self.detectors = load_detectors(calibration, self.system, self.model_data)
        pfa = float(json.loads(Path(calibration).read_text())["pfa"])
        plant = self.system.loops_by_kind()["plant"]
        self.baseline = baseline_detector(self.detectors[plant], pfa)
        self.warmup = int(round(BASELINE_WARMUP_SECONDS / self.system.sample_time))
        self.how: Counter[str] = Counter()

    def scenario_of(self, spec: RunSpec):
        """The testbed scenario of a run: its attack's magnitude and window, and its load."""
        scen = scenario(spec.scenario, spec.duration, spec.magnitude, spec.attack_window, system=self.system)
        if scen.loads:
            start, stop, torque = spec.load
            scen = replace(scen, loads=(LoadEpisode(start, stop, torque, ramp=scen.loads[0].ramp),))
        return scen

    def __call__(self, spec: RunSpec) -> dict:
        return self.records([spec], [self.simulated(spec)])[0]

    def simulated(self, spec: RunSpec) -> SampledLog:
        """One run's log, through the event simulator (or the model-based testbed)."""
        if self.model_testbed is not None:
            return self.model_testbed.run(self.scenario_of(spec), spec.duration, spec.seed)
        return sampled(simulate(self.system, self.scenario_of(spec), spec.duration, spec.seed))

    def batch(self, specs: list[RunSpec]) -> list[dict]:
        """Records of runs of one attack_kind (on their own calendars, with runs without an
        attack beside a bias: batches' `joins`), simulated in lockstep (sim/batch.py) where the
        platform allows and one by one where not: the same records either way. How each run
        went is counted in self.how (SIMULATED_IN_LOCKSTEP, or "one by one: <why>")."""
        scenarios = [self.scenario_of(s) for s in specs]
        if self.model_testbed is not None:
            self.how[MODEL_TESTBED] += len(specs)
            return self.records(specs, self.model_testbed.run_batch(scenarios, specs[0].duration, [s.seed for s in specs]))
        why = supports(self.system, scenarios[0]) or (
            f"fewer than {MIN_BATCH} runs per scenario" if len(specs) < MIN_BATCH else None)
        if why is None:
            try:
                logs = simulate_batch(self.system, scenarios, specs[0].duration, [s.seed for s in specs])
            except Unsupported as exc:
                why = str(exc)
        self.how[SIMULATED_IN_LOCKSTEP if why is None else f"one by one: {why}"] += len(specs)
        if why is not None:  # simulated one by one, judged together
            logs = [self.simulated(s) for s in specs]
        return self.records(specs, logs)

    def records(self, specs: list[RunSpec], logs: list[SampledLog]) -> list[dict]:
        """What the IDS observes in each log, the detectors run over all logs at once."""
        contexts, alarms = ids_alarms(self.system, self.detectors, self.model_data, logs)
        latency = decision_latency(self.detectors)
        plant = self.baseline.name  # the baseline reads the plant loop's signals
        out = []
        for i, (spec, log) in enumerate(zip(specs, logs)):
            n, c, run_flags = len(log.samples), contexts[i], alarms[i]
            flags_base = self.baseline.alarms(*loop_signals(self.system, self.baseline.model, log), None)
            flags_base[:self.warmup] = False
            attacked = log.values("true_attack") == 1
            record = {"spec": asdict(spec), **truth(self.system, spec.scenario), "samples": n,
                      "plant_loop": plant}
            truth_column = f"true_{self.system.roles.plant_outputs[0]}"
            if attacked.any() and truth_column in log.samples:
                record["excursion"] = float(np.max(np.abs(log.values(truth_column)[attacked])))
            record.update(_observe(run_flags, c, attacked, n, latency, 0, self.warmup))
            record["baseline"] = _observe({plant: flags_base}, c, attacked, n, 0, self.warmup, self.warmup)
            out.append(record)
        return out


def _observe(flags: dict[str, np.ndarray], c: np.ndarray | None, attacked: np.ndarray, n: int,
             latency: int, muted: int, warmup: int) -> dict:
    """First alarm after the attack starts (within the attack and PATTERN_WINDOW after), the
    pattern over PATTERN_WINDOW samples from it, the context there, and false alarms outside the
    attack and its AFTERMATH (the loop settling back once the bias is gone). `flags` are indexed
    as the IDS's output (calibrate.output_aligned): index k is what it reports at step k +
    latency, so the attack's reports begin at index a0 - latency, and the delay counts from the
    attack's first sample to the step of the first report. `muted`: the first samples, where the
    detector raises no alarm (the baseline's warm-up; the IDS judges every sample); `warmup`: the
    start left out of the context's quantile (the context model's own transient)."""
    any_alarm = np.any(list(flags.values()), axis=0)
    outside = np.ones(n, bool)
    outside[:muted] = False
    out = {"first_alarm": None, "delay": None, "pattern": None, "context_in_window": None}
    if attacked.any():
        a0, a1 = int(np.argmax(attacked)), int(n - np.argmax(attacked[::-1]))
        start = max(a0 - latency, 0)  # the first step at or after the attack's first sample
        outside[start:min(a1 + AFTERMATH, n)] = False
        hits = np.flatnonzero(any_alarm[start:min(a1 + PATTERN_WINDOW, n)])
        if hits.size:
            k = start + int(hits[0])
            window = slice(k, min(k + PATTERN_WINDOW, n))
            out.update(first_alarm=k, delay=k + latency - a0,
                       pattern={name: bool(f[window].any()) for name, f in flags.items()},
                       context_in_window=None if c is None else float(np.median(c[window])))
    fa = any_alarm & outside
    out["false_alarm_samples"] = int(fa.sum())
    out["false_alarm_events"] = int(np.count_nonzero(fa[1:] & ~fa[:-1]) + int(fa[0]))
    out["monitored_samples"] = int(outside.sum())
    if c is not None:
        clean = c[warmup:]
        out["context_q999"] = float(np.quantile(clean, 0.999))
    return out


@dataclass(frozen=True)
class LocalizeOptions:
    """What localize is asked for beyond the system and its artifacts: keyword-built, as
    `idtool localize`'s options are."""

    runs: int  # per scenario (at least 2: one builds the table, one is held out)
    seed: int = 0
    jobs: int = 1  # worker processes
    scenarios: tuple[str, ...] = SCENARIOS
    duration: float | None = None  # s per run; None: RUN_DURATION
    # KEY=VALUE changes of the platform semantics (system.with_platform); the calibration stays the
    # one given (it describes the physics, not how frames are consumed)
    platform: tuple[str, ...] = ()
    clocks: str | None = None  # a clock profile of the system's testbed; None: its ideal clocks
    # "physics" (the system's simulator) or "model" (sim.model_testbed, for any system); None: the
    # physics testbed where the system has one
    testbed: str | None = None
    # the runs per magnitude of the search for each attack's smallest detected magnitude
    # (localize.sensitivity); None: `runs`; 0: not measured
    sensitivity_runs: int | None = None


@dataclass(frozen=True)
class Campaign:
    """Where a campaign's runs are simulated and judged: the system as the worker processes load
    it again (a built-in name or a path), the IDS's artifacts, and the testbed's platform changes
    (KEY=VALUE, system.with_platform), clock profile (None: the description's own) and kind."""

    system_path: str
    calibration: str
    model: str
    platform: tuple[str, ...] = ()
    clocks: str | None = None
    testbed: str = "physics"

    def evaluator(self) -> "Evaluator":
        """An Evaluator of these runs in this process."""
        return Evaluator(self.system_path, self.calibration, self.model, self.platform, self.clocks, self.testbed)


def run_all(specs: list[RunSpec], campaign: Campaign, jobs: int = 1, progress=None,
            how: Counter | None = None) -> list[dict]:
    """Records in the order of specs (so the result does not depend on --jobs), each run on
    `campaign`'s testbed through its IDS. With
    jobs > 1 the workers are spawned, so a script calling this must guard its top level with
    `if __name__ == "__main__":` (the idtool command and pytest do). `progress(done, total)` is
    called as runs finish; `how`, if given, counts how the runs were simulated (Evaluator.batch)."""
    tick = progress or (lambda done, total: None)
    how = Counter() if how is None else how
    system_path, platform, clocks, testbed = campaign.system_path, campaign.platform, campaign.clocks, campaign.testbed
    system = with_platform(load_system(system_path), list(platform))
    system = with_clocks(system, clocks) if clocks is not None else system
    own_calendars = testbed == "physics" and not ideal_clocks(system)
    scenario_of = functools.cache(lambda name, duration: scenario(name, duration, system=system))
    chunks = batches(specs, jobs, CALENDAR_BATCH_RUNS if own_calendars else BATCH_RUNS,
                     lambda spec: attack_kind(scenario_of(spec.scenario, spec.duration)),
                     takes_unattacked if own_calendars else None)
    if jobs <= 1:
        ev = campaign.evaluator()
        out = []
        for chunk in chunks:
            out.extend(ev.batch(chunk))
            tick(len(out), len(specs))
        how.update(ev.how)
        return out
    # one BLAS thread per worker: the runs are the parallelism (two processes each running a
    # two-thread BLAS on two cores ran no faster than one process); the variables only take
    # effect in a freshly started interpreter, hence spawn
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARIABLES}
    os.environ.update({k: "1" for k in BLAS_THREAD_VARIABLES})
    pool = None
    try:
        order = sorted(range(len(chunks)), key=lambda i: -_bus_frames(system, scenario_of, chunks[i]))
        with _workers_ignore_sigint():  # submitting spawns them: they inherit the ignored SIGINT
            pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_init,
                                       initargs=(campaign,))
            results = pool.map(_run_batch, [chunks[i] for i in order])
        done: dict[int, list[dict]] = {}
        finished = 0
        for i, (records, chunk_how) in zip(order, results):
            done[i] = records
            how.update(chunk_how)
            finished += len(records)
            tick(finished, len(specs))
        pool.shutdown()
        return [record for i in range(len(chunks)) for record in done[i]]
    except BrokenProcessPool as exc:  # a worker killed (out of memory, a signal): its error never came back
        _end_workers(pool)
        raise InputError(None, f"a localize worker process stopped abruptly ({exc}); with --jobs 1 the runs go in "
                               "one process, where the cause shows") from None
    except BaseException:  # Ctrl-C (or SIGTERM, which idtool takes as one), or a failure: no worker outlives it
        if pool is not None:
            _end_workers(pool)
        raise
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def _workers_ignore_sigint():
    """SIGINT ignored while the workers are spawned: an ignored signal stays ignored across exec,
    and Python then installs no KeyboardInterrupt handler, so a Ctrl-C (which the terminal sends to
    the whole process group) reaches the parent alone, which ends the workers (_end_workers)
    instead of each printing a traceback. Elsewhere than the main thread, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """The campaign's workers ended now, their queued runs cancelled (shutdown alone would wait
    for the runs under way; the executor has no public call that ends a running worker)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in workers:
        worker.terminate()
    for worker in workers:
        worker.join(5)


def _bus_frames(system: SystemDescription, scenario_of, chunk: list[RunSpec]) -> float:
    """The frames a batch's runs put on the bus (scenario_of(name, duration): a scenario with its
    defaults): each signal's once a period, and a masquerade's forged ones through its window. A
    testbed batch's cost grows with them, so the workers take the batches in this order, largest
    first (the campaign ends when the last batch does)."""
    total = 0.0
    for spec in chunk:
        frames = float(len(system.signals))
        for a in scenario_of(spec.scenario, spec.duration).attacks:
            if a.point == "masquerade":
                start, stop = spec.attack_window
                frames += (a.rate or system.platform.injection_rate) * (stop - start) / spec.duration
        total += frames * spec.duration / system.sample_time
    return total


def batches(specs: list[RunSpec], jobs: int = 1, size: int = BATCH_RUNS, kind=None, joins=None
            ) -> list[list[RunSpec]]:
    """Consecutive runs of one kind and duration in near-equal batches of at most `size`
    (numpy's per-call cost is shared by the runs of a batch); the largest split further while
    there are fewer batches than jobs. `kind(spec)`: what the runs of a batch share (default:
    the scenario; the testbeds batch runs of one attack_kind, with or without load); `joins(k)`:
    whether runs without an attack (kind ()) after those of kind k go in their batches."""
    kind = kind or (lambda spec: spec.scenario)
    groups: list[list[RunSpec]] = []
    group_kind = None
    for spec in specs:
        k = kind(spec)
        joining = joins is not None and k == () and joins(group_kind)
        if groups and groups[-1][0].duration == spec.duration and (k == group_kind or joining):
            groups[-1].append(spec)
        else:
            groups.append([spec])
            group_kind = k
    out = [part for group in groups for part in _split(group, -(-len(group) // size))]
    while len(out) < jobs and len(max(out, key=len)) >= 2 * MIN_BATCH:
        largest = max(range(len(out)), key=lambda i: len(out[i]))
        out[largest:largest + 1] = _split(out[largest], 2)
    return out


def _split(runs: list[RunSpec], parts: int) -> list[list[RunSpec]]:
    size, extra = divmod(len(runs), parts)
    bounds = np.cumsum([0] + [size + (i < extra) for i in range(parts)])
    return [runs[a:b] for a, b in zip(bounds[:-1], bounds[1:])]


_EVALUATOR: Evaluator | None = None


def _init(campaign: Campaign) -> None:
    global _EVALUATOR
    _EVALUATOR = campaign.evaluator()


def _run_batch(specs: list[RunSpec]) -> tuple[list[dict], Counter]:
    _EVALUATOR.how.clear()
    return _EVALUATOR.batch(specs), Counter(_EVALUATOR.how)

