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


def test_the_lab_and_the_analysis_never_import_the_application_above_them():
    # wisar (the command line, the demo, the simulation) sits on top: study and analysis may not import it,
    # not even inside a function (the simulated participant reaches the runner through study.agent_registry)
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    offenders = []
    for package in ("study", "analysis"):
        for path in sorted((root / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
                offenders += [f"{path.relative_to(root)}: {n}" for n in names if n == "wisar" or n.startswith("wisar.")]
    assert offenders == []
