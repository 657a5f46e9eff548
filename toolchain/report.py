"""`idtool report`: one self-contained HTML page (figures embedded) plus the PNGs.

What it shows, each from the artifacts (nothing is re-tuned here):
- identification: each loop's model simulated from the nominal log's input against the measured
  output, and the detector's innovation autocorrelation (the residual test);
- per scenario, the residual powers against their (adaptive) thresholds over time with the
  attack window shaded, like the paper's Figs. 3-5;
- the derived localization table beside the paper's Table II, and the quality on held-out runs;
- calibration (Q, R, thresholds, achieved false-alarm bound) and the plant-only baseline;
- the generated C's footprint (avr-gcc, avr-size) when the AVR toolchain is installed.
Figures are written with matplotlib's Agg backend and no metadata, so a report is reproducible.
"""

from __future__ import annotations

import base64
import html
import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import __version__
from .assess import deviation_text, margin_text
from .calibrate.search import TRANSIENT
from .codegen.measure import avr_cycles, avr_flash
from .context import predicted
from .detectors.artifact import calibration_logs, context_of, load_detectors, load_model, loop_data, read_artifact
from .detectors.regime import Regime
from .health import gaussian_of, health
from .ident.lti import StateSpaceModel
from .localize.timing import row_timing
from .logs import read_log
from .schema import check_assessment, check_made_from
from .sim import sampled, scenario, simulate
from .system import SystemDescription, scenario_defaults

__all__ = ["ATTACK_FIGURES", "ATTACK_FIGURE_DURATION", "ATTACK_FIGURE_START", "CHECK_SCRIPT", "REPORT_SCENARIOS",
           "SCENARIO_DURATION", "SCENARIO_SEED", "attack_figures", "build", "footprint", "identification_figures",
           "scenario_figures"]

REPORT_SCENARIOS = ("nominal", "S1", "S2", "S3", "S4", "S5", "S6", "S7", "S8", "S9", "S10", "S11", "S12", "S13")
SCENARIO_DURATION = 30.0
SCENARIO_SEED = 4

CHECK_SCRIPT = """<script>
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++;
  document.getElementById('render-check').textContent = 'figures rendered: ' + ok + ' of ' + imgs.length;
});
</script>"""


def _figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, metadata={"Software": None})
    return buf.getvalue()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def identification_figures(system: SystemDescription, model_data: dict, detectors: dict, log_path: Path
                           ) -> list[tuple[str, bytes, str]]:
    """The report's figures of each loop on a log: fit, residuals and their whiteness.

    Returns
    -------
    list of (name, png bytes, caption)
    """
    plt = _plt()
    log = read_log(log_path, system, require=[])
    out = []
    for name, det in detectors.items():
        m = StateSpaceModel.from_json(model_data["models"][name])
        d = loop_data(system, det, log, model_data)
        u, y = d.u[0], d.y[0]
        single = y.ndim == 1
        loop = system.loops[name]
        # a model run under feedback that integrates has no meaningful open-loop simulation:
        # show the filter's one-step prediction instead (labelled as such)
        sim = predicted(m, u) if single and u.ndim == 1 and not loop.integrating else None
        residuals = det.residuals(u, y, d.c[0], d.lost[0])
        rows = 1 if single else y.shape[1]  # one panel per output: they have their own units
        fig, axes = plt.subplots(rows + 1, 1, figsize=(9, 2.75 * (rows + 1)))
        t = log.samples["t"].to_numpy()
        if single:
            axes[0].plot(t, y, lw=0.7, label="measured")
        else:
            for j, out_name in enumerate(m.outputs):
                axes[j].plot(t, y[:, j], lw=0.7, label=f"{out_name} measured")
                axes[j].plot(t, y[:, j] - residuals[:, j], lw=0.7, ls="--", label="the filter's 1-step prediction")
                axes[j].set_ylabel(system.signals[out_name].unit)
                axes[j].legend(loc="upper right", fontsize=7)
            axes[0].set_title(f"{name}: {', '.join(m.outputs)} (nominal log)")
        if sim is not None:
            fit = 100 * (1 - np.linalg.norm(y - sim) / np.linalg.norm(y - y.mean()))
            axes[0].plot(t, sim, lw=0.7, label="model, simulated from the input")
            axes[0].set_title(f"{name}: {', '.join(m.outputs)} (nominal log), simulation fit {fit:.1f} %")
        axes[0].legend(loc="upper right", fontsize=7)
        axes[rows - 1].set_xlabel("t (s)")
        lags = np.arange(1, 21)
        for j in range(residuals.shape[1]):
            x = residuals[TRANSIENT:, j] - residuals[TRANSIENT:, j].mean()
            rho = [float(x[:-k] @ x[k:] / (x @ x)) for k in lags]
            axes[-1].stem(lags + 0.2 * j, rho, markerfmt=f"C{j}o", linefmt=f"C{j}-",
                         label=m.outputs[j] if residuals.shape[1] > 1 else None)
        band = 2.5758 / np.sqrt(len(residuals) - TRANSIENT)
        if residuals.shape[1] > 1:
            axes[-1].legend(fontsize=7)
        axes[-1].axhspan(-band, band, alpha=0.2)
        axes[-1].set_title("detector innovation autocorrelation (99 % band of white noise)")
        axes[-1].set_xlabel("lag (samples)")
        fig.tight_layout()
        out.append((f"identify_{name}.png", _figure_png(fig), f"Identification and residual test: {name}"))
        plt.close(fig)
    return out


def scenario_figures(system: SystemDescription, model_data: dict, detectors: dict) -> list[tuple[str, bytes, str]]:
    """The report's figures of each report scenario on the physics testbed: residual powers
    against thresholds, the attack window marked.

    Returns
    -------
    list of (name, png bytes, caption)
    """
    plt = _plt()
    out = []
    for name in REPORT_SCENARIOS:
        scen = scenario(name, SCENARIO_DURATION, system=system)
        log = sampled(simulate(system, scen, SCENARIO_DURATION, SCENARIO_SEED))
        t = log.samples["t"].to_numpy()
        c = context_of(system, model_data, log)
        fig, axes = plt.subplots(len(detectors) + (c is not None), 1, figsize=(9, 2.1 * (len(detectors) + 1)), sharex=True)
        for ax, (lname, det) in zip(axes, detectors.items()):
            d = loop_data(system, det, log, model_data)
            z = det.residual_power(d.u[0], d.y[0], d.c[0], d.lost[0])
            g = det.thresholds(d.c[0], len(z))
            ax.semilogy(t[TRANSIENT:], np.maximum(z[TRANSIENT:], 1e-4), lw=0.7, label=f"r_{lname} power")
            ax.semilogy(t[TRANSIENT:], g[TRANSIENT:], "r--", lw=0.9, label="threshold")
            ax.legend(loc="upper left", fontsize=7)
        if c is not None:
            unit = system.signals[system.roles.context[0]].unit
            axes[-1].plot(t, c, lw=0.7, color="gray", label=f"context indicator ({unit})")
            axes[-1].legend(loc="upper left", fontsize=7)
        for ax in axes:
            for a in scen.attacks:
                ax.axvspan(a.start, a.stop, color="orange", alpha=0.15)
            for ep in scen.loads:
                ax.axvspan(ep.start, ep.stop, color="blue", alpha=0.05)
        axes[0].set_title(f"{name}: {scen.description}" if len(scen.description) < 90 else name)
        axes[-1].set_xlabel("t (s); orange: attack, blue: load")
        fig.tight_layout()
        out.append((f"scenario_{name}.png", _figure_png(fig), f"{name}: residual powers and thresholds"))
        plt.close(fig)
    return out


ATTACK_FIGURES = (("S2", "Fig. 6", "internal sensor attack"), ("S8", "Fig. 7", "external controller attack"))
ATTACK_FIGURE_START = 5.0  # s, as in the paper's Figs. 6-7
ATTACK_FIGURE_DURATION = 15.0


def attack_figures(system: SystemDescription, model_data: dict, detectors: dict) -> list[tuple[str, bytes, str]]:
    """The paper's Figs. 6-7 for this system: (a) the plant output the attack moves (true and as
    measured, with the safe band where the system names one: the lane), (b) the plant residual,
    (c) the controller residual, each power against its threshold; attack from t = 5 s, on a
    constant setpoint so that the attack is all that moves the output."""
    plt = _plt()
    kinds = system.loops_by_kind()
    band = scenario_defaults(system).safe_band
    out_name = system.roles.plant_outputs[0]
    out = []
    for name, figure, what in ATTACK_FIGURES:
        scen = scenario(name, ATTACK_FIGURE_DURATION, attack_window=(ATTACK_FIGURE_START, ATTACK_FIGURE_DURATION),
                        system=system)
        if system.roles.setpoint:
            level = scenario_defaults(system).setpoint
            if level is None:
                log0 = sampled(simulate(system, scenario("nominal", 1.0, system=system), 1.0, SCENARIO_SEED))
                level = float(log0.samples[system.roles.setpoint].iloc[0])
            scen = replace(scen, setpoints=((0.0, level),))
        log = sampled(simulate(system, scen, ATTACK_FIGURE_DURATION, SCENARIO_SEED))
        t = log.samples["t"].to_numpy()
        fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        if f"true_{out_name}" in log.samples:
            axes[0].plot(t, log.samples[f"true_{out_name}"], lw=0.9, label=f"{out_name} (true)")
        axes[0].plot(t, log.samples[out_name], lw=0.6, alpha=0.7, label=f"{out_name} (as the bus carries it)")
        if band is not None:
            for edge in (-band, band):
                axes[0].axhline(edge, color="k", ls=":", lw=0.8)
            lo, hi = axes[0].get_ylim()
            axes[0].set_ylim(max(lo, -4 * band), min(hi, 4 * band))
        axes[0].set_ylabel(system.signals[out_name].unit)
        axes[0].legend(loc="upper left", fontsize=7)
        axes[0].set_title(f"{figure} on {system.name}: {what} ({name}) from t = {ATTACK_FIGURE_START:g} s")
        for ax, kind in zip(axes[1:], ("plant", "controller")):
            lname = kinds.get(kind)
            if lname is None:
                continue
            det = detectors[lname]
            d = loop_data(system, det, log, model_data)
            z = det.residual_power(d.u[0], d.y[0], d.c[0], d.lost[0])
            g = det.thresholds(d.c[0], len(z))
            warm = min(TRANSIENT, int(round(ATTACK_FIGURE_START / system.sample_time)) - 5)
            ax.semilogy(t[warm:], np.maximum(z[warm:], 1e-4), lw=0.7, label=f"r_{lname} power ({kind} residual)")
            ax.semilogy(t[warm:], g[warm:], "r--", lw=0.9, label="threshold")
            ax.legend(loc="upper left", fontsize=7)
        for ax in axes:
            ax.axvspan(ATTACK_FIGURE_START, ATTACK_FIGURE_DURATION, color="orange", alpha=0.12)
        axes[-1].set_xlabel("t (s); orange: attack")
        fig.tight_layout()
        out.append((f"attack_{name}.png", _figure_png(fig), f"{figure}: {what} ({name}) on {system.name}"))
        plt.close(fig)
    return out


def footprint(code_dirs: list[Path], system: SystemDescription, log: Path | None = None) -> list[dict]:
    """Flash and cycles of each generated ids.c on the ATmega328P, when the toolchain is installed
    (cycles over a scenario trace on the system's testbed, or over `log` for a system without one)."""
    rows = []
    for d in code_dirs:
        if not (d / "ids.c").is_file():
            continue
        flash = avr_flash(d)
        if flash is None:
            return []
        cycles, why = avr_cycles(d, system, log=None if system.testbed is not None else log)
        rows.append({"dir": d.name, "flash": flash,
                     "cycles": (f"{cycles['median']} median, {cycles['max']} max ({cycles['trace']} trace); "
                                f"peak stack {cycles['stack']} B") if cycles else f"not measured: {why}"})
    return rows


def _table(header: list[str], rows: list[list]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _bits(p) -> str:
    return " ".join("-" if b is None else str(b) for b in p)


def assessment_section(system: SystemDescription, assessment: dict) -> tuple[list[str], list[tuple[str, bytes, str]]]:
    """The report's stealthy-attack section (`idtool assess`): each point's bound on the first
    plant output against time, beside the safe band where the system declares one, and whether a
    stealthy attacker leaves it within the horizon.

    Returns
    -------
    (list of HTML parts, list of (name, png bytes, caption))"""
    output = system.roles.plant_outputs[0]
    unit = system.signals[output].unit
    band = scenario_defaults(system).safe_band
    entries = [e for e in assessment["entries"] if e["output"] == output]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for e in entries:
        ys = [np.nan if v is None else v for v in e["curve"]["deviation"]]
        ax.plot(e["curve"]["t_s"], ys, marker=".", lw=1, label=f"{e['point']} {e['signal']}")
    if band is not None:
        ax.axhline(band, color="r", ls="--", lw=1, label=f"safe band {band:g} {unit}")
    ax.set_xscale("log")
    ax.set_xlabel("attack duration (s)")
    ax.set_ylabel(f"largest {output} deviation ({unit})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = "assess_bounds.png"
    caption = (f"the largest deviation of {output} a stealthy attacker reaches (every residual below its threshold, "
               f"noise margin {margin_text(assessment['margin'])}), by attack point, against the attack's duration")
    figure = (name, _figure_png(fig), caption)
    plt.close(fig)
    parts = ["<h2>Stealthy attacks</h2>",
             "<p>The largest deviation an attacker who knows the models, gains and thresholds reaches with no alarm "
             "(idtool assess, noise-free; the approximations are listed in assessment.json).</p>",
             _table(["point", "signal", "output", f"bound at {entries[0]['horizon_s']:g} s" if entries else "bound"],
                    [[e["point"], e["signal"], e["output"], deviation_text(e["bound"], unit)]
                     for e in assessment["entries"]])]
    if band is not None and entries:
        worst = max(entries, key=lambda e: np.inf if e["unbounded"] else e["bound"])
        leaves = worst["unbounded"] or worst["bound"] > band
        when = next((t for t, v in zip(worst["curve"]["t_s"], worst["curve"]["deviation"]) if v is None or v > band), None)
        parts.append(f"<p>Safe band |{output}| &lt;= {band:g} {unit}: a stealthy attacker "
                     + (f"leaves it ({worst['point']} on {worst['signal']}, within {when:g} s)." if leaves else
                        f"does not leave it within {worst['horizon_s']:g} s (at most {worst['bound']:.3g} {unit}, "
                        f"{worst['point']} on {worst['signal']}).") + "</p>")
    return parts, [figure]


def sensitivity_section(loc: dict) -> list[str]:
    """The smallest attack of each scenario the IDS detects (localize.sensitivity), and what the
    table was built at."""
    found = loc.get("sensitivity")
    if not found:
        return ["<h2>What the IDS detects</h2><p>Not searched (localize --sensitivity-runs 0).</p>"]
    first = next(iter(found.values()))
    rows = []
    for name, e in found.items():
        if e["minimum"] is None:
            scale = 100.0 if e["kind"] == "relative" else 1.0
            table = "-" if e["table_magnitude"] is None else f"{scale * e['table_magnitude']:.4g}"
            rows.append([name, e["signal"], f"not in {e['share_required']:.0%} of runs", "-", table, e["why"]])
            continue
        unit = "%" if e["kind"] == "relative" else e["unit"]
        scale = 100.0 if e["kind"] == "relative" else 1.0
        rows.append([name, e["signal"], f"{scale * e['minimum']:.4g} {unit}",
                     "-" if e["kind"] == "relative" else f"{e['share_of_range']:.1%}",
                     f"{scale * e['table_magnitude']:.4g} {unit}", e["table_from"]])
    return ["<h2>What the IDS detects</h2>",
            f"<p>The smallest attack of each scenario detected within {first['within_samples']} samples of its start in "
            f"{first['share_required']:.0%} of {first['runs']} runs, on the testbed localize used (bisection on the "
            "magnitude), beside what the localization table was built at. A relative attack is a share of the "
            "signal's value; an offset is also given as a share of the signal's spread in a nominal run.</p>",
            _table(["scenario", "signal", "smallest detected", "of the nominal spread", "table built at", "why"], rows)]


def regime_rows(system: SystemDescription, cal: dict) -> list[list]:
    """Per detector and regime (detectors/regime.py): the rule, its share of the nominal
    samples, the threshold, the Gaussian one at the same P and degrees of freedom, their ratio."""
    rows = []
    for name, d in cal["detectors"].items():
        chi2 = gaussian_of(d, cal["pfa"])
        g = d["threshold"].get("g", d["threshold"].get("b"))
        regime = d.get("regime")
        if regime is None:
            rows.append([name, "all samples", "100 %", f"{g:.4g}", f"{chi2:.4g}", f"{g / chi2:.3g}"])
            continue
        unit = system.signals[regime["signal"]].unit if regime["signal"] in system.signals else ""
        share = regime["evidence"]["share"] if regime.get("evidence") else None
        rule = Regime.from_json(regime).text(unit)
        rows.append([name, rule, _pct(share), f"{regime['g']:.4g}", f"{chi2:.4g}", f"{regime['g'] / chi2:.3g}"])
        rows.append([name, "elsewhere", _pct(None if share is None else 1 - share), f"{g:.4g}", f"{chi2:.4g}",
                     f"{g / chi2:.3g}"])
    return rows


def health_section(system: SystemDescription, model_data: dict, cal: dict) -> list[str]:
    """Each detector's health verdict (toolchain.health): its figures and its weak points."""
    rows, notes = [], []
    for h in health(system, model_data, cal).values():
        f = h.figures
        rows.append([h.loop, h.verdict, f"{f['threshold_ratio']:.3g}",
                     "-" if f["mean_nis"] is None else f"{f['mean_nis']:.3f}",
                     "-" if f["ljung_box_p"] is None else f"{f['ljung_box_p']:.2g}",
                     "-" if f["fit_percent"] is None else f"{f['fit_percent']:.1f} %"])
        notes += [f"<li><b>{html.escape(h.loop)}</b>: {html.escape(w.text())}</li>" for w in h.weaknesses]
        if h.unconfirmed:
            notes.append(f"<li><b>{html.escape(h.loop)}</b>: {html.escape(h.unconfirmed)}</li>")
    return (["<h3>Health of each detector</h3>",
             _table(["detector", "verdict", "threshold / Gaussian", "mean NIS", "Ljung-Box p", "held-out fit"], rows)]
            + ([f"<ul>{''.join(notes)}</ul>"] if notes else []))


def regime_section(system: SystemDescription, cal: dict) -> list[str]:
    """The thresholds against the Gaussian ones, per detector and regime: where a relation does
    not hold as elsewhere, and what it costs there."""
    return ["<h3>Thresholds against the Gaussian, per regime</h3>",
            "<p>A threshold far above the Gaussian one at the same P means residuals with a heavy tail: "
            "the IDS is that much less sensitive there. A regime (calibrate: a signal at a bound or a value "
            "it sits at, where the residuals that set the threshold are confined) has its own, so that it "
            "does not set every other sample's; an attacker who can hold the signal there is judged "
            "against the regime's.</p>",
            _table(["detector", "regime", "share of nominal samples", "threshold", "Gaussian", "ratio"],
                   regime_rows(system, cal))]


def comparison_section(system: SystemDescription, impact: dict) -> list[str]:
    """The detectors compared by how far a stealthy attacker gets past them, at the same P
    (calibration.json's impact: the paper's baseline, its context-aware methods, idtool's)."""
    unit = system.signals[impact["output"]].unit
    return ["<h3>Detectors compared by the stealthy attacker's reach</h3>",
            f"<p>The largest deviation of {impact['output']} an attacker reaches in {impact['horizon_s']:g} s with no "
            "alarm, at the calibration's P, noise-free, at the worst attack point (idtool calibrate).</p>",
            _table(["detectors", "bound", "with CUSUM on top", "worst point"],
                   [[r["detectors"], deviation_text(r["bound"], unit), deviation_text(r["with_cusum"], unit),
                     f"{r['point'] or '-'} {r['signal'] or ''}"]
                    for r in impact["rows"]])]


def build(system: SystemDescription, calibration: str | Path, model: str | Path, localization: str | Path | None,
          code_dirs: list[Path], assessment: str | Path | None = None) -> tuple[str, dict[str, bytes]]:
    """(HTML text, {png name: bytes}). Without a localization, or a testbed to attack the system
    in, the report says so where their sections would be; with an assessment, its section."""
    model_data = load_model(model, system)
    detectors = load_detectors(calibration, system, model_data)
    cal = read_artifact(calibration, system, "calibration", "run `idtool calibrate` first")
    loc = None if localization is None else read_artifact(localization, system, "localization",
                                                           "run `idtool localize` first")
    assessed = None
    if assessment is not None:  # read first: a bad one is refused before the figures are drawn
        assessed = read_artifact(assessment, system, "assessment", "run `idtool assess` first")
        check_assessment(assessment, assessed, system)
        check_made_from(assessment, assessed, "calibration_sha256", calibration, "calibration", "assess")
    nominal = calibration_logs(calibration, cal, "the figures show it")["nominal"][0][0]
    figures = identification_figures(system, model_data, detectors, nominal)
    if system.testbed is not None:
        figures += attack_figures(system, model_data, detectors) + scenario_figures(system, model_data, detectors)
    parts = [f"<h1>idtool report: {html.escape(system.name)}</h1>",
             f"<p>idtool {__version__}. {html.escape(system.description)}</p>", '<p id="render-check">figures: not checked</p>']
    parts.append("<h2>Identification</h2>")
    parts.append(_table(["loop", "structure", "fit % (held-out)", "whiteness", "independence"],
                        [[n, json.dumps(v.get("structure")), "-" if v.get("fit_percent") is None else f"{v['fit_percent']:.1f}",
                          "passed" if v.get("whiteness", {}).get("passed") else "failed",
                          "passed" if v.get("independence", {}).get("passed") else "failed"]
                         for n, v in model_data["validation"].items()]))
    figs = {name: (png, caption) for name, png, caption in figures}
    for name, (png, caption) in figs.items():
        if name.startswith("identify_"):
            parts.append(_img(name, png, caption))
    if assessed is not None:
        more, extra = assessment_section(system, assessed)
        figs.update({name: (png, caption) for name, png, caption in extra})
        parts += more[:1] + [_img(name, png, caption) for name, png, caption in extra] + more[1:]
    parts.append("<h2>Calibration</h2>")
    parts.append(f"<p>per-sample false-alarm probability P = {cal['pfa']:g}</p>")
    parts.append(_table(["detector", "estimation", "threshold", "Q", "R", "achieved P", "P upper 95 %", "samples"],
                        [[n, d["estimation"]["kind"], json.dumps(d["threshold"].get("g", d["threshold"].get("b"))) +
                          (f" + {d['threshold']['a']:.4g} max(c, {d['threshold']['c0']:.3g})"
                           if d["threshold"]["kind"] == "adaptive" else ""),
                          f"{np.asarray(d['Q']).ravel()[0]:.3g}" + (" ..." if np.asarray(d['Q']).size > 1 else ""),
                          f"{np.asarray(d['R']).ravel()[0]:.3g}", f"{d['achieved_pfa']:.2g}", f"{d['pfa_upper_95']:.2g}",
                          d["samples_used"]] for n, d in cal["detectors"].items()]))
    parts += regime_section(system, cal)
    parts += health_section(system, model_data, cal)
    if cal.get("impact"):
        parts += comparison_section(system, cal["impact"])
    if system.testbed is None:
        parts.append("<h2>Attacks</h2>")
        parts.append("<p>No physics testbed simulates this system: no attack figures. "
                     + ("Its localization table comes from the model-based testbed (toolchain/sim/model_testbed.py)."
                        if loc is not None and loc.get("testbed") == "model" else "") + "</p>")
    if loc is None:
        parts.append("<h2>Localization</h2><p>not localized: built without a localization table. The IDS detects; "
                     "its alarms name the residuals that crossed their thresholds.</p>")
        return _page(parts, code_dirs, system, figs, nominal)
    if loc.get("scenarios_not_run"):
        parts.append("<h3>Scenarios not run</h3>")
        parts.append(_table(["scenario", "why"], [[k, v] for k, v in loc["scenarios_not_run"].items()]))
    parts.append("<h2>The paper's Figs. 6-7 on this system</h2>")
    claims = loc.get("paper_claims", [])
    if claims:
        parts.append(_table(["figure", "claim", "holds in (all Monte Carlo runs)"],
                            [[c["figure"], c["claim"], f"{c['holds']} of {c['runs']}"] for c in claims]))
    for name, (png, caption) in figs.items():
        if name.startswith("attack_"):
            parts.append(_img(name, png, caption))
    parts.append("<h2>Scenarios: residual powers against thresholds</h2>")
    for name, (png, caption) in figs.items():
        if name.startswith("scenario_"):
            parts.append(_img(name, png, caption))
    parts += sensitivity_section(loc)
    parts.append("<h2>Localization table</h2>")
    sig = loc["signals"]
    timing = loc.get("timing")
    if not any(any(s != "S1" for s in r["scenarios"]) for r in loc["rows"]):
        parts.append("<p>None: no scenario's attack was detected (above), so the IDS's alarms will read "
                     "\"pattern not in the localization table\".</p>")
        return _page(parts, code_dirs, system, figs, nominal)
    parts.append(_table(sig + ["scenarios", "attack (target/class)", "load"] + (["frame timing (runs)"] if timing else []),
                        [r["pattern"] + [", ".join(r["scenarios"]), r["attack"], "/".join(map(str, r["load"]))]
                         + ([row_timing(r, timing["scenarios"])] if timing else []) for r in loc["rows"]]))
    parts.append("<h3>Beside the paper's Table II</h3>")
    parts.append(_table(["paper pattern (r_speed r_ctrl DC r_DC)", "attack", "load", "ours", "agrees"],
                        [[_bits(r["paper_pattern"]), r["attack"], r["load"],
                          "; ".join(f"{_bits(o['pattern'])} ({', '.join(o['scenarios'])})" for o in r["ours"]) or "-",
                          "yes" if r["agrees"] else "no"] for r in loc["paper_table_ii"]]))
    q = loc["quality"]
    parts.append("<h3>Quality on held-out runs, and the plant-only baseline</h3>")
    parts.append(_table(["scenario", "runs", "detection", "median delay", "p95 delay", "localization", "FA/h",
                         "baseline detection", "baseline FA/h"],
                        [[s, e["runs"], _pct(e.get("detection_rate")), e.get("delay_median", "-"), e.get("delay_p95", "-"),
                          _pct(e.get("localization_accuracy")), f"{e['false_alarms_per_hour']:.0f}",
                          _pct(e.get("baseline_detection_rate")), f"{e['baseline_false_alarms_per_hour']:.0f}"]
                         for s, e in q["scenarios"].items()]))
    return _page(parts, code_dirs, system, figs, nominal)


def _page(parts: list[str], code_dirs: list[Path], system: SystemDescription, figs: dict, log: Path
          ) -> tuple[str, dict[str, bytes]]:
    foot = footprint(code_dirs, system, log)
    parts.append("<h2>Generated C</h2>")
    if foot:
        parts.append(_table(["build", "flash of ids.o on ATmega328P (bytes)", "cycles per ids_step at 16 MHz (simavr)"],
                            [[r["dir"], r["flash"], r["cycles"]] for r in foot]))
    else:
        parts.append("<p>avr-gcc not installed: no footprint.</p>")
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>idtool report</title><style>"
            "body{font-family:sans-serif;max-width:1000px;margin:auto}table{border-collapse:collapse;margin:8px 0}"
            "td,th{border:1px solid #bbb;padding:2px 6px;font-size:13px}img{max-width:100%}</style></head><body>"
            + "\n".join(parts) + CHECK_SCRIPT + "</body></html>\n")
    return page, {name: png for name, (png, _) in figs.items()}


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _img(name: str, png: bytes, caption: str) -> str:
    data = base64.b64encode(png).decode()
    return (f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(caption)} ({name})</figcaption></figure>")
