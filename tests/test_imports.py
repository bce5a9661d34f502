"""Imports sit at the top of modules. The one lazy boundary is the CLI's entry module: it
imports a command's module only when that command runs, so ``import offbench.cli`` and
``offbench --help`` import no torch. Anywhere else an import inside a function says why
on its line (``# lazy: <why>``): an optional extra, or a boundary like it.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "offbench"
ENTRY = "offbench.cli"  # the console script's module (checked against pyproject below)


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _function_imports(path: Path) -> list[tuple[int, str, bool]]:
    """(line, text, of offbench?) for each import inside a function of ``path``."""
    source = path.read_text()
    lines = source.splitlines()
    found = {}
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                own = any(a.name.split(".")[0] == "offbench" for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                own = bool(node.level) or (node.module or "").split(".")[0] == "offbench"
            else:
                continue
            found[node.lineno] = (node.lineno, lines[node.lineno - 1].strip(), own)
    return sorted(found.values())


def _unexplained() -> dict[str, list[str]]:
    """Module -> its function-level imports of offbench modules with no ``# lazy:`` note."""
    out: dict[str, list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = _module_name(path)
        bare = [f"{path.relative_to(ROOT)}:{n}: {text}" for n, text, own in
                _function_imports(path) if own and "# lazy:" not in text]
        if bare and name != ENTRY:
            out[name] = bare
    return out


def test_the_entry_module_is_the_console_script():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["offbench"] == f"{ENTRY}:main"


def test_import_offbench_cli_imports_no_torch():
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c",
                           "import sys, offbench.cli; print('torch' in sys.modules)"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False", "torch imported by: " + " <- ".join(
        _importers("torch", proc.stderr))


def _importers(target: str, importtime: str) -> list[str]:
    """The chain of modules that imported ``target``, read off ``-X importtime``'s tree
    (children print before their parent, one indent level deeper)."""
    rows = [line.split("|")[-1] for line in importtime.splitlines() if line.count("|") == 2]
    chain, depth = [], None
    for row in rows:
        name, level = row.strip(), len(row) - len(row.lstrip())
        if depth is None and name == target:
            chain, depth = [name], level
        elif depth is not None and level < depth:
            chain.append(name)
            depth = level
    return chain


def test_help_lists_every_command_and_imports_none_of_them():
    code = ("import sys\nfrom offbench.cli import main\nsys.argv = ['offbench', '--help']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.startswith('offbench.cli.')))\n"
            "print('torch' in sys.modules)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    *help_lines, modules, torch = proc.stdout.strip().splitlines()
    assert modules == "['offbench.cli._common']" and torch == "False", proc.stdout
    from offbench.cli import _COMMANDS

    listed = {line.strip("│ ").split(" ")[0] for line in help_lines}
    assert set(_COMMANDS) <= listed, help_lines


def test_a_mistyped_command_still_gets_a_suggestion():
    # In a fresh process, where no command is built yet.
    proc = subprocess.run([sys.executable, "-m", "offbench.cli", "qeror"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and "Did you mean 'qerror'?" in proc.stderr, proc.stderr


def test_the_help_summaries_are_the_commands_own():
    import importlib

    import typer.main

    from offbench.cli import _COMMANDS, app

    for lazy in _COMMANDS.values():
        for module in lazy.modules:
            importlib.import_module(module)
    built = typer.main.get_group(app).commands
    assert set(built) == set(_COMMANDS)  # a command no entry names could never run
    for name, lazy in _COMMANDS.items():
        first = " ".join((built[name].help or "").split("\n\n")[0].split())
        assert lazy.summary == first, name


def test_imports_of_offbench_sit_at_the_top_of_modules():
    left = _unexplained()
    assert not left, "move these to the module's top, or say `# lazy: <why>`:\n" + "\n".join(
        line for bare in left.values() for line in bare)


def test_every_lazy_note_gives_a_reason():
    bare = [f"{path.relative_to(ROOT)}:{n}" for path in PACKAGE.rglob("*.py")
            for n, text, _ in _function_imports(path)
            if "# lazy:" in text and not text.split("# lazy:", 1)[1].strip()]
    assert not bare, bare
