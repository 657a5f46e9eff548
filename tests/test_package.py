"""`pip install .` (not editable) gives a working idtool: the wheel is built, installed away from
the checkout, and run from an empty directory, where nothing of the source tree can stand in."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_wheel_installs_and_runs_a_stage_from_an_empty_directory(tmp_path):
    wheels, site, work = tmp_path / "wheels", tmp_path / "site", tmp_path / "empty"
    work.mkdir()
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels),
                    str(REPO)], check=True, capture_output=True, text=True)
    wheel = next(wheels.glob("idtool-*.whl"))
    # installed without its dependencies (this environment has them) and without -e
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, text=True)
    env = dict(os.environ, PYTHONPATH=str(site))
    idtool = site / "bin" / "idtool"

    def run(*argv: str, cwd: Path = work) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(idtool), *argv], cwd=cwd, env=env, capture_output=True, text=True)

    where = subprocess.run([sys.executable, "-c", "import toolchain; print(toolchain.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert Path(where).is_relative_to(site), where
    assert run("--help").returncode == 0
    sim = run("simulate", "--scenario", "S2", "--duration", "2", "-o", "s2.log")
    assert sim.returncode == 0, sim.stderr
    decoded = run("decode", "s2.log", "-o", "s2.csv")
    assert decoded.returncode == 0, decoded.stderr
    assert (work / "s2.csv").read_text().startswith("t,")
    # the committed artifacts name their logs relative to the checkout; the templates come from the wheel
    codegen = run("codegen", "--target", "host", "-o", str(work / "c"), cwd=REPO)
    assert codegen.returncode == 0, codegen.stderr
    def body(path: Path) -> bytes:  # past the banner, which names the inputs' paths
        return path.read_bytes().split(b"\n", 1)[1]

    assert body(work / "c" / "ids.c") == body(REPO / "generated" / "avr" / "ids.c")


def _imports_of_the_package() -> tuple[dict[str, set[str]], list[str]]:
    """toolchain's modules -> the toolchain modules they import at their top level, and the
    imports made anywhere else (inside a function or a class), but of LAZY_IMPORTS."""
    import ast

    package = REPO / "toolchain"
    modules = {}
    for path in package.rglob("*.py"):
        name = ".".join(path.relative_to(REPO).with_suffix("").parts)
        modules[name.removesuffix(".__init__")] = path
    graph: dict[str, set[str]] = {m: set() for m in modules}
    hidden = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        parent = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        top = set()  # imports the module runs as it loads: in its body or a try or if of it, not a function's
        typing_only = set()  # under `if TYPE_CHECKING:`: for annotations, never run
        blocks = [(node, False) for node in tree.body]
        while blocks:
            node, typing = blocks.pop()
            (typing_only if typing else top).add(id(node))
            if isinstance(node, ast.If):
                typing = typing or (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING")
            if isinstance(node, (ast.If, ast.Try)):
                blocks += [(child, typing) for part in (node.body, node.orelse, getattr(node, "finalbody", []),
                                                        *[h.body for h in getattr(node, "handlers", [])])
                           for child in part]
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = parent.split(".")[:len(parent.split(".")) - node.level + 1]
                    base = ".".join(parts + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                targets = [a.name for a in node.names]
            if id(node) in typing_only:
                continue
            if id(node) not in top and not all(t.split(".")[0] in LAZY_IMPORTS for t in targets) and (
                    name, targets) != ENTRY_IMPORT:
                hidden.append(f"{name}:{node.lineno} imports {', '.join(targets)}")
            for target in (t for t in targets if t in modules and t != name):
                if id(node) in top:
                    graph[name].add(target)
    return graph, hidden


# the only imports allowed inside a function: heavy libraries pulled in on use, so that every
# idtool command does not pay for them (python-control brings matplotlib.pyplot: 0.4 s; scipy.signal
# 1.5 s, cvxpy 0.5 s and jinja2, which detect and check do not need)
LAZY_IMPORTS = {"control", "cvxpy", "matplotlib", "scipy", "jinja2"}
# and the console script's import of the CLI, which it makes once its signal handling is in place
ENTRY_IMPORT = ("toolchain.entry", ["toolchain.cli"])


def test_dependencies_point_one_way_with_no_cycle_and_no_import_hidden_in_a_function():
    graph, hidden = _imports_of_the_package()
    assert not hidden, hidden
    done, on_path = set(), []

    def visit(module: str) -> None:
        if module in on_path:
            raise AssertionError("import cycle: " + " -> ".join(on_path[on_path.index(module):] + [module]))
        if module in done:
            return
        on_path.append(module)
        for target in sorted(graph[module]):
            visit(target)
        on_path.pop()
        done.add(module)

    for module in sorted(graph):
        visit(module)
    # the library never reaches the CLI, and only the stages that simulate reach the simulator
    library = [m for m in graph if not m.startswith(("toolchain.cli", "toolchain.commands", "toolchain.__main__"))]
    assert not [m for m in library if any(t.startswith(("toolchain.cli", "toolchain.commands")) for t in graph[m])]
    simulating = {"toolchain.calibrate.trials", "toolchain.localize.campaign", "toolchain.localize.montecarlo",
                  "toolchain.codegen.measure", "toolchain.report", "toolchain.stages", "toolchain.sim.reference",
                  "toolchain.stealth_check",
                  # the timing residuals of a system whose logs hold no frames, the localization's
                  # timing column and the red team's tactics run on the event testbed
                  "toolchain.calibrate.timing", "toolchain.localize.timing", "toolchain.redteam"}
    # (sim.scenarios is Table I's scenarios and the attack points a topology has: data, no simulation)
    reach = {m for m in library if not m.startswith("toolchain.sim") and
             any(t.startswith("toolchain.sim") and t != "toolchain.sim.scenarios" for t in graph[m])}
    assert reach <= simulating, reach - simulating


def test_every_public_function_and_class_of_the_library_says_what_it_is():
    """Each public function, class and method of the library has a docstring (the CLI's
    subcommand modules are argument parsing and printing)."""
    import ast

    missing = []
    for path in sorted((REPO / "toolchain").rglob("*.py")):
        rel = path.relative_to(REPO)
        if {"commands", "c_harness"} & set(rel.parts) or rel.name in ("cli.py", "__main__.py"):
            continue
        for node in ast.parse(path.read_text()).body:
            public = [node] if isinstance(node, (ast.FunctionDef, ast.ClassDef)) else []
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                public += [m for m in node.body if isinstance(m, ast.FunctionDef)
                           and not (len(m.body) == 1 and isinstance(m.body[0], ast.Expr)
                                    and getattr(m.body[0].value, "value", None) is Ellipsis)]  # a Protocol's stub
            missing += [f"{rel}:{n.lineno} {n.name}" for n in public
                        if not n.name.startswith("_") and ast.get_docstring(n) is None]
    assert not missing, missing


def test_python_can_and_cantools_are_imported_through_one_module():
    """toolchain.pycan imports them with python-can's MF4 support (asammdf, 0.5 s) held back; a
    module importing either directly, first, would load it on every command."""
    import ast

    direct = []
    for path in sorted((REPO / "toolchain").rglob("*.py")):
        if path.name == "pycan.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            direct += [f"{path.relative_to(REPO)}:{node.lineno} {n}" for n in names if n.split(".")[0] in ("can", "cantools")]
    assert not direct, direct


def test_no_module_imports_a_private_name_of_another():
    """A name with a leading underscore is its module's own: another module that needs it, a test
    or a bench included, needs a public name for it."""
    import ast

    private = []
    for path in sorted([*(REPO / "toolchain").rglob("*.py"), *(REPO / "tests").glob("*.py"), *(REPO / "bench").glob("*.py")]):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("toolchain")):
                private += [f"{path.relative_to(REPO)}:{node.lineno} {a.name}" for a in node.names
                            if a.name.startswith("_") and not a.name.startswith("__")]
    assert not private, private


# the library functions that still take more than 8 parameters, each with its count: this list
# only shrinks (options travel as keyword-built dataclasses: CalibrateOptions, LocalizeOptions,
# IdentifyOptions, Campaign)
WIDE_FUNCTIONS = {"calibrate.search._calibrate_loop": 16, "calibrate.noise.als": 13, "calibrate.search._accepted_tuning": 11,
                  "calibrate.noise.innovation_mle": 11, "tamper.smallest_detected": 10, "detectors.scheduled._load_context": 9,
                  "calibrate.search._try_window": 9, "calibrate.search._controller_noise": 9}


def test_no_library_function_takes_more_than_8_parameters():
    import ast

    wide = {}
    for path in sorted((REPO / "toolchain").rglob("*.py")):
        module = ".".join(path.relative_to(REPO / "toolchain").with_suffix("").parts)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
                n -= bool(a.args and a.args[0].arg in ("self", "cls"))
                if n > 8:
                    wide[f"{module}.{node.name}"] = n
    grown = {name: n for name, n in wide.items() if n > WIDE_FUNCTIONS.get(name, 8)}
    assert not grown, grown
    assert set(wide) == set(WIDE_FUNCTIONS), set(WIDE_FUNCTIONS) - set(wide)  # one made narrower: drop it from the list
