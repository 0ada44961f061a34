"""What a stored result was made from: the commit, the command and the fingerprint of its inputs.

Every command that writes a stored result under ``benchmarks/results/`` calls :func:`record`
when it has written it (the ``windfarm-apc`` commands through ``tools/cli.py``, the benchmark
modules of this package from their ``main``). It writes a sidecar beside the result:
``<folder>/provenance.json`` for a folder, ``<name>.provenance.json`` for a file. The sidecar
names the commit checked out (and the inputs that differed from it, uncommitted), the command
that made the result (rerun by ``make results``) and the fingerprint of every input.

A result's inputs are declared in :mod:`windfarm_apc.tools.bench.registry`: the repository's
Python files its modules import, directly or not (found by importing them in a fresh
interpreter), and its data files. A Python file's fingerprint is its syntax tree without
comments, layout or docstrings (``ast.dump``), so reformatting, a comment or a docstring does
not count and a changed line of code does; any other file's is its bytes.
"""

from __future__ import annotations

import ast
import datetime
import hashlib
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from windfarm_apc.tools.bench.registry import COMMON_DATA, NOT_COMMON, RESULTS, Result

REPO_ROOT = Path(__file__).resolve().parents[3]
RESULTS_DIR = REPO_ROOT / "benchmarks" / "results"
SIDECAR = "provenance.json"
# the bookkeeping every benchmark module imports, not what it measures
BOOKKEEPING = (
    "windfarm_apc/tools/bench/__init__.py",
    "windfarm_apc/tools/bench/provenance.py",
    "windfarm_apc/tools/bench/registry.py",
)

_IMPORTS = """
import importlib, json, sys
from pathlib import Path
root = Path(sys.argv[1]).resolve()
sys.path.insert(0, str(root))
for name in sys.argv[2:]:
    importlib.import_module(name)
files = set()
for module in list(sys.modules.values()):
    path = getattr(module, "__file__", None)
    if path:
        path = Path(path).resolve()
        if root in path.parents and ".venv" not in path.parts:
            files.add(str(path.relative_to(root)))
print(json.dumps(sorted(files)))
"""


def git(*args: str, root: Path = REPO_ROOT) -> str:
    return subprocess.run(
        ["git", *args], cwd=root, capture_output=True, text=True, check=True, timeout=60
    ).stdout


def imported_files(modules: Sequence[str]) -> list[str]:
    """The repository's files a fresh interpreter loads to import ``modules``."""
    done = subprocess.run(
        [sys.executable, "-c", _IMPORTS, str(REPO_ROOT), *modules],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    if done.returncode != 0:
        raise RuntimeError(f"importing {list(modules)} failed:\n{done.stderr.strip()}")
    return json.loads(done.stdout)


def data_files(folders: Sequence[str], leave_out: tuple[str, ...] = ()) -> list[str]:
    """The tracked files of ``folders`` but pictures and prose (and those under ``leave_out``)."""
    if not folders:
        return []
    listed = git("ls-files", "--", *folders).split()
    return [
        path
        for path in listed
        if not path.endswith((".png", ".md")) and not path.startswith(leave_out)
    ]


def inputs(result: str) -> list[str]:
    """Every input file of a declared result, relative to the repository."""
    declared = RESULTS[result]
    return sorted(
        (set(imported_files(declared.modules)) - set(BOOKKEEPING))
        | set(data_files(declared.data))
        | set(data_files(COMMON_DATA, NOT_COMMON))
    )


def _without_docstrings(tree: ast.AST) -> ast.AST:
    """The tree with the docstrings of its module, classes and functions left out: prose."""
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return tree


def fingerprint(path: str, text: bytes | None) -> str:
    """``absent``, or a hash of the code (Python: its syntax tree) or the bytes."""
    if text is None:
        return "absent"
    if path.endswith(".py"):
        try:
            text = ast.dump(_without_docstrings(ast.parse(text))).encode()
        except SyntaxError:
            pass
    return hashlib.sha256(text).hexdigest()[:16]


def read(path: str, root: Path = REPO_ROOT) -> bytes | None:
    file = root / path
    return file.read_bytes() if file.is_file() else None


def fingerprints(paths: Sequence[str], root: Path = REPO_ROOT) -> dict[str, str]:
    return {path: fingerprint(path, read(path, root)) for path in paths}


def combined(prints: dict[str, str]) -> str:
    """One fingerprint of all the inputs: a hash of the sorted (path, fingerprint) pairs."""
    text = "\n".join(f"{path} {value}" for path, value in sorted(prints.items()))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def declared_result(path: Path, root: Path = REPO_ROOT) -> str | None:
    """The declared result ``path`` is (or lies inside), or None."""
    try:
        relative = path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return None
    for name in RESULTS:
        if relative == name or relative.startswith(name + "/"):
            return name
    return None


def sidecar_of(path: Path) -> Path:
    """Where the provenance of the result written at ``path`` goes."""
    if path.suffix == ".json" and not path.is_dir():
        return path.with_name(f"{path.stem}.{SIDECAR}")
    return path / SIDECAR


def sidecars(result: str, root: Path = REPO_ROOT) -> list[Path]:
    """Every provenance sidecar of a declared result (a folder may hold one per command)."""
    path = root / result
    if path.is_dir():
        return sorted(path.rglob(SIDECAR))
    side = sidecar_of(path)
    return [side] if side.is_file() else []


def _relative(argument: str, root: Path) -> str:
    """A path argument inside the repository, written relative to it (the rerun's cwd)."""
    if not argument.startswith("/"):
        return argument
    try:
        return Path(argument).resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return argument


def record(
    out: Path, command: Sequence[str], root: Path = REPO_ROOT, result: str | None = None
) -> Path | None:
    """Write the provenance of the result just written at ``out`` made by ``command`` (argv,
    ``windfarm-apc ...`` or ``python -m ...``), if ``out`` is a declared result in a git
    checkout; returns the sidecar written, or None."""
    out = Path(out)
    result = result or declared_result(out, root)
    if result is None or not (root / ".git").exists():
        return None
    files = inputs(result)
    prints = fingerprints(files, root)
    commit = git("rev-parse", "HEAD", root=root).strip()
    uncommitted = sorted(
        line[3:]
        for line in git("status", "--porcelain", "--", *files, root=root).splitlines()
        if line[3:] in prints
    )
    side = sidecar_of(out)
    side.parent.mkdir(parents=True, exist_ok=True)
    entry = {
        "result": result,
        "written": _relative(str(out), root),
        "command": [_relative(a, root) for a in command],
        "commit": commit,
        "uncommitted_inputs": uncommitted,
        "made_at_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "fingerprint": combined(prints),
        "inputs": prints,
    }
    side.write_text(json.dumps(entry, indent=1) + "\n")
    return side


def check(result: str, root: Path = REPO_ROOT) -> dict:
    """Whether a declared result is fresh: each of its sidecars' recorded fingerprints against
    the inputs now; a result without a sidecar (made before they existed) against its inputs at
    the last commit that wrote it (``git log``)."""
    files = inputs(result)
    now = fingerprints(files, root)
    found = sidecars(result, root)
    if found:
        changed: set[str] = set()
        made = []
        for side in found:
            entry = json.loads(side.read_text())
            recorded = entry.get("inputs", {})
            changed |= {p for p in files if recorded.get(p) != now[p]}
            made.append((entry.get("made_at_utc", ""), entry.get("commit", "")))
        day, commit = min(made)
        return _entry(result, commit, day[:10], files, sorted(changed), "provenance")
    made_at = git("log", "-1", "--format=%H %cs", "--", result, root=root).split()
    if not made_at:
        return {"result": result, "state": "not made", "changed": [], "source": "none"}
    commit, day = made_at
    then = {p: fingerprint(p, _at(commit, p, root)) for p in files}
    changed_files = [p for p in files if then[p] != now[p]]
    return _entry(result, commit, day, files, changed_files, "git log")


def _entry(result, commit, day, files, changed, source) -> dict:
    return {
        "result": result,
        "made_at": commit[:10],
        "made_on": day,
        "inputs": len(files),
        "state": "stale" if changed else "fresh",
        "changed": changed,
        "source": source,
    }


def _at(commit: str, path: str, root: Path) -> bytes | None:
    done = subprocess.run(
        ["git", "show", f"{commit}:{path}"], cwd=root, capture_output=True, timeout=60
    )
    return done.stdout if done.returncode == 0 else None


def made_by(result: str, root: Path = REPO_ROOT) -> list[list[str]]:
    """The commands that made a result as stored: those its sidecars recorded, else the
    declared ones."""
    found = [json.loads(side.read_text())["command"] for side in sidecars(result, root)]
    return found or [list(c) for c in RESULTS[result].commands]


def commands(result: str, root: Path = REPO_ROOT) -> list[list[str]]:
    """The commands that remake a result: the declared ones (the registry is where a change of
    the command is made), else those its sidecars recorded."""
    declared = [list(c) for c in RESULTS[result].commands]
    return declared or [json.loads(side.read_text())["command"] for side in sidecars(result, root)]


def bench_command(name: str, argv: Sequence[str] | None = None) -> list[str]:
    """The command that runs benchmark module ``name`` of this package with ``argv`` (by default
    this process's arguments)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    return ["python", "-m", f"windfarm_apc.tools.bench.{name}", *argv]


def runnable(command: Sequence[str]) -> list[str]:
    """A recorded command as this interpreter runs it."""
    head, *rest = command
    if head == "windfarm-apc":
        return [sys.executable, "-m", "windfarm_apc.tools.cli", *rest]
    if head in ("python", "python3") or head.endswith("/python"):
        return [sys.executable, *rest]
    return list(command)


__all__ = [
    "Result",
    "bench_command",
    "check",
    "commands",
    "made_by",
    "fingerprint",
    "inputs",
    "record",
    "runnable",
]
