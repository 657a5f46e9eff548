"""The identification report: text for the terminal, PNGs for `--plot DIR`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..artifacts import AtomicOutputs, display_path
from .identify import Identification

__all__ = ["text_report", "write_plots"]


def _num(x, digits=4) -> str:
    if x is None:
        return "-"
    if isinstance(x, list):
        return "[" + ", ".join(_num(v, digits) for v in x) + "]"
    return f"{x:.{digits}g}"


def _pole(p) -> str:
    return f"{p[0]:.4f}{p[1]:+.4f}j" if isinstance(p, list) else f"{p:.4f}"


def text_report(result: Identification) -> str:
    """The report `idtool identify` prints: each loop's model, fit, residual tests and verdict."""
    lines = [f"identified {len(result.loops)} loops of {result.system.name} at Ts = {result.Ts:g} s "
             f"from {len(result.sources)} log(s)"]
    lines += [f"  {display_path(path)}: {why}" for path, why in result.modes.items()]
    for name, res in result.loops.items():
        r = res.report
        loop = res.loop
        lines.append("")
        lines.append(f"{name} ({loop.kind}): {', '.join(loop.inputs)} -> {', '.join(loop.outputs)}")
        lines.append(f"  method     {r['method']}")
        if "singular_values" in r:
            lines.append(f"  states     {r['structure']['states']} (singular values {_num(r['singular_values'][:6], 3)})")
            lines.append(f"  poles      {', '.join(_pole(x) for x in r['poles'])}")
            if r["dc_gain"] is not None:
                lines.append(f"  DC gain    {_num(r['dc_gain'])}")
            fits = ", ".join(f"{k} {v:.2f} %" for k, v in r["fit_percent_per_output"].items())
            lines.append(f"  fit        {fits} ({r['fit_is']})")
            if "D" in r:
                lines.append(f"  D          {_num(np.asarray(r['D']).ravel().tolist())}")
            if "against_simulator" in r:
                a = r["against_simulator"]
                lines.append(f"  simulator  its model's poles {', '.join(_pole(x) for x in a['poles_true'])}; "
                             f"worst gain error {100 * a['worst_gain_error']:.1f} %, phase {a['worst_phase_error_deg']:.1f} deg "
                             f"over {a['band_rad_s'][0]:g}-{a['band_rad_s'][-1]:g} rad/s (logs of idtool simulate only)")
            lines.append(f"  verdict    {r['verdict']}")
            continue
        st = r["structure"]
        lines.append(f"  structure  nb={st['nb']} nf={st['nf']} nk={st['nk']}  ({res.model.n_states} states)")
        p = r["parameters"]
        lines.append(f"  b          {_num(p['b'])}  +- {_num(p['b_std'], 2)}")
        if p["f"]:
            lines.append(f"  f          {_num(p['f'])}  +- {_num(p['f_std'], 2)}")
        lines.append(f"  poles      {', '.join(_pole(x) for x in r['poles']) or 'none'}")
        if loop.kind == "controller":
            lines.append(f"  D          {r['D']:.4f}")
            if r["pid"]:
                pid = r["pid"]
                lines.append(f"  PID        Kp = {pid['Kp']:.4f}  Ki = {pid['Ki']:.4f}  Kd = {pid['Kd']:.4f}")
            lines.append(f"  samples    {r['rows_used']} used, {r['rows_saturated_excluded']} left out at the "
                         f"command limits {r['command_limits']}")
            lines.append(f"  residual   {r['validation_residual_rms']:.3g} RMS on held-out data "
                         f"(rounding the command alone: {r['rounding_floor_rms']:.3g})")
        else:
            lines.append(f"  DC gain    {r['dc_gain']:.5g}")
            lines.append(f"  fit        {r['fit_percent']:.2f} % simulation on {r['validation_samples']} held-out samples; "
                         f"{r['fit_percent_whole_logs']:.2f} % over the whole logs")
            if "noise_ceiling_percent" in r:
                lines.append(f"             noise ceiling {r['noise_ceiling_percent']:.2f} % (the true output's fit "
                             f"to the measurement); {r['fit_to_truth_percent']:.2f} % against the true output")
            lines.append(f"             {r['prediction_fit_percent']:.2f} % 1-step prediction (not a simulation)")
            w, i = r["whiteness"], r["independence"]
            lines.append(f"  residuals  whiteness {w['lags_outside']}/{w['lags']} lags outside the 99 % band "
                         f"(max |rho| {w['max_abs']:.3f}); input independence {i['lags_outside']}/{i['lags']}")
            g = r["integrity"]
            lines.append(f"  integrity  {g['chunks']} chunks identified alone: largest deviation of a DC gain or "
                         f"pole {g['max_robust_z']:.1f} robust sigma, {len(g['flagged_chunks'])} chunks flagged")
            if "closed_loop" in r:
                lines.append(f"  note       {r['closed_loop']}")
        lines.append(f"  verdict    {r['verdict']}")
    for name, amap in result.adaptive.items():
        lines.append("")
        lines.append(f"adaptive estimation map for {name}: B = d * c + e with d = {amap.d:.5g}, e = {amap.e:.5g}, "
                     f"c = {amap.context} minus what its model predicts from the input (the load's share)")
        lines.append(f"  fitted on {amap.windows} steady 1 s windows, c from {amap.context_range[0]:.3g} to "
                     f"{amap.context_range[1]:.3g}; R^2 = {amap.r_squared:.2f}")
    if result.warnings:
        lines.append("")
        lines.extend(f"warning: {w}" for w in result.warnings)
    return "\n".join(lines)


def write_plots(result: Identification, folder: Path, logs_data: dict, out: AtomicOutputs) -> list[Path]:
    """Measured vs simulated output and residual correlations per loop (matplotlib, Agg), written
    through `out` so that they appear with the model or not at all."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for name, (t, y, sim, residual, u) in logs_data.items():
        fig, axes = plt.subplots(3, 1, figsize=(9, 8))
        axes[0].plot(t, y, lw=0.8, label="measured")
        axes[0].plot(t, sim, lw=0.8, label="simulated")
        axes[0].set_title(f"{name}: held-out data, fit {result.loops[name].report.get('fit_percent') or 0:.1f} %")
        axes[0].legend()
        lags = np.arange(1, 26)
        r = residual - residual.mean()
        rho = [r[:-k] @ r[k:] / (r @ r) for k in lags]
        band = 2.5758 / np.sqrt(len(r))
        axes[1].stem(lags, rho)
        axes[1].axhspan(-band, band, alpha=0.2)
        axes[1].set_title("residual autocorrelation (99 % band)")
        uc = u - u.mean()
        cross = [(r[k:] @ uc[: len(uc) - k]) / np.sqrt((r @ r) * (uc @ uc)) for k in range(26)]
        axes[2].stem(np.arange(26), cross)
        axes[2].axhspan(-band, band, alpha=0.2)
        axes[2].set_title("input-residual cross-correlation (99 % band)")
        fig.tight_layout()
        path = folder / f"identify_{name}.png"
        out.write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=90, metadata={"Software": None}))
        plt.close(fig)
        written.append(path)
    return written
