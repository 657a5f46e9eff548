"""`idtool pipeline`: identify -> calibrate -> localize -> codegen -> report, like a build tool.

Each stage is the library call its command makes (toolchain.stages), with the arguments that
command would get: the pipeline does exactly what a user running them one by one does. A stage
is skipped when the SHA-256 of its inputs, its arguments and its outputs are
what generated/pipeline.json recorded the last time it ran (`force` reruns everything). The stamp
holds no time, so a run that changes nothing writes the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .artifacts import AtomicOutputs, display_path, folder_lock
from .calibrate.impact import IMPACT_HORIZON
from .calibrate.search import CalibrateOptions
from .codegen.render import RUNTIME_FILES
from .errors import InputError
from .localize import LocalizeOptions
from .resources import templates_dir
from .stages import assess_stage, calibrate_stage, codegen_stage, identify_stage, localize_stage, report_stage
from .system import SystemDescription

__all__ = ["STAMP", "Pipeline", "Stage", "StageResult"]

STAMP = "pipeline.json"


@dataclass
class Stage:
    """One stage: the library call that runs it, and the command line that does the same (what
    its run is recorded by, and what a user types to run it alone)."""

    name: str
    argv: list[str]
    inputs: list[Path]
    outputs: list[Path]
    call: Callable[[], str]  # writes the outputs; returns what the command prints
    skip_args: tuple[str, ...] = ()  # arguments that do not change the result (e.g. --jobs N)

    def key_args(self) -> list[str]:
        """The stage's arguments that decide its outputs (paths of inputs left out: their hashes count)."""
        out, skip = [], False
        for a in self.argv:
            if skip:
                skip = False
                continue
            if a in self.skip_args:
                skip = True
                continue
            out.append(display_path(a) if Path(a).exists() or a.endswith((".json", ".csv", ".log")) else a)
        return out


@dataclass
class StageResult:
    """One stage of a pipeline run: whether it ran (or its outputs were current) and how long."""

    name: str
    ran: bool
    seconds: float
    log: str = ""


@dataclass
class Pipeline:
    """The whole job (`idtool pipeline`): each stage rerun only when its inputs changed since its
    last outputs.
    """

    system: SystemDescription
    system_arg: str
    out: Path
    pfa: float = 1e-6
    runs: int = 10
    jobs: int = 1
    seed: int = 0
    targets: tuple[str, ...] = ("avr",)
    numerics: tuple[str, ...] = ("float", "fixed")
    identify_logs: list[Path] | None = None
    nominal_logs: list[Path] | None = None
    load_logs: list[Path] | None = None
    report: bool = True
    results: list[StageResult] = field(default_factory=list)

    def paths(self) -> dict[str, Path]:
        """Where each artifact of the run goes."""
        o = self.out
        return {"model": o / "model.json", "calibration": o / "calibration.json", "localization": o / "localization.json",
                "assessment": o / "assessment.json", "report": o / "report" / "report.html"}

    def codegen_dir(self, target: str, numeric: str) -> Path:
        """Where the C of `target` and `numeric` goes, e.g. avr-fixed/."""
        return self.out / (target + ("-fixed" if numeric == "fixed" else ""))

    def stages(self) -> list[Stage]:
        """The run's stages in order, with their inputs and outputs."""
        p, s = self.paths(), self.system
        system_files = [s.path] + ([s.dbc_path] if s.dbc_path else [])
        ident = self.identify_logs or s.default_logs("identify")
        nominal = self.nominal_logs or s.default_logs("nominal")
        load = self.load_logs if self.load_logs is not None else (s.default_logs("load") if "load" in s.datasets else [])
        sys_args = ["--system", self.system_arg]
        loc_args = ["--localization", str(p["localization"])]
        loc_files = [p["localization"]]
        ident, nominal, load = list(map(str, ident)), list(map(str, nominal)), list(map(str, load))
        stages = [
            Stage("identify", ["identify", *ident, *sys_args, "-o", str(p["model"])],
                  system_files + list(map(Path, ident)), [p["model"]],
                  lambda: identify_stage(s, ident, p["model"])),
            Stage("calibrate", ["calibrate", *nominal, *(["--load", *load] if load else []),
                                "--pfa", repr(self.pfa), "--model", str(p["model"]), "--seed", str(self.seed), *sys_args,
                                "-o", str(p["calibration"])],
                  system_files + [p["model"], *map(Path, nominal), *map(Path, load)], [p["calibration"]],
                  lambda: calibrate_stage(s, str(p["model"]), nominal, load, p["calibration"],
                                          CalibrateOptions(pfa=self.pfa, seed=self.seed, impact_horizon=IMPACT_HORIZON))),
            Stage("localize", ["localize", "--runs", str(self.runs), "--seed", str(self.seed), "--jobs", str(self.jobs),
                               "--calibration", str(p["calibration"]), "--model", str(p["model"]), *sys_args,
                               "-o", str(p["localization"])],
                  system_files + [p["calibration"], p["model"]],
                  [p["localization"], p["localization"].with_suffix(".md"), p["localization"].with_suffix(".csv")],
                  lambda: localize_stage(s, self.system_arg, p["calibration"], p["model"], p["localization"],
                                         LocalizeOptions(runs=self.runs, seed=self.seed, jobs=self.jobs)),
                  skip_args=("--jobs",)),
            Stage("assess", ["assess", "--calibration", str(p["calibration"]), "--model", str(p["model"]), *sys_args,
                             "-o", str(p["assessment"])],
                  system_files + [p["calibration"], p["model"]], [p["assessment"]],
                  lambda: assess_stage(s, p["calibration"], p["model"], p["assessment"])),
        ]
        templates = _template_files()
        for target in self.targets:
            for numeric in self.numerics:
                d = self.codegen_dir(target, numeric)
                stages.append(Stage(f"codegen {target} {numeric}",
                                    ["codegen", "--target", target, "--numeric", numeric, "--calibration", str(p["calibration"]),
                                     "--model", str(p["model"]), *loc_args, *sys_args, "-o", str(d)],
                                    system_files + [p["calibration"], p["model"], *loc_files, *templates],
                                    [d / "ids_config.h", d / "ids.h", d / "ids.c", *(d / f for f in RUNTIME_FILES)],
                                    lambda target=target, numeric=numeric, d=d: codegen_stage(
                                        s, str(p["calibration"]), str(p["model"]), p["localization"], target, numeric, d)))
        if self.report:
            code = [self.out / "avr", self.out / "avr-fixed"]  # what `idtool report` measures by default
            stages.append(Stage("report", ["report", "--calibration", str(p["calibration"]), "--model", str(p["model"]),
                                           *loc_args, "--assessment", str(p["assessment"]), *sys_args,
                                           "-o", str(p["report"].parent)],
                                system_files + [p["calibration"], p["model"], *loc_files, p["assessment"],
                                                *[d / "ids.c" for d in (self.codegen_dir(t, n) for t in self.targets
                                                                        for n in self.numerics)]],
                                [p["report"]],
                                lambda: report_stage(s, str(p["calibration"]), str(p["model"]), p["localization"], code,
                                                     p["report"].parent, p["assessment"])))
        return stages

    # --- running --------------------------------------------------------------------------
    def run(self, force: bool = False, echo=print) -> list[StageResult]:
        """Run the stages that are not up to date, in order; `echo` gets a line per stage.

        Returns
        -------
        list of StageResult
            Per stage: whether it ran, how long it took and what its command would have printed.
        """
        with folder_lock(self.out):  # the whole run: another pipeline into the folder is refused
            return self._run(force, echo)

    def _run(self, force: bool, echo) -> list[StageResult]:
        stamp_path = self.out / STAMP
        stamps = _read_stamp(stamp_path)
        stages = self.stages()
        produced = {o for st in stages for o in st.outputs}
        for stage in stages:
            missing = [x for x in stage.inputs if not Path(x).is_file() and x not in produced]
            if missing:
                raise InputError(missing[0], f"input of the {stage.name} stage does not exist")
            record = _record(stage)
            if not force and record is not None and stamps.get(stage.name) == record:
                self.results.append(StageResult(stage.name, False, 0.0))
                echo(f"  {stage.name:22s} up to date")
                continue
            t = time.monotonic()
            try:
                log = stage.call()
            except InputError as exc:  # the stage's own error, said to be the stage's
                raise type(exc)(exc.source, f"{exc.problem} (the {stage.name} stage: idtool {' '.join(stage.argv)})",
                                exc.place) from None
            seconds = time.monotonic() - t
            self.results.append(StageResult(stage.name, True, seconds, log))
            echo(f"  {stage.name:22s} done in {seconds:5.1f} s -> {', '.join(display_path(o) for o in stage.outputs[:1])}")
            stamps[stage.name] = _record(stage)
            with AtomicOutputs() as out:
                out.write_bytes(stamp_path, (json.dumps(stamps, indent=1, sort_keys=True) + "\n").encode())
        return self.results


def _template_files() -> list[Path]:
    """Every file the C is made from: the templates, their per-kind fragments and the runtime."""
    return sorted(p for p in templates_dir().rglob("*") if p.is_file() and p.suffix in (".j2", ".h"))


def _sha(path: Path) -> str | None:
    p = Path(path)
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None


def _record(stage: Stage) -> dict | None:
    """What a stage's last run is recognized by (its arguments, the SHA-256 of its inputs and
    outputs, and of idtool's own code: a new idtool reruns); None while a file is missing."""
    inputs = {display_path(x): _sha(x) for x in stage.inputs}
    outputs = {display_path(x): _sha(x) for x in stage.outputs}
    if None in inputs.values() or None in outputs.values():
        return None
    return {"args": stage.key_args(), "inputs": inputs, "outputs": outputs, "idtool": _tool_hash()}


_TOOL_HASH: list[str] = []


def _tool_hash() -> str:
    if not _TOOL_HASH:
        h = hashlib.sha256()
        package = Path(__file__).resolve().parent
        for path in sorted(package.rglob("*.py")) + _template_files():
            h.update(path.name.encode())
            h.update(path.read_bytes())
        _TOOL_HASH.append(h.hexdigest())
    return _TOOL_HASH[0]


def _read_stamp(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, json.JSONDecodeError):
        return {}
