"""How the packages fit together: the start-up cost of the command line, the layers, no import cycles."""

import ast
import functools
import subprocess
import sys
from pathlib import Path

HEAVY = ("cv2", "pygame", "scipy", "numpy", "pandas", "statsmodels", "matplotlib", "sounddevice")


def _heavy_loaded_after(code: str) -> list[str]:
    """The HEAVY libraries a new interpreter has loaded after running ``code`` (which may print lines first)."""
    code += f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    res = subprocess.run([sys.executable, "-c", "import sys\n" + code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return [m for m in res.stdout.splitlines()[-1].split(",") if m] if res.stdout.strip() else []


def test_wisar_help_loads_no_heavy_library():
    # `wisar --help` builds every stage's parser; heavy libraries load only inside a command.
    code = ("import sys, contextlib, io\n"
            "from wisar.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
            "    try:\n"
            "        main(['--help'])\n"
            "    except SystemExit:\n"
            "        pass\n"
            "assert 'calibrate' in out.getvalue() and 'analyze' in out.getvalue()\n")
    assert _heavy_loaded_after(code) == []


def test_every_command_help_loads_no_heavy_library():
    # the same for each sub-command's own --help (its parser is built the same way)
    code = ("import sys, contextlib, io\n"
            "from wisar.cli import build_parser\n"
            "p = build_parser()\n"
            "cmds = [a for a in p._subparsers._group_actions[0].choices]\n"
            "for c in cmds:\n"
            "    with contextlib.redirect_stdout(io.StringIO()):\n"
            "        try:\n"
            "            p.parse_args([c, '--help'])\n"
            "        except SystemExit:\n"
            "            pass\n"
            "print(len(cmds))\n"
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    n, loaded = (res.stdout.split("\n") + [""])[:2]
    assert int(n) >= 10
    assert loaded == ""


def test_wisar_live_and_its_window_load_no_pandas_scipy_or_matplotlib():
    # the field's live display starts on a laptop at the mount: a command with a refused input has run every
    # import of `wisar live` (they come first), and the window module is what it opens next
    code = ("import sys, contextlib, io\n"
            "from wisar.cli import main\n"
            "with contextlib.redirect_stderr(io.StringIO()) as err:\n"
            "    code = main(['live', '--visible', 'v.mp4', '--ir', 'i.mp4', '--calibration', 'missing.json'])\n"
            "assert code == 2 and 'missing.json' in err.getvalue(), err.getvalue()\n"
            "import study.live_window\n")
    assert _heavy_loaded_after(code) == ["cv2", "numpy"]


# ---------------------------------------------------------------- import graph

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("wisar_common", "stimuli", "study", "analysis", "wisar")


def _modules() -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package's __init__) for every module of our packages."""
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (never executed: annotations only)."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
            skip |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return skip


@functools.lru_cache(maxsize=None)
def _parsed(path: Path) -> ast.AST:
    """A module's syntax tree, parsed once per test run (both import graphs read it)."""
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


@functools.lru_cache(maxsize=2)
def _import_graph(annotations: bool = False) -> dict[str, frozenset[str]]:
    """Module -> the modules of ours it imports anywhere in it: at the top, in functions, in classes.

    With ``annotations`` the imports under ``if TYPE_CHECKING:`` count too. ``from a.b import c``
    counts as importing ``a.b.c`` when that is a module, else ``a.b``; a name that is not one of our
    modules resolves to its nearest enclosing one of ours.
    """
    mods = _modules()

    def ours(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for mod, (path, is_pkg) in mods.items():
        tree = _parsed(path)
        skip = set() if annotations else _type_checking_only(tree)
        deps = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                deps |= {ours(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from the module's package, one level up per extra dot
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[:len(base) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module
                for a in node.names:
                    full = f"{source}.{a.name}"
                    deps.add(full if full in mods else ours(source))
        graph[mod] = frozenset(d for d in deps if d is not None and d != mod)
    return graph


def import_graph(*, annotations: bool = False) -> dict[str, set[str]]:
    """A fresh copy of :func:`_import_graph` (parsed once per test run), free to change."""
    return {mod: set(deps) for mod, deps in _import_graph(annotations).items()}


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_no_import_cycles_among_our_modules_counting_imports_inside_functions():
    graph = import_graph()
    assert len(graph) > 50
    assert "study.session" in graph["study.run_cli"]  # imported inside the command's function: counted
    assert "study.session" not in graph["study.rig_check"]  # the rig check's defaults: study.composer
    assert import_cycles(graph) == []


def test_no_import_cycles_even_counting_imports_only_for_annotations():
    # an import under `if TYPE_CHECKING:` never runs, but a cycle through one is still two modules that
    # each need the other (stimuli.fusion.equations annotated with the tile accelerator's buffers did)
    graph = import_graph(annotations=True)
    assert "stimuli.ir_input" in graph["stimuli.fusion.pipeline"]  # its TYPE_CHECKING import is counted here
    assert "stimuli.ir_input" not in import_graph()["stimuli.fusion.pipeline"]
    assert import_cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle_through_a_function_level_import():
    # the cycle this test is for: the rig check in presentation.py imported session inside a function
    graph = import_graph()
    assert "study.presentation" in graph["study.session"]
    graph["study.presentation"] = graph["study.presentation"] | {"study.session"}
    cycles = import_cycles(graph)
    assert len(cycles) == 1 and {"study.presentation", "study.session"} <= set(cycles[0])
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


# ---------------------------------------------------------------- the layers

#: wisar_common (shared) < stimuli < study, analysis (side by side) < wisar (the application)
LAYER = {"wisar_common": 0, "stimuli": 1, "study": 2, "analysis": 2, "wisar": 3}


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a package in a higher layer, or of a sibling in the same layer."""
    wrong = []
    for module, deps in graph.items():
        here = module.split(".")[0]
        for dep in deps:
            there = dep.split(".")[0]
            if LAYER[there] > LAYER[here] or (LAYER[there] == LAYER[here] and there != here):
                wrong.append(f"{module} imports {dep}")
    return sorted(wrong)


def test_every_package_imports_only_the_layers_below_it_counting_imports_inside_functions():
    graph = import_graph()
    assert set(LAYER) == set(PACKAGES)
    assert {m.split(".")[0] for m in graph} == set(LAYER)
    assert layer_violations(graph) == []


def test_the_layer_check_catches_an_upward_and_a_sideways_import():
    graph = {"stimuli.video": {"study.session", "wisar_common.errors"},
             "analysis.scoring": {"study.formats", "stimuli.stimulus_set"},
             "study.agents": {"wisar.simulation.agent"},
             "wisar.demo": {"analysis.report", "study.session", "stimuli.video"}}
    assert layer_violations(graph) == ["analysis.scoring imports study.formats",
                                       "stimuli.video imports study.session",
                                       "study.agents imports wisar.simulation.agent"]


# ---------------------------------------------------------------- the window library

#: The modules that may import pygame, each with why: the lab's window, the annotation tool's window,
#: and `wisar live`'s window (its engine, stimuli/live, is pure numpy/OpenCV and tested without one).
PYGAME_MODULES = {"study.display": "the participant's window",
                  "study.annotate_window": "the annotation tool's window",
                  "study.live_window": "the live display's window (wisar live)"}


def test_only_the_window_modules_import_pygame():
    found = set()
    for mod, (path, _) in _modules().items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n == "pygame" or n.startswith("pygame.") for n in names):
                found.add(mod)
    assert found <= set(PYGAME_MODULES), sorted(found - set(PYGAME_MODULES))
    assert "study.display" in found
    # the other two windows take pygame from the participant's window's import_pygame (no pkg_resources)
    for mod in set(PYGAME_MODULES) - {"study.display"}:
        assert "import_pygame()" in _modules()[mod][0].read_text(encoding="utf-8"), mod
