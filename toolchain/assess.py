"""How far a stealthy attacker can push the plant without an alarm (`idtool assess`).

The attacker knows the models, the filters' gains and the thresholds, and chooses the whole
attack sequence a_0 .. a_{N-1} at one attack point. The closed loop (the plant as its generating
loops' models, the controller's model, every detector's filter) answers linearly, so the
deviation it causes, noise-free, is that of one LTI system from a to (every residual, the true
plant outputs): `deviation_model`, assembled with python-control's interconnect. The largest
deviation of a plant output at sample N subject to every statistic the IDS computes staying
below its threshold at every sample is then a second-order cone program (cvxpy): linear
dynamics, one cone per sample and residual (Urbina et al., CCS 2016; Murguia and Ruths, 2017).

A noise margin m leaves the share m of each threshold's sqrt to the noise: the attacker keeps
|W r| <= (1 - m) sqrt(g), so that with noise the statistic still stays below g in most runs.

Approximations, each erring the way it says:
- a scheduled filter runs its nominal gain (its context never says load): an attacker who also
  fakes a load faces the load gain, which tolerates more (the bound errs low for him);
- adaptive estimation's B(c) is taken at c = 0, and an additive context input at no deviation
  (the attack's effect on the context indicator is left out);
- an adaptive threshold at the largest context its calibration logs show (the attacker's best
  case among the contexts seen: the bound errs high where the context is lower);
- the controller replica's saturation is not modelled (the attack keeps the command inside its
  limits); its rounding deadband is granted to the attacker on top of the threshold;
- quantization and saturation of the real loop are left out (linear, noise-free): where the
  command saturates during the attack, the controller cannot counter it and the deviation
  exceeds the bound (the bound errs low).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg

from . import __version__
from .calibrate import cusum
from .calibrate.cusum import CUSUM_SHIFT
from .detectors.artifact import calibration_logs, largest_context, load_detectors, load_model, loop_data_of, read_artifact
from .detectors.detector import Detector, generating_loops, longest_warmup
from .errors import InputError, NumericalError
from .logs import read_log
from .schema import sha256_of
from .sim.scenarios import attack_file_text, attack_points
from .system import SystemDescription, measured_signals

if TYPE_CHECKING:
    import control
    import cvxpy as cp

__all__ = ["APPROXIMATIONS", "ATTACKS_FOLDER", "ATTACK_TARGET_POINTS", "AUTO_MARGIN_STEP",
           "AUTO_SILENT", "CONTEXTS", "DEFAULT_BOX", "NOISE_WINDOWS", "NO_EFFECT", "SOLVERS", "Bound", "DeviationModel",
           "NoiseWindows", "assess", "attack_box", "attack_files", "attack_residuals", "attack_targets",
           "auto_margin", "bound_lines", "controller_of", "cusum_constraints", "cusum_threshold", "dense_bound",
           "deviation_model", "deviation_text", "has_cusum", "horizon_grid", "margin_text",
           "read_calibration_logs", "statistic_limits", "stealth_constraints",
           "stealthy_bound", "worst_bound"]

# where beside assessment.json the worst attacks go, one CSV each (what simulate --attack-file reads)
ATTACKS_FOLDER = "attacks"
# every point an attacker may hold, where it enters the deviation model (toolchain.sim.scenarios'
# ATTACK_POINTS): a sensor's output (the value every receiver reads), the actuator's input (what
# the plant alone receives), the controller's input (what it alone reads), its output (the command
# on the bus). A masquerade's forged frames replace the value for every receiver: a sensor's
# output or a controller's output
ATTACK_TARGET_POINTS = ("sensor_output", "actuator_input", "controller_input", "controller_output")
# --margin auto: the worst attack on the measured nominal noise is silent in this share of its
# windows (the verification's target); the margin found to this step, over this many windows
AUTO_SILENT = 0.95
CONTEXTS = ("worst", "nominal")  # where assess takes the adaptive thresholds: see assess()
AUTO_MARGIN_STEP = 0.01
NOISE_WINDOWS = 200
DEFAULT_BOX = 1e4  # |attack| at most, for a signal without a valid range
NO_EFFECT = 1e-12  # a bound below this share of the attack's box is the solver's rounding: 0
APPROXIMATIONS = [
    "noise-free and linear: quantization and saturation are left out; where the command saturates during the "
    "attack the controller cannot counter it and the deviation exceeds the bound (the bound errs low)",
    "a scheduled filter runs its nominal gain (an attacker who also fakes a load faces the load gain: the bound errs "
    "low for him)",
    "adaptive estimation's B(c) at c = 0; an additive context input without deviation",
    "an adaptive threshold at the largest context of the calibration logs (the bound errs high where it is lower)",
    "the controller replica without its saturation; its rounding deadband granted to the attacker",
    "a masquerade as the sensor's or the controller's output it forges for every receiver",
]


@dataclass
class DeviationModel:
    """The closed loop's noise-free response to one attack input: x+ = A x + B a,
    [residuals; true outputs] = C x + D a. `residuals[loop]` are its rows of the output."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    residuals: dict[str, list[int]]
    true_outputs: dict[str, int]
    point: str
    signal: str
    bus: dict[str, int]  # rows of the values on the bus (what the detectors read), for checking


@dataclass
class Bound:
    """The largest deviation of `output` a stealthy attacker reaches at each horizon, and the
    attack sequence that reaches it at the longest."""

    point: str
    signal: str
    output: str
    horizons: list[int]  # samples
    deviation: list[float]  # the bound at each horizon (inf: no bound, the residuals miss it)
    attack: np.ndarray  # the worst attack over the longest horizon, one value per sample
    trajectory: np.ndarray  # the true output's deviation under it, samples 0 .. N
    margin: float
    inaccurate: bool = False  # the solver reached its tolerance only approximately at some horizon


def _detector_block(det: Detector, bus: dict[str, str], Ts: float) -> control.StateSpace:
    """A detector's filter as an LTI system from the bus values it reads to its residual:
    x+ = (A - L C) x + (B - L D) u + L y, r = y - C x - D u (kalman.SteadyStateFilter's form)."""
    import control  # on use: python-control loads matplotlib.pyplot, 4 s with scipy.signal

    f = det.filt
    A, B, C, D = f.A, f.B, f.C, f.D
    if det.signal_model == "adaptive":  # B(c) = B0 (slope c + intercept), at c = 0
        B, D = B * det.adaptive_map["intercept"], D * det.adaptive_map["intercept"]
    m = len(det.model.inputs) if det.model.input_transform != "error" else 1
    B, D = B[:, :m], D[:, :m]  # an additive context input: no deviation (module docstring)
    L = f.L
    p = C.shape[0]
    inputs = [f"det_{det.name}__u{j}" for j in range(m)] + [bus[o] for o in det.model.outputs]
    return control.ss(A - L @ C, np.hstack([B - L @ D, L]), -C, np.hstack([-D, np.eye(p)]), Ts,
                      inputs=inputs, outputs=[f"r__{det.name}__{i}" for i in range(p)], name=f"filter_{det.name}")


def _input_block(name: str, model, sources: list[str], made: set[str], Ts: float) -> control.StateSpace:
    """A model's input u from the signals it reads: as they are, or a tracking error (setpoint
    - output: the setpoint does not move, so -output). A source no block makes (a setpoint, a
    command without a controller) does not deviate: its column is left out. The attack input
    with gain 0 keeps a block with no source well formed."""
    import control  # on use: python-control loads matplotlib.pyplot, 4 s with scipy.signal

    if model.input_transform == "error":
        gains = {sources[1]: -1.0}
        outputs = [f"{name}__u0"]
    else:
        gains = {}
        outputs = [f"{name}__u{j}" for j in range(len(sources))]
    columns = [(s, j) for j, s in enumerate(sources[1:2] if model.input_transform == "error" else sources) if s in made]
    D = np.zeros((len(outputs), len(columns) + 1))
    for col, (s, j) in enumerate(columns):
        D[j, col] = gains.get(s, 1.0)
    return control.ss([], [], [], D, Ts, inputs=[s for s, _ in columns] + ["attack"], outputs=outputs, name=f"in_{name}")


def deviation_model(system: SystemDescription, detectors: dict[str, Detector], point: str, signal: str,
                    generators: dict[str, Detector], law: Detector | None = None) -> DeviationModel:
    """The closed loop's LTI response to an attack on `signal` at `point` (ATTACK_TARGET_POINTS).

    `generators` maps each measured signal to the loop whose model makes it (the model-based
    testbed's choice, detectors.detector.generating_loops). The plant's truth is those models on
    the applied commands; the bus carries the measured values and the commands; the controller
    and every detector read the bus (the controller its own input, under a controller-input
    attack). `law` is the controller loop's detector whose model is the control law, where
    `detectors` (the ones monitoring) leave the controller unmonitored."""
    import control  # on use: python-control loads matplotlib.pyplot, 4 s with scipy.signal

    if point not in ATTACK_TARGET_POINTS:
        raise ValueError(f"unknown attack point {point!r}")
    Ts = system.sample_time
    controller = law or controller_of(system, detectors)
    commands = list(controller.model.outputs) if controller is not None else list(system.roles.plant_inputs)
    measured = list(generators)
    made = {"attack"}  # the signals some block makes; any other does not deviate (a setpoint, a replayed input)
    systems, inputs = [], []  # inputs: (block name, model, sources), made once every signal is known

    def add(sys_: control.StateSpace) -> None:
        systems.append(sys_)
        made.update(sys_.output_labels)

    def junction(out: str, base: str, attacked: bool) -> None:
        """out = base (+ the attack where attacked); nothing where neither deviates."""
        ins = [x for x in (base, "attack" if attacked else None) if x is not None and (x == "attack" or x in made)]
        if ins:
            add(control.summing_junction(inputs=ins, output=out, name=f"sum_{out}", dt=Ts))

    def model_block(name: str, m, sources: list[str], outputs: list[str]) -> None:
        inputs.append((name, m, sources))
        add(control.ss(m.A, m.B, m.C, m.D, Ts, inputs=[f"{name}__u{j}" for j in range(m.B.shape[1])], outputs=outputs,
                       name=f"model_{name}"))

    # the plant's truth: each generating loop's model on what the plant receives
    for det in {d.name: d for d in generators.values()}.values():
        m = det.model
        model_block(f"gen_{det.name}", m, [f"applied__{s}" if s in commands else f"true__{s}" for s in m.inputs],
                    [f"gen__{det.name}__{o}" for o in m.outputs])
    for s in measured:
        junction(f"true__{s}", f"gen__{generators[s].name}__{s}", False)
        junction(f"bus__{s}", f"true__{s}", point == "sensor_output" and signal == s)
    if controller is not None:
        m = controller.model
        for s in m.inputs:
            junction(f"ctrl__{s}", f"bus__{s}", point == "controller_input" and signal == s)
        model_block("law", m, [f"ctrl__{s}" for s in m.inputs], [f"law__{o}" for o in m.outputs])
    for c in commands:  # without a controller the command replays its log: only an attack moves it
        junction(f"bus__{c}", f"law__{c}" if controller is not None else None, point == "controller_output" and signal == c)
        junction(f"applied__{c}", f"bus__{c}", point == "actuator_input" and signal == c)
    bus = {s: f"bus__{s}" for s in measured + commands}
    residuals, outlist = {}, []
    for det in detectors.values():
        inputs.append((f"det_{det.name}", det.model, [bus.get(s, "") for s in det.model.inputs]))
        add(_detector_block(det, bus, Ts))
        rows = [f"r__{det.name}__{i}" for i in range(det.filt.dof)]
        residuals[det.name] = list(range(len(outlist), len(outlist) + len(rows)))
        outlist += rows
    for name, m, sources in inputs:
        systems.append(_input_block(name, m, sources, made, Ts))
    true_rows, bus_rows = {}, {}
    for s in system.roles.plant_outputs:
        true_rows[s] = len(outlist)
        outlist.append(f"true__{s}")
    for s, label in bus.items():
        if label in made:
            bus_rows[s] = len(outlist)
            outlist.append(label)
    closed = control.interconnect(systems, inplist=["attack"], outlist=outlist, dt=Ts, check_unused=False)
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (closed.A, closed.B, closed.C, closed.D))
    return DeviationModel(A, B, C, D, residuals, true_rows, point, signal, bus_rows)


def statistic_limits(det: Detector, worst_context: float | None, margin: float) -> tuple[np.ndarray, float, float]:
    """(W: the whitening W' W = Sigma^-1, the bound on |W r| the attacker keeps to, the
    deadband granted on top, in the residual's unit)."""
    thr = det.threshold
    if thr.adaptive:  # at the worst context seen, or, without one, at its floor c0 (the bound errs low)
        c = thr.c0 if worst_context is None else max(worst_context, thr.c0)
        g = thr.a * c + thr.g
    else:
        g = thr.g
    W = np.linalg.cholesky(det.filt.Sigma_inv).T
    deadband = det.replica.rounding_deadband if det.replica is not None else 0.0
    return W, (1.0 - margin) * np.sqrt(g), deadband


def controller_of(system: SystemDescription, detectors: dict[str, Detector]) -> Detector | None:
    """The controller loop's detector among `detectors` (None: no controller monitored)."""
    return next((d for d in detectors.values() if system.loops[d.name].kind == "controller"), None)


def cusum_constraints(det: Detector, r, cusum_h: float, margin: float) -> list:
    """The constraints that keep a two-sided CUSUM on a single-output loop's normalized residual
    s = r / sqrt(Sigma) silent (calibrate.cusum: S+ = max(0, S+ + s - kappa) <= h, S- likewise):
    exactly, as linear constraints on upper envelopes of S+ and S- (an envelope that stays below
    h keeps the true statistic below it). The noise margin leaves the share m of kappa and h."""
    import cvxpy as cp  # on use: 0.5 s that the commands without a convex program do not need

    s = r[0] / np.sqrt(det.filt.Sigma[0, 0])
    n = r.shape[1]
    kappa, h = (1.0 - margin) * CUSUM_SHIFT / 2.0, (1.0 - margin) * cusum_h
    up, down = cp.Variable(n), cp.Variable(n)
    return [up >= 0, down >= 0, up <= h, down <= h, up[0] >= s[0] - kappa, down[0] >= -s[0] - kappa,
            up[1:] >= up[:-1] + s[1:] - kappa, down[1:] >= down[:-1] - s[1:] - kappa]


def cusum_threshold(pfa: float) -> float:
    """The CUSUM's h at the calibration's false-alarm probability (calibrate.cusum.tune's)."""
    return cusum.threshold_for_mrl(1.0 / pfa, CUSUM_SHIFT / 2.0)


def has_cusum(det: Detector) -> bool:
    """Whether the optional CUSUM runs on this loop: a single-output plant residual (calibrate
    offers it on single-output loops; a controller replica's residual is judged beyond its
    rounding, not accumulated)."""
    return det.filt.dof == 1 and det.replica is None


def stealth_constraints(det: Detector, r, worst_context: float | None, margin: float,
                        cusum_h: float | None = None) -> list:
    """The constraints that keep a detector silent, r (p x samples, a cvxpy expression) its
    residual deviation: its statistic as the IDS computes it (one power, the sum over `window`,
    or the matched window) below its threshold at every sample; a replica's residual beyond its
    rounding deadband; with `cusum_h`, the optional CUSUM on top (cusum_constraints)."""
    extra = cusum_constraints(det, r, cusum_h, margin) if cusum_h is not None and has_cusum(det) else []
    return extra + _statistic_constraints(det, r, worst_context, margin)


def _statistic_constraints(det: Detector, r, worst_context: float | None, margin: float) -> list:
    import cvxpy as cp  # on use: 0.5 s that the commands without a convex program do not need

    W, level, deadband = statistic_limits(det, worst_context, margin)
    if deadband:  # |r| beyond the rounding: the judged residual is |r| - deadband
        return [cp.abs(r) <= deadband + level / W[0, 0]]
    z = W @ r
    n = r.shape[1]
    if det.window_weights:
        w = np.asarray(det.window_weights)
        k = len(w)
        matched = sum(w[j] * z[0, j:n + 1 - k + j] for j in range(k)) if n >= k else z[0]
        return [cp.abs(matched) <= level, cp.abs(z[0, :k - 1]) <= level]  # the first samples: a shorter sum
    if det.window > 1:
        k = det.window
        return [cp.norm(z[:, max(0, lag - k + 1):lag + 1], "fro") <= level for lag in range(n)]
    return [cp.norm(z, 2, axis=0) <= level]


def _attained(problem: cp.Problem, a: cp.Variable, box: float) -> float:
    """The program's optimum as a bound: inf where the attack reached its box, 0 for the solver's
    noise around no deviation."""
    if np.max(np.abs(a.value)) >= 0.99 * box:
        return float("inf")
    value = float(problem.value)
    return value if abs(value) > NO_EFFECT * box else 0.0


def stealthy_bound(model: DeviationModel, detectors: dict[str, Detector], output: str, horizons: list[int],
                   margin: float = 0.0, worst_context: float | None = None, box: float = 1e6,
                   cusum_h: float | None = None) -> Bound:
    """The largest deviation of true `output` at each horizon (samples) with every statistic
    below its threshold at every sample (stealth_constraints), and the attack that reaches it at
    the longest horizon. The states are variables and each sample's dynamics one equality, so
    the program stays sparse. `box` bounds |a| (far beyond any signal's range): a bound whose
    attack reaches it is reported as inf.

    Returns
    -------
    Bound

    Raises
    ------
    NumericalError
        When the solver fails (not when the bound is infinite: that is reported as inf)."""
    import cvxpy as cp  # on use: 0.5 s that the commands without a convex program do not need

    n, y_row = model.A.shape[0], model.true_outputs[output]
    out_deviation, attack, trajectory, inaccurate = [], np.zeros(0), np.zeros(0), False
    for N in sorted(horizons):
        a = cp.Variable(N)
        x = cp.Variable((N + 1, n))
        cons = [x[0] == 0, x[1:].T == model.A @ x[:-1].T + model.B @ cp.reshape(a, (1, N), order="C")]
        a_all = cp.reshape(cp.hstack([a, np.zeros(1)]), (1, N + 1), order="C")  # judged up to N, the attack over
        for name, rows in model.residuals.items():
            cons += stealth_constraints(detectors[name], model.C[rows] @ x.T + model.D[rows] @ a_all, worst_context,
                                        margin, cusum_h)
        # the attack within a box far beyond any signal's range: the program stays bounded and well
        # posed where a direction no residual sees would let it grow; an attack at the box is unbounded
        cons.append(cp.abs(a) <= box)
        problem = cp.Problem(cp.Maximize(model.C[y_row] @ x[N]), cons)  # y_N: the attack has ended
        inaccurate |= _solve(problem, f"{model.point} attack on {model.signal}, horizon {N}")
        out_deviation.append(_attained(problem, a, box))
        if np.isfinite(out_deviation[-1]):
            attack = np.asarray(a.value, float)
            trajectory = np.asarray(x.value, float) @ model.C[y_row]
    return Bound(model.point, model.signal, output, sorted(horizons), out_deviation, attack, trajectory, margin,
                 inaccurate)


def dense_bound(model: DeviationModel, detectors: dict[str, Detector], output: str, N: int, margin: float = 0.0,
                worst_context: float | None = None, box: float = 1e6) -> float:
    """stealthy_bound at one horizon the naive way: the attack alone as the variable, every
    residual a dense lower-triangular Toeplitz matrix of the closed loop's impulse response (no
    structure exploited). What the structured program is checked and benched against."""
    import cvxpy as cp  # on use: 0.5 s that the commands without a convex program do not need

    impulse = np.zeros((N + 1, model.C.shape[0]))
    impulse[0] = model.D[:, 0]
    x = model.B[:, 0].copy()
    for k in range(1, N + 1):
        impulse[k] = model.C @ x
        x = model.A @ x
    T = [np.tril(scipy.linalg.toeplitz(impulse[:, row])) for row in range(impulse.shape[1])]
    a = cp.Variable(N + 1)
    cons = [a[N] == 0, cp.abs(a) <= box]
    for name, rows in model.residuals.items():
        cons += stealth_constraints(detectors[name], cp.vstack([T[i] @ a for i in rows]), worst_context, margin)
    problem = cp.Problem(cp.Maximize(T[model.true_outputs[output]][N] @ a), cons)
    _solve(problem, f"{model.point} attack on {model.signal}, horizon {N} (dense)")
    return _attained(problem, a, box)


# the solvers tried in turn: Clarabel, Clarabel with more iterations and a little regularization
# (a long horizon's program is ill-conditioned where the bound has long levelled off), SCS
SOLVERS = (("CLARABEL", {}),  # cvxpy's solver names
           ("CLARABEL", {"max_iter": 1000, "static_regularization_constant": 1e-7, "tol_gap_rel": 1e-7}),
           ("SCS", {"eps": 1e-9, "max_iters": 200_000}))


def _solve(problem: cp.Problem, what: str) -> bool:
    """Solves `problem` with the first of SOLVERS that succeeds; True when only approximately
    (an inaccurate optimum, or a fallback solver).

    Raises
    ------
    NumericalError
        When no solver reaches an optimum."""
    import cvxpy as cp  # on use: 0.5 s that the commands without a convex program do not need

    failures = []
    for i, (solver, options) in enumerate(SOLVERS):
        try:
            with warnings.catch_warnings():  # an inaccurate solution is reported in the Bound, not printed
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=solver, **options)
        except cp.SolverError as exc:
            failures.append(f"{solver}: {str(exc).split('.')[0]}")
            continue
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return problem.status == cp.OPTIMAL_INACCURATE or i > 0
        failures.append(f"{solver}: {problem.status}")
    raise NumericalError(None, f"{what}: no solver reached an optimum ({'; '.join(failures)})")


def worst_bound(system: SystemDescription, monitoring: dict[str, Detector], calibrated: dict[str, Detector],
                samples: int, margin: float = 0.0, worst_context: float | None = None,
                cusum_h: float | None = None) -> dict:
    """The largest deviation of the first plant output a stealthy attacker reaches in `samples`
    at any attack point the topology has, against the detectors `monitoring` (a comparison's
    set: the paper's baseline, an option of calibrate's), the closed loop made of `calibrated`
    (its plant models and control law). What calibrate prints per option and `--choose-by
    impact` chooses by.

    Returns
    -------
    dict
        bound (None: unbounded), point and signal of the worst attack, inaccurate."""
    generators = generating_loops(system, calibrated)
    output = system.roles.plant_outputs[0]
    worst = {"bound": 0.0, "point": None, "signal": None, "inaccurate": False}
    for point, signal in attack_targets(system, calibrated, ATTACK_TARGET_POINTS):
        dev = deviation_model(system, monitoring, point, signal, generators, controller_of(system, calibrated))
        b = stealthy_bound(dev, monitoring, output, [samples], margin, worst_context, attack_box(system, signal),
                           cusum_h)
        worst["inaccurate"] |= b.inaccurate
        if worst["bound"] is not None and (not np.isfinite(b.deviation[-1]) or b.deviation[-1] > worst["bound"]):
            worst.update(bound=float(b.deviation[-1]) if np.isfinite(b.deviation[-1]) else None, point=point,
                         signal=signal)
    return worst


def attack_targets(system: SystemDescription, detectors: dict[str, Detector], points: tuple[str, ...]
                   ) -> list[tuple[str, str]]:
    """(point, signal) pairs to assess: each point of `points` the topology has (a masquerade,
    where the system has CAN, as a sensor's or a controller's output), on each signal it reaches."""
    allowed = attack_points(system)
    measured = measured_signals(system)
    controller = controller_of(system, detectors)
    commands = list(controller.model.outputs) if controller is not None else list(system.roles.plant_inputs)
    out = []
    for point in points:
        if point not in allowed:
            raise InputError("--points", f"unknown attack point {point!r} (one of {', '.join(allowed)})")
        if allowed[point] is not None:
            continue
        if point in ("sensor_output", "masquerade"):
            out += [("sensor_output", s) for s in measured]
        if point == "controller_input" and controller is not None:
            out += [(point, s) for s in controller.model.inputs if s in measured]
        if point in ("controller_output", "masquerade") and controller is not None:
            out += [("controller_output", c) for c in commands]
        if point == "actuator_input":
            out += [(point, c) for c in commands]
    return list(dict.fromkeys(out))


def margin_text(margin: float | str) -> str:
    """A noise margin as idtool says it: the number, or auto (each bound's own)."""
    return margin if isinstance(margin, str) else f"{margin:g}"


def bound_lines(system: SystemDescription, assessment: dict) -> list[str]:
    """assessment.json's bounds as idtool prints them, one line per point, signal and output
    (with its margin where each has its own)."""
    lines = []
    for e in assessment["entries"]:
        bound = deviation_text(e["bound"], system.signals[e["output"]].unit)
        own = f" (margin {e['margin']:g})" if assessment["margin"] == "auto" else ""
        lines.append(f"  {e['point']:17s} {e['signal']:14s} -> {e['output']}: {bound}{own}")
    return lines


def attack_files(assessment: dict, folder: str | Path) -> dict[Path, str]:
    """Each entry's worst attack as the CSV `idtool simulate --attack-file` reads, by its path
    under `folder` (assessment.json's): a bound with no attack (unbounded, or none at all) has
    an empty sequence and no file."""
    step = assessment["sample_time"]
    return {Path(folder) / e["attack_file"]: attack_file_text(e["point"], e["signal"], e["attack"], step)
            for e in assessment["entries"] if e["attack"]}


def attack_box(system: SystemDescription, signal: str) -> float:
    """The largest attack on `signal` worth considering: its valid range's span (the IDS flags a
    value outside the range as invalid), or DEFAULT_BOX without one."""
    rng = system.signals[signal].valid_range
    return float(rng[1] - rng[0]) if rng and np.isfinite(rng[1] - rng[0]) else DEFAULT_BOX


def horizon_grid(samples: int) -> list[int]:
    """The horizons the bound is computed at: a dozen, log-spaced from one sample to `samples`."""
    return sorted({int(round(x)) for x in np.geomspace(1, samples, 12)})


def read_calibration_logs(system: SystemDescription, calibration: str | Path, cal: dict) -> dict[str, list]:
    """The logs calibrate read, by role ("nominal", "load"), read once for assess: the worst
    context comes from them all, --margin auto's noise from the nominal ones."""
    return {role: [read_log(path, system, channel=channel, require=[]) for path, channel in logs]
            for role, logs in calibration_logs(calibration, cal, "assess reads the context and the noise in them").items()}


def deviation_text(value: float | None, unit: str) -> str:
    """A bound as idtool prints it: the value in the output's unit, or unbounded (None)."""
    return "unbounded" if value is None else f"{value:.4g} {unit}".rstrip()


def attack_residuals(model: DeviationModel, attack: np.ndarray) -> dict[str, np.ndarray]:
    """Each detector's residual deviation under `attack` (then one sample more, as the program
    judges), samples x outputs: python-control's simulation of the deviation model."""
    import control  # on use: python-control loads matplotlib.pyplot, 4 s with scipy.signal

    u = np.append(attack, 0.0)
    out = np.atleast_2d(control.forced_response(control.ss(model.A, model.B, model.C, model.D, True),
                                                T=np.arange(len(u)), U=u).outputs).T
    return {name: out[:, rows] for name, rows in model.residuals.items()}


@dataclass(frozen=True)
class NoiseWindows:
    """The calibration's nominal residuals, as windows of one length: what the IDS's statistics
    see without an attack, measured (its tails and correlations as they are)."""

    residuals: dict[str, np.ndarray]  # per detector: windows x samples x outputs, one set of windows for all

    @classmethod
    def of(cls, system: SystemDescription, calibration: str | Path, logs: list, model_data: dict,
           detectors: dict[str, Detector], length: int, count: int = NOISE_WINDOWS) -> "NoiseWindows":
        """`count` windows of `length` samples spread over the calibration's nominal `logs`
        after their warm-up, wrapping around a log shorter than the window (the noise is taken as
        stationary).

        Raises
        ------
        InputError
            Without nominal logs long enough for a window's start."""
        warmup = longest_warmup(detectors)  # past every filter's initial error
        per_log = {name: [r[warmup:] for r in det.judged_residuals_batch(*_loop_columns(system, det, logs, model_data))]
                   for name, det in detectors.items()}
        usable = [i for i, log in enumerate(logs) if len(log.samples) > warmup + 1]
        if not usable:
            raise InputError(calibration, "--margin auto: no nominal log is longer than the warm-up "
                                          f"({warmup} samples): give the margin")
        out = {name: [] for name in detectors}
        each = -(-count // len(usable))
        for i in usable:
            n = len(logs[i].samples) - warmup
            for start in (np.arange(each) * n) // each:
                idx = (start + np.arange(length)) % n
                for name in detectors:
                    out[name].append(np.asarray(per_log[name][i]).reshape(n, -1)[idx])
        return cls({name: np.stack(w[:count]) for name, w in out.items()})

    def silent_share(self, detectors: dict[str, Detector], attacked: dict[str, np.ndarray], worst_context: float | None
                     ) -> float:
        """The share of windows in which every detector's statistic of noise plus the attack's
        residual stays below the threshold the program kept to (margin 0)."""
        silent = None
        for name, r_attack in attacked.items():
            det = detectors[name]
            _, level, deadband = statistic_limits(det, worst_context, 0.0)
            r = self.residuals[name][:, :len(r_attack)] + r_attack[None]
            if deadband:
                r = np.sign(r) * np.maximum(np.abs(r) - deadband, 0.0)
            ok = np.array([np.max(det.statistic(w)) <= level ** 2 for w in r])
            silent = ok if silent is None else silent & ok
        return float(np.mean(silent)) if silent is not None else 1.0


def _loop_columns(system, det: Detector, logs, model_data) -> tuple[list, list, list, list]:
    data = loop_data_of(system, det.model, logs, model_data)
    return data.u, data.y, data.c, data.lost


def auto_margin(model: DeviationModel, detectors: dict[str, Detector], output: str, samples: int,
                noise: NoiseWindows, worst_context: float | None, box: float) -> float:
    """The smallest noise margin (to AUTO_MARGIN_STEP) at which the worst attack over `samples`,
    added to the measured nominal residuals, keeps every detector silent in AUTO_SILENT of the
    windows: the margin this system's own noise asks for. Bisection (silence grows with the
    margin)."""
    def silent(m: float) -> bool:
        b = stealthy_bound(model, detectors, output, [samples], m, worst_context, box)
        if not np.isfinite(b.deviation[-1]) or not b.attack.size:
            return True  # unbounded, or no attack moves the output: no margin to find
        return noise.silent_share(detectors, attack_residuals(model, b.attack), worst_context) >= AUTO_SILENT

    steps = int(round(1.0 / AUTO_MARGIN_STEP))  # the margins k / steps, k = 0 .. steps - 1
    if silent(0.0):
        return 0.0
    lo, hi = 0, steps - 1  # silent(lo / steps) fails; hi: the largest margin, taken when none is enough
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if silent(mid / steps) else (mid, hi)
    return hi / steps


def assess(system: SystemDescription, calibration: str | Path, model: str | Path, horizon_s: float = 60.0,
           points: tuple[str, ...] = ("sensor_output", "actuator_input", "controller_input", "controller_output",
                                      "masquerade"), margin: float | str = 0.0, context: str = "worst") -> dict:
    """assessment.json: for every attack point the topology has and every plant output, the
    largest deviation a stealthy attacker reaches over `horizon_s` (the curve over time), and the
    worst attack sequence. `margin` "auto": each entry's from the calibration's measured noise
    (auto_margin). `context` "worst": the adaptive thresholds at the largest context of the
    calibration logs (the attacker's best case among those seen); "nominal": at their floor,
    as they stand without a load.

    Returns
    -------
    dict
        The artifact, ready for json_ready."""
    if margin != "auto" and not (isinstance(margin, (int, float)) and 0.0 <= margin < 1.0):
        raise InputError("--margin", f"must be in [0, 1) or auto, got {margin}")
    samples = int(round(horizon_s / system.sample_time))
    if samples < 1:
        raise InputError("--horizon", f"must be at least one sample ({system.sample_time:g} s), got {horizon_s:g} s")
    model_data = load_model(model, system)
    detectors = load_detectors(calibration, system, model_data)
    cal = read_artifact(calibration, system, "calibration", "run `idtool calibrate` first")
    if context not in CONTEXTS:
        raise InputError("--context", f"must be one of {', '.join(CONTEXTS)}, got {context!r}")
    # the calibration's logs, read only where the worst context or the noise is wanted of them
    logs = read_calibration_logs(system, calibration, cal) if context == "worst" or margin == "auto" else {}
    seen = largest_context(system, model_data, [log for role in logs.values() for log in role]) \
        if context == "worst" else None
    generators = generating_loops(system, detectors)
    horizons = horizon_grid(samples)
    noise = NoiseWindows.of(system, calibration, logs["nominal"], model_data, detectors, samples + 1) \
        if margin == "auto" else None
    entries = []
    for point, signal in attack_targets(system, detectors, points):
        dev = deviation_model(system, detectors, point, signal, generators)
        for output in system.roles.plant_outputs:
            box = attack_box(system, signal)
            m = auto_margin(dev, detectors, output, samples, noise, seen, box) if noise is not None else margin
            b = stealthy_bound(dev, detectors, output, horizons, m, seen, box)
            finite = [v if np.isfinite(v) else None for v in b.deviation]  # JSON has no inf: null, unbounded
            entries.append({"point": point, "signal": signal, "output": output, "margin": m,
                            "bound": finite[-1], "unbounded": finite[-1] is None, "inaccurate": b.inaccurate,
                            "horizon_s": samples * system.sample_time,
                            "curve": {"t_s": [h * system.sample_time for h in b.horizons], "deviation": finite},
                            "attack": b.attack.tolist(), "trajectory": b.trajectory.tolist(),
                            "attack_file": f"{ATTACKS_FOLDER}/{point}.{signal}.{output}.csv"})
    return {"idtool_version": __version__, "system": system.name, "sample_time": system.sample_time,
            "margin": margin, "context": context, "worst_context": seen, "entries": entries, "approximations": APPROXIMATIONS,
            "source": {"model_sha256": sha256_of(model), "calibration_sha256": sha256_of(calibration)}}

