"""How the packages fit together: start-up cost of the command line."""

import subprocess
import sys

HEAVY = ("cv2", "pygame", "scipy", "numpy", "pandas", "statsmodels", "matplotlib", "sounddevice")


def test_wisar_help_loads_no_heavy_library():
    # `wisar --help` builds every stage's parser; heavy libraries load only inside a command.
    code = ("import sys, contextlib, io\n"
            "from wisar.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
            "    try:\n"
            "        main(['--help'])\n"
            "    except SystemExit:\n"
            "        pass\n"
            "assert 'calibrate' in out.getvalue() and 'analyze' in out.getvalue()\n"
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""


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


def _imported_packages(package: str) -> dict[str, set[str]]:
    """For each module of ``package`` (path relative to the repository), the top-level names it imports."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
        out[str(path.relative_to(root))] = names
    return out


def test_the_shared_layer_and_stage_1_import_nothing_above_them():
    # wisar_common imports nothing of ours; stimuli imports only wisar_common (at module top or in a function)
    ours = {"wisar_common", "stimuli", "study", "analysis", "wisar"}
    for package, allowed in (("wisar_common", {"wisar_common"}), ("stimuli", {"wisar_common", "stimuli"})):
        modules = _imported_packages(package)
        assert len(modules) >= 5
        above = {m: sorted((names & ours) - allowed) for m, names in modules.items() if (names & ours) - allowed}
        assert above == {}, f"{package} imports packages above it"


def test_the_lab_and_the_analysis_never_import_the_application_above_them():
    # wisar (the command line, the demo, the simulation) sits on top: study and analysis may not import it,
    # not even inside a function (the simulated participant reaches the runner through study.agent_registry)
    for package in ("study", "analysis"):
        modules = _imported_packages(package)
        assert len(modules) >= 5
        above = sorted(m for m, names in modules.items() if "wisar" in names)
        assert above == [], f"{package} imports the application package wisar"
