"""The system description: one monitored control system, declared in a TOML file.

Every pipeline stage takes a :class:`SystemDescription` instead of hard-coding the DC motor.
It names the sample time, the signals and the CAN frames that carry them (with a DBC), the roles
signals play, the loops the IDS monitors, the ECUs, and the platform semantics that decide how
duplicated frames are consumed. It is validated on load; every error names the offending key.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from .errors import InputError
from .pycan import cantools
from .resources import builtin_systems, datasets_dir

__all__ = ["ACTUATOR_APPLY", "ATTACK_KINDS", "CONTROLLER_TRIGGERS", "C_KEYWORDS", "DEFAULT_LOAD_TORQUE", "ECU_ROLES",
           "measured_signals", "IDENTIFIER", "IDENTIFIER_MAX", "IDS_SAMPLE", "LOAD_DIRECTIONS", "LOOP_KINDS", "LOOP_METHODS",
           "PHYSICS_TESTBEDS", "SAMPLE_TIME_RANGE", "AttackSpec", "CsvLayout", "Ecu", "Loop", "Platform", "Roles",
           "ScenarioDefaults", "Signal", "SystemDescription", "TomlTable", "check_identifier", "load_system",
           "parse_system", "resolve_system_path", "scenario_defaults", "with_platform"]

LOOP_KINDS = ("plant", "controller", "context")
ECU_ROLES = ("supervisor", "sensor", "context_sensor", "controller", "actuator", "ids")
CONTROLLER_TRIGGERS = ("each_frame", "periodic_latest")
ACTUATOR_APPLY = ("each_frame", "latest")
IDS_SAMPLE = ("last", "first")
LOAD_DIRECTIONS = ("positive", "either")
LOOP_METHODS = ("auto", "subspace")
SAMPLE_TIME_RANGE = (1e-4, 60.0)  # s: 10 kHz to a minute; the ECU counts periods in whole microseconds
# Signal and loop names become C identifiers (struct fields, functions, macros) in the generated
# code: an identifier of at most IDENTIFIER_MAX characters that is no C keyword, and names that
# differ in more than case (macros are their upper case).
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
IDENTIFIER_MAX = 32
C_KEYWORDS = frozenset("""auto break case char const continue default do double else enum extern float for goto if
    inline int long register restrict return short signed sizeof static struct switch typedef union unsigned void
    volatile while _Bool _Complex _Imaginary""".split())


PHYSICS_TESTBEDS = ("dc_motor", "lane_keeping")  # the simulators in toolchain.sim


@dataclass(frozen=True)
class Signal:
    """One signal of a system: its unit, where it travels (CAN id and DBC signal, or CSV column)
    and its valid range.
    """

    name: str
    unit: str
    can_id: int | None  # None: the signal is only ever logged as CSV (no DBC)
    dbc_signal: str | None
    column: str  # its column name in CSV logs
    message: str | None  # DBC message name, resolved on load
    extended: bool = False  # the DBC message has a 29-bit id
    # the values it can physically take ([range] in the TOML, else the DBC's minimum and maximum):
    # a value outside is no measurement (ident.quirks); None: not known
    valid_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class Loop:
    """A residual generator: a model from `inputs` to `outputs` run by the IDS.

    For a controller loop the model input is the tracking error inputs[0] - inputs[1]
    (setpoint minus measured output) and the output is the command.
    """

    name: str
    kind: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    structure: tuple[int, int, int] | None = None  # (nb, nf, nk) to fix; None: chosen from the data
    # a controller whose input is the tracking error inputs[0] - inputs[1] (a PID); False: it
    # takes its inputs as they are (an LQG controller reading the setpoint and every measurement)
    tracking_error: bool = False
    # the plant integrates (a vehicle's lateral position): poles on the unit circle are expected
    integrating: bool = False
    # a context loop whose disturbance may push either way (side wind from the left or the
    # right): the context indicator is the deviation's magnitude; "positive": a load only adds
    load_direction: str = "positive"
    # "auto": polynomial (OE/IV) for SISO loops, subspace for MIMO ones; "subspace": always
    # subspace (closed-loop data: predictor-based), for a SISO loop whose noise is coloured by
    # the same dynamics as its input (IV is consistent there, but far from efficient)
    method: str = "auto"
    # its output's noise never reaches its inputs (no controller reads the output, and no
    # disturbance enters both: the DC motor's armature circuit, current from PWM and speed, where
    # the load enters the mechanical equation only): identify it from every log, closed-loop ones
    # too, where they vary its inputs more (the subspace path otherwise prefers open-loop logs)
    exogenous_inputs: bool = False


@dataclass(frozen=True)
class Ecu:
    """An ECU of the system: its role and the signals it sends and receives."""

    name: str
    role: str
    sends: tuple[str, ...]
    receives: tuple[str, ...]


@dataclass(frozen=True)
class Platform:
    """How ECUs consume frames; this is what makes a masquerade attack do what it does."""

    controller_trigger: str
    actuator_apply: str
    actuator_min_interval: float
    injection_rate: float
    bus_bitrate: int
    # which of a period's frames of one signal the IDS takes as the sample (a masquerade makes
    # several): the last received before the next sample instant, or the first
    ids_sample: str = "last"


@dataclass(frozen=True)
class CsvLayout:
    """How CSV logs of this system are laid out: real exports carry banners and lack headers."""

    time_column: str = "t"
    skip_rows: int = 0  # lines before the header (or before the data, with `names`)
    names: tuple[str, ...] | None = None  # column names for a file without a header line


@dataclass(frozen=True)
class Roles:
    """Which signals are the setpoint, the plant's inputs and outputs, the context, and the anchor
    the IDS samples on.
    """

    setpoint: str | None
    plant_inputs: tuple[str, ...]
    plant_outputs: tuple[str, ...]
    context: tuple[str, ...]
    sample_anchor: str


@dataclass(frozen=True)
class SystemDescription:
    """A parsed system description (system.toml with its DBC): signals, roles, loops, ECUs,
    platform semantics and default logs; what every stage reads first.
    """

    name: str
    description: str
    path: Path
    sample_time: float
    dbc_path: Path | None
    signals: dict[str, Signal]
    roles: Roles
    loops: dict[str, Loop]
    ecus: dict[str, Ecu]
    platform: Platform
    simulator: dict[str, Any]
    csv: CsvLayout
    datasets: dict[str, tuple[Path, ...]] = field(default_factory=dict)  # role -> default logs
    scenarios: dict[str, Any] = field(default_factory=dict)  # what Table I's attacks and load mean here

    @property
    def signal_names(self) -> list[str]:
        """The signals' names, in the description's order."""
        return list(self.signals)

    def load_dbc(self) -> cantools.database.can.Database:
        """The system's DBC (cantools).

        Raises
        ------
        InputError
            For a system without a DBC.
        """
        if self.dbc_path is None:
            raise InputError(self.path, "this system has no DBC, so it cannot read or write CAN logs", "dbc")
        return cantools.database.load_file(str(self.dbc_path))

    @property
    def testbed(self) -> str | None:
        """The physics testbed that simulates this system (`[simulator] model`), or None: a system
        without one cannot be attacked in simulation, so no localization table is derived."""
        model = self.simulator.get("model")
        return model if model in PHYSICS_TESTBEDS else None

    def default_logs(self, role: str) -> list[Path]:
        """The logs the system description names for a stage (`[datasets]`), for runs without LOG."""
        if role not in self.datasets:
            raise InputError(self.path, f"no log given and the system names no default {role!r} logs", "datasets")
        return list(self.datasets[role])

    def loops_by_kind(self) -> dict[str, str]:
        """kind -> the loop that stands for it (the paper's r_speed, r_ctrl, r_DC): for "plant"
        the loop of the plant's outputs (not a further plant loop such as the DC motor's
        armature), for the other kinds the first declared."""
        out: dict[str, str] = {}
        for name, loop in self.loops.items():
            if loop.kind != "plant" or tuple(loop.outputs) == tuple(self.roles.plant_outputs):
                out.setdefault(loop.kind, name)
        return out

    def ecu_with_role(self, role: str) -> Ecu:
        """The ECU of a role (sensor, controller, actuator, ids)."""
        for ecu in self.ecus.values():
            if ecu.role == role:
                return ecu
        raise InputError(self.path, f"no ECU has role {role!r}", "ecus")


class TomlTable:
    """Typed access to one TOML table, so every error can name its dotted key."""

    def __init__(self, source: Path, data: dict, prefix: str = ""):
        self.source, self.data, self.prefix = source, data, prefix
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        """The dotted key of `name` in the file, for error messages."""
        return f"{self.prefix}{name}"

    def fail(self, name: str, problem: str) -> InputError:
        """The InputError naming the file and `name`'s key."""
        return InputError(self.source, problem, self.key(name))

    def get(self, name: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
        """`name`'s value of type `kind`, or `default`; marks it used (reject_unknown)."""
        self.used.add(name)
        if name not in self.data:
            if default is ...:
                raise self.fail(name, "missing")
            return default
        value = self.data[name]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) and kind is not bool:
            raise self.fail(name, f"expected {_kind_name(kind)}, got a boolean")
        if not isinstance(value, kind):
            raise self.fail(name, f"expected {_kind_name(kind)}, got {type(value).__name__}")
        return value

    def table(self, name: str, default: Any = ...) -> "TomlTable":
        """`name`'s subtable, as a TomlTable."""
        value = self.get(name, dict, {} if default is not ... else ...)
        return TomlTable(self.source, value, f"{self.key(name)}.")

    def names(self, name: str, default: Any = ...) -> tuple[str, ...]:
        """`name`'s list of signal names."""
        value = self.get(name, list, default)
        if not all(isinstance(v, str) for v in value):
            raise self.fail(name, "expected a list of signal names")
        return tuple(value)

    def reject_unknown(self) -> None:
        """Fails on the first key no get asked for: a misspelt key is an error, not ignored."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key")


def check_identifier(table: TomlTable, name: str, names_so_far) -> None:
    """A signal's or loop's key: a C identifier (it is one in the generated code), or the refusal
    naming the key. Nothing from a description reaches the C unchecked."""
    if not IDENTIFIER.fullmatch(name) or len(name) > IDENTIFIER_MAX:
        raise table.fail(name, f"names a C identifier in the generated code: letters, digits and '_', not starting "
                               f"with a digit, at most {IDENTIFIER_MAX} characters (got {name!r})")
    if name in C_KEYWORDS or name.startswith("__"):
        raise table.fail(name, f"{name!r} is reserved in C; choose another name")
    clash = next((other for other in names_so_far if other.upper() == name.upper()), None)
    if clash is not None:
        raise table.fail(name, f"differs from {clash!r} only in case (the generated macros are upper case)")


def _kind_name(kind: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", list: "a list", dict: "a table"}
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def resolve_system_path(system: str | Path) -> Path:
    """A built-in name (``dc_motor``) or a path to a TOML file."""
    text = str(system)
    if text in builtin_systems():
        return datasets_dir() / text / "system.toml"
    path = Path(text)
    if path.is_dir():
        path = path / "system.toml"
    if not path.is_file():
        known = ", ".join(builtin_systems()) or "none"
        raise InputError(text, f"no such system description (built-in systems: {known})")
    return path


def load_system(system: str | Path = "dc_motor") -> SystemDescription:
    """The system description of a built-in name or a TOML path, validated with its DBC.

    Returns
    -------
    SystemDescription

    Raises
    ------
    InputError
        Naming the file and key of what is wrong.
    """
    path = resolve_system_path(system)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, f"not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read: {exc}") from None
    return parse_system(data, path)


def parse_system(data: dict, path: Path) -> SystemDescription:
    """A system description from parsed TOML `data` read from `path` (load_system's core).

    Returns
    -------
    SystemDescription
    """
    top = TomlTable(path, data)
    name = top.get("name", str)
    description = top.get("description", str, "")
    sample_time = top.get("sample_time", float)
    if not math.isfinite(sample_time) or not SAMPLE_TIME_RANGE[0] <= sample_time <= SAMPLE_TIME_RANGE[1]:
        raise top.fail("sample_time", f"must be {SAMPLE_TIME_RANGE[0]:g} to {SAMPLE_TIME_RANGE[1]:g} s (a monitored loop's "
                                      f"period), got {sample_time}")
    if abs(sample_time * 1e6 - round(sample_time * 1e6)) > 1e-6:
        raise top.fail("sample_time", f"must be a whole number of microseconds (the ECU's clock), got {sample_time}")
    dbc_rel = top.get("dbc", str, None)
    dbc_path, dbc = None, None
    if dbc_rel is not None:
        dbc_path = (path.parent / dbc_rel).resolve()
        if not dbc_path.is_file():
            raise top.fail("dbc", f"DBC file {dbc_path} does not exist")
        try:
            dbc = cantools.database.load_file(str(dbc_path))
        except Exception as exc:  # cantools raises many types for malformed files
            raise InputError(dbc_path, f"not a readable DBC: {exc}") from None

    signals = _parse_signals(top.table("signals"), dbc, dbc_path)
    roles = _parse_roles(top.table("roles"), signals)
    ecus = _parse_ecus(top.table("ecus"), signals)
    loops = _parse_loops(top.table("loops"), signals, roles, ecus)
    platform = _parse_platform(top.table("platform", {}))
    simulator = top.get("simulator", dict, {})
    scenarios = top.get("scenarios", dict, {})
    csv = _parse_csv(top.table("csv", {}))
    datasets_table = top.table("datasets", {})
    datasets = {}
    for role in ("identify", "nominal", "load"):
        if role in datasets_table.data:
            datasets[role] = tuple((path.parent / n).resolve() for n in datasets_table.names(role))
    datasets_table.reject_unknown()
    top.reject_unknown()
    system = SystemDescription(
        name=name,
        description=description,
        path=path.resolve(),
        sample_time=sample_time,
        dbc_path=dbc_path,
        signals=signals,
        roles=roles,
        loops=loops,
        ecus=ecus,
        platform=platform,
        simulator=simulator,
        csv=csv,
        datasets=datasets,
        scenarios=scenarios,
    )
    scenario_defaults(system)  # validated on load, like every other table
    return system


def _parse_signals(table: TomlTable, dbc, dbc_path: Path) -> dict[str, Signal]:
    if not table.data:
        raise InputError(table.source, "at least one signal is required", "signals")
    signals: dict[str, Signal] = {}
    columns: dict[str, str] = {}
    for name in table.data:
        check_identifier(table, name, signals)
        spec = table.table(name)
        can_id, dbc_signal, message_name = None, None, None
        if dbc is not None:
            can_id = spec.get("can_id", int)
            dbc_signal = spec.get("dbc_signal", str)
            matches = [m for m in dbc.messages if m.frame_id == can_id]
            if not matches:
                raise spec.fail("can_id", f"frame id 0x{can_id:X} is not in {dbc_path.name}")
            if len(matches) > 1:
                raise spec.fail("can_id", f"{dbc_path.name} has a standard and an extended frame 0x{can_id:X}: "
                                          "the IDS cannot tell which one the signal is in")
            message = matches[0]
            if dbc_signal not in [s.name for s in message.signals]:
                raise spec.fail("dbc_signal", f"message {message.name} has no signal {dbc_signal!r}")
            message_name = message.name
        valid_range = None
        if "range" in spec.data:
            bounds = spec.get("range", list)
            if (len(bounds) != 2 or not all(isinstance(b, (int, float)) and not isinstance(b, bool) for b in bounds)
                    or not all(math.isfinite(b) for b in bounds) or not bounds[0] < bounds[1]):
                raise spec.fail("range", f"expected [low, high], two finite numbers with low < high, got {bounds!r}")
            valid_range = (float(bounds[0]), float(bounds[1]))
        elif dbc is not None:
            dbc_sig = message.get_signal_by_name(dbc_signal)
            if dbc_sig.minimum is not None and dbc_sig.maximum is not None and dbc_sig.maximum > dbc_sig.minimum:
                valid_range = (float(dbc_sig.minimum), float(dbc_sig.maximum))
        column = spec.get("column", str, name)
        if column in columns:
            raise spec.fail("column", f"column {column!r} is also used by signal {columns[column]!r}")
        columns[column] = name
        signals[name] = Signal(name, spec.get("unit", str, ""), can_id, dbc_signal, column, message_name,
                               bool(dbc is not None and message.is_extended_frame), valid_range)
        spec.reject_unknown()
    return signals


def _check_signals(table: TomlTable, key: str, names: tuple[str, ...], signals: dict) -> None:
    for n in names:
        if n not in signals:
            raise table.fail(key, f"unknown signal {n!r} (signals: {', '.join(signals)})")


def _parse_roles(table: TomlTable, signals: dict[str, Signal]) -> Roles:
    setpoint = table.get("setpoint", str, None)
    if setpoint is not None:
        _check_signals(table, "setpoint", (setpoint,), signals)
    fields = {}
    for key in ("plant_inputs", "plant_outputs", "context"):
        fields[key] = table.names(key, () if key == "context" else ...)
        if key != "context" and not fields[key]:
            raise table.fail(key, "at least one signal is required")
        _check_signals(table, key, fields[key], signals)
    anchor = table.get("sample_anchor", str, fields["plant_outputs"][0])
    _check_signals(table, "sample_anchor", (anchor,), signals)
    table.reject_unknown()
    return Roles(setpoint=setpoint, sample_anchor=anchor, **fields)


def _parse_loops(table: TomlTable, signals: dict[str, Signal], roles: Roles, ecus: dict[str, "Ecu"]) -> dict[str, Loop]:
    if not table.data:
        raise InputError(table.source, "at least one loop is required", "loops")
    loops = {}
    for name in table.data:
        check_identifier(table, name, loops)
        spec = table.table(name)
        kind = spec.get("kind", str)
        if kind not in LOOP_KINDS:
            raise spec.fail("kind", f"must be one of {', '.join(LOOP_KINDS)}, got {kind!r}")
        inputs, outputs = spec.names("inputs"), spec.names("outputs")
        for key, names in (("inputs", inputs), ("outputs", outputs)):
            if not names:
                raise spec.fail(key, "at least one signal is required")
            _check_signals(spec, key, names, signals)
        if own := [n for n in outputs if n in inputs]:
            raise spec.fail("inputs", f"loop {name!r} reads its own output {own[0]!r}: a residual of a signal against "
                                      "itself is 0 whatever an attacker does")
        if kind == "controller" and roles.setpoint is not None and roles.setpoint not in inputs:
            raise spec.fail("inputs", f"a controller loop reads the setpoint {roles.setpoint!r} and what it measures: "
                                      "[setpoint, measured output] (or more measurements)")
        tracking = spec.get("tracking_error", bool, kind == "controller" and len(inputs) == 2
                            and inputs[0] == roles.setpoint)
        if tracking and (kind != "controller" or len(inputs) != 2):
            raise spec.fail("tracking_error", "only a controller loop with inputs [setpoint, measured output] "
                                              "takes their difference")
        integrating = spec.get("integrating", bool, False)
        direction = spec.get("load_direction", str, "positive")
        if direction not in LOAD_DIRECTIONS:
            raise spec.fail("load_direction", f"must be one of {', '.join(LOAD_DIRECTIONS)}, got {direction!r}")
        structure = None
        if "structure" in spec.data:
            structure = spec.get("structure", list)
            if len(structure) != 3 or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                                               for v in structure) or structure[0] < 1:
                raise spec.fail("structure", "expected [nb, nf, nk]: integers, nb >= 1, nf >= 0, nk >= 0")
            structure = tuple(structure)
        method = spec.get("method", str, "auto")
        if method not in LOOP_METHODS:
            raise spec.fail("method", f"must be one of {', '.join(LOOP_METHODS)}, got {method!r}")
        exogenous = spec.get("exogenous_inputs", bool, False)
        if exogenous and (kind == "controller" or set(outputs) & {s for e in ecus.values() if e.role == "controller"
                                                                  for s in e.receives}):
            raise spec.fail("exogenous_inputs", "a loop whose output a controller reads is under feedback: its "
                                                "inputs see its output's noise")
        loops[name] = Loop(name, kind, inputs, outputs, structure, tracking, integrating, direction, method, exogenous)
        spec.reject_unknown()
    return loops


def _parse_ecus(table: TomlTable, signals: dict[str, Signal]) -> dict[str, Ecu]:
    ecus = {}
    for name in table.data:
        spec = table.table(name)
        role = spec.get("role", str)
        if role not in ECU_ROLES:
            raise spec.fail("role", f"must be one of {', '.join(ECU_ROLES)}, got {role!r}")
        sends, receives = spec.names("sends", ()), spec.names("receives", ())
        _check_signals(spec, "sends", sends, signals)
        _check_signals(spec, "receives", receives, signals)
        ecus[name] = Ecu(name, role, sends, receives)
        spec.reject_unknown()
    return ecus


def _parse_csv(table: TomlTable) -> CsvLayout:
    time_column = table.get("time_column", str, "t")
    skip_rows = table.get("skip_rows", int, 0)
    if skip_rows < 0:
        raise table.fail("skip_rows", "must be zero or more lines")
    names = table.names("names", None) if "names" in table.data else None
    if names is not None and time_column not in names:
        raise table.fail("names", f"must include the time column {time_column!r}")
    table.reject_unknown()
    return CsvLayout(time_column, skip_rows, names)


def _parse_platform(table: TomlTable) -> Platform:
    trigger = table.get("controller_trigger", str, "each_frame")
    if trigger not in CONTROLLER_TRIGGERS:
        raise table.fail("controller_trigger", f"must be one of {', '.join(CONTROLLER_TRIGGERS)}, got {trigger!r}")
    apply = table.get("actuator_apply", str, "each_frame")
    if apply not in ACTUATOR_APPLY:
        raise table.fail("actuator_apply", f"must be one of {', '.join(ACTUATOR_APPLY)}, got {apply!r}")
    min_interval = table.get("actuator_min_interval", float, 0.0)
    if not math.isfinite(min_interval) or min_interval < 0:
        raise table.fail("actuator_min_interval", "must be a non-negative number of seconds")
    rate = table.get("injection_rate", float, 10.0)
    if not math.isfinite(rate) or rate <= 0:
        raise table.fail("injection_rate", "must be a positive number of frames per period")
    bitrate = table.get("bus_bitrate", int, 500_000)
    if bitrate <= 0:
        raise table.fail("bus_bitrate", "must be a positive number of bit/s")
    ids_sample = table.get("ids_sample", str, "last")
    if ids_sample not in IDS_SAMPLE:
        raise table.fail("ids_sample", f"must be one of {', '.join(IDS_SAMPLE)}, got {ids_sample!r}")
    table.reject_unknown()
    return Platform(trigger, apply, min_interval, rate, bitrate, ids_sample)


def with_platform(system: SystemDescription, settings: list[str]) -> SystemDescription:
    """The system with some platform semantics changed, from KEY=VALUE texts (as given to
    --platform), checked by the same rules as the [platform] table."""
    data = asdict(system.platform)
    for text in settings:
        key, sep, value = text.partition("=")
        if not sep or not key.strip():
            raise InputError("--platform", f"expected KEY=VALUE, got {text!r}")
        try:
            data[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            data[key.strip()] = value.strip()  # a bare word: a string
    platform = _parse_platform(TomlTable(Path("--platform"), data, "platform."))
    return replace(system, platform=platform)


# -- [scenarios]: what Table I's scenarios attack on this system ---------------------------------
ATTACK_KINDS = ("relative", "offset", "constant")
DEFAULT_LOAD_TORQUE = 0.4  # N m: 1 A more current, 45 rpm less speed open-loop


@dataclass(frozen=True)
class AttackSpec:
    """How a system's scenarios attack one signal: which signal, how, how much."""

    signal: str
    kind: str = "relative"
    magnitude: float = 0.10


@dataclass(frozen=True)
class ScenarioDefaults:
    """What Table I's scenarios mean for one system (`[scenarios]` of its description): the
    attacked measurement and command, and the load of S1. Without the table: the first plant
    output and input, +10 %, and the DC motor's 0.4 N m."""

    sensor: AttackSpec | None = None  # None: the first plant output, +10 %
    command: AttackSpec | None = None  # None: the first plant input, +10 %
    injection: dict[str, AttackSpec] = field(default_factory=dict)  # masquerade overrides per signal
    load: float = DEFAULT_LOAD_TORQUE
    load_ramp: float = 0.5
    # |first plant output| beyond this means the attack reached its goal (a vehicle out of its
    # lane); None: the system names no such band
    safe_band: float | None = None
    # the constant setpoint the attack figures run at (the lane centre); None: the first
    # setpoint of a nominal run
    setpoint: float | None = None

    def spec(self, role: str, point: str, system) -> AttackSpec:
        """The attack spec a scenario at `point` on a `role` signal takes by default."""
        chosen = self.sensor if role == "sensor" else self.command
        if chosen is None:
            roles = system.roles if system is not None else None
            signal = ("speed" if roles is None else roles.plant_outputs[0]) if role == "sensor" else \
                     ("pwm" if roles is None else roles.plant_inputs[0])
            chosen = AttackSpec(signal)
        if point == "masquerade" and chosen.signal in self.injection:
            return self.injection[chosen.signal]
        return chosen


def scenario_defaults(system) -> ScenarioDefaults:
    """The system's `[scenarios]` table, validated (every error names its key)."""
    if system is None:
        return ScenarioDefaults()
    top = TomlTable(system.path, system.scenarios, "scenarios.")

    def attack(table) -> AttackSpec:
        signal = table.get("signal", str)
        if signal not in system.signals:
            raise table.fail("signal", f"unknown signal {signal!r}")
        kind = table.get("kind", str, "relative")
        if kind not in ATTACK_KINDS:
            raise table.fail("kind", f"must be one of {', '.join(ATTACK_KINDS)}, got {kind!r}")
        out = AttackSpec(signal, kind, table.get("magnitude", float, 0.10))
        return out

    sensor = attack(top.table("sensor")) if "sensor" in top.data else None
    command = attack(top.table("command")) if "command" in top.data else None
    injection = {}
    if "injection" in top.data:
        inj = top.table("injection")
        for name in inj.data:
            spec = inj.table(name)
            injection[name] = AttackSpec(name, spec.get("kind", str), spec.get("magnitude", float))
            if injection[name].kind not in ATTACK_KINDS:
                raise spec.fail("kind", f"must be one of {', '.join(ATTACK_KINDS)}")
            spec.used.add("signal")
            spec.reject_unknown()
    load = top.get("load", float, DEFAULT_LOAD_TORQUE)
    ramp = top.get("load_ramp", float, 0.5)
    band = top.get("safe_band", float, None)
    if band is not None and not band > 0:
        raise top.fail("safe_band", "must be a positive distance from the output's centre")
    setpoint = top.get("setpoint", float, None)
    top.reject_unknown()
    return ScenarioDefaults(sensor, command, injection, load, ramp, band, setpoint)


def measured_signals(system: SystemDescription) -> list[str]:
    """The signals a plant or context loop generates, in the order they are generated: the
    plant outputs, then the context signals."""
    roles = system.roles
    return list(roles.plant_outputs) + [c for c in roles.context if c not in roles.plant_outputs]
