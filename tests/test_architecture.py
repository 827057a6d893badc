"""The house rules: the import layers hold (and the check catches a break), no import
cycles, a docstring on every public class, and `teleop --help` stays light."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = (
    "teleop_core",
    "teleop_hardware",
    "sim",
    "teleop_spot",
    "teleop_cameras",
    "ik",
    "pedal",
    "sgraph_link",
    "teleop_webrtc",
    "teleop_server",
    "teleop_clients",
    "teleop_rehearsals",
    "teleop_benchmarks",
    "teleop_recording",
    "teleop_netlab",
    "teleop_ros2",
    "teleop_fleet",
    "teleop_dds",
    "teleop_control",
)
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint_imports(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", str(root / "pyproject.toml"), "--no-cache"],
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )


def _copy_tree(dest: Path) -> None:
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__", "assets", "*.png"))


def test_the_import_layers_hold():
    out = _lint_imports(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 kept, 0 broken" in out.stdout


@pytest.mark.parametrize(
    "lower, higher",
    [
        ("teleop_core/stats.py", "teleop_server.config"),
        ("teleop_hardware/robot.py", "sim.lab"),
        ("sim/lab.py", "teleop_server.messages"),
        ("teleop_server/app.py", "teleop_rehearsals.mission"),
        ("teleop_clients/python_client.py", "teleop_server.config"),
        ("teleop_webrtc/ice.py", "teleop_server.config"),
        ("teleop_server/app.py", "teleop_clients.python_client"),
    ],
)
def test_an_upward_import_breaks_the_contract(tmp_path, lower, higher):
    _copy_tree(tmp_path)
    module = tmp_path / lower
    module.write_text(module.read_text() + f"\nimport {higher}  # noqa\n")
    out = _lint_imports(tmp_path)
    assert out.returncode != 0
    assert f"{lower[:-3].replace('/', '.')} -> {higher}" in out.stdout


def _module_graph() -> nx.DiGraph:
    """Module -> module imports at run time (type-checking imports left out), from the source."""
    modules = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            modules[name] = path
    g = nx.DiGraph()
    for name, path in modules.items():
        g.add_node(name)
        tree = ast.parse(path.read_text())
        typing_only = {
            id(n)
            for block in ast.walk(tree)
            if isinstance(block, ast.If) and ast.unparse(block.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")
            for stmt in block.body
            for n in ast.walk(stmt)
        }
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                if t in modules and t != name and not modules[name].name == "__init__.py":
                    g.add_edge(name, t)
                    break
    return g


def test_no_module_imports_itself_through_others():
    cycles = list(nx.simple_cycles(_module_graph()))
    assert cycles == []


def test_the_cycle_check_finds_a_cycle():
    g = _module_graph()
    g.add_edge("teleop_server.config", "teleop_server.runtime")
    assert list(nx.simple_cycles(g))


def _public_classes_without_docstring() -> list[str]:
    missing = []
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            for node in ast.parse(path.read_text()).body:
                if isinstance(node, ast.ClassDef) and not node.name.startswith("_") and not ast.get_docstring(node):
                    missing.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}")
    return missing


def test_every_public_class_says_why_it_exists():
    assert _public_classes_without_docstring() == []


HEAVY = (
    "mujoco",
    "placo",
    "pinocchio",
    "ruckig",
    "aiortc",
    "av",
    "cv2",
    "fastapi",
    "matplotlib",
    "networkx",
    "bosdyn",
    "grpc",
)


def test_teleop_help_loads_no_solver_simulator_or_webrtc():
    code = (
        "import sys, contextlib, io\n"
        "from teleop_server.cli import build_parser\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n        build_parser().parse_args(['--help'])\n    except SystemExit:\n        pass\n"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


MOST_FILE_LINES = 600
MOST_FUNCTION_LINES = 80
#: The rooms the design names keep their names; every other room carries the project's prefix,
#: so that nothing installed beside it can shadow it or be shadowed.
DESIGN_ROOMS = {"teleop_server", "webxr_client", "ik", "pedal", "sgraph_link", "sim", "tests"}


def long_functions(source: str, most: int = MOST_FUNCTION_LINES) -> list[tuple[str, int]]:
    """Every function (nested ones included, each counted whole) longer than `most` lines."""
    return [
        (node.name, node.end_lineno - node.lineno + 1)
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno - node.lineno + 1 > most
    ]


def _sources() -> list[Path]:
    return [path for pkg in PACKAGES for path in (ROOT / pkg).rglob("*.py")]


def test_no_source_file_is_over_600_lines():
    long = {str(p.relative_to(ROOT)): n for p in _sources() if (n := len(p.read_text().splitlines())) > MOST_FILE_LINES}
    assert long == {}


def test_no_function_is_over_80_lines():
    long = {str(p.relative_to(ROOT)): found for p in _sources() if (found := long_functions(p.read_text()))}
    assert long == {}


def test_the_length_check_sees_a_long_function_and_a_nested_one():
    body = "\n".join(f"    x{i} = {i}" for i in range(MOST_FUNCTION_LINES))
    assert long_functions(f"def f():\n{body}\n") == [("f", MOST_FUNCTION_LINES + 1)]
    nested = "def outer():\n    def inner():\n" + body.replace("    ", "        ") + "\n    return inner\n"
    assert [name for name, _ in long_functions(nested)] == ["outer", "inner"]
    assert long_functions("def g():\n    return 1\n") == []


def test_every_installed_room_has_a_name_of_its_own():
    rooms = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert sorted(r for r in rooms - DESIGN_ROOMS if not r.startswith("teleop_")) == []
    assert set(PACKAGES) == rooms - {"tests"}
