"""The package's shape: imports flow one way, the data is packaged, a wheel install runs from anywhere."""
import ast
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# floors, lowest first: a module may import its own floor or lower ones, never a higher one
FLOORS = [
    ("controllers",),
    ("twin.params", "twin.units", "twin.progress", "twin.resources", "twin.version", "twin.outputs"),
    ("twin.plant",),
    ("twin.hardware",),
    ("twin.sim", "twin.viz.plots"),  # matplotlib figures of a run: RunResult.plot() draws them
    ("twin.studies", "twin.experiments", "twin.viz"),  # the experiments use the studies' tools; calibration uses them
    ("twin.report", "twin.interop"),  # the report runs the catalog; interop: the twin for other tools (FMU, python-control)
    ("twin.cli", "twin.cli_types", "twin.commands", "twin.__main__", "twin.sweep", "twin"),
]


def _floor(module: str) -> int:
    best = None
    for level, prefixes in enumerate(FLOORS):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[1]:
                    best = (level, len(prefix))
    assert best is not None, f"{module} is on no floor of this test; add it"
    return best[0]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, modules=frozenset()) -> set[str]:
    """Every module imported anywhere in the file (function-level imports included).

    ``from a import b`` counts as importing ``a.b`` when that is a module of ``modules``, else ``a``.
    """
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                names.add(sub if sub in modules else node.module)
    return names


def _graph() -> dict[str, set[str]]:
    files = [p for d in ("twin", "controllers") for p in (ROOT / d).rglob("*.py")]
    modules = {_module_name(p): p for p in files}
    return {name: {m for m in _imports(path, frozenset(modules)) if m in modules and m != name}
            for name, path in modules.items()}


def test_no_import_cycle_and_no_upward_import():
    graph = _graph()
    upward = [f"{a} -> {b}" for a, deps in graph.items() for b in deps if _floor(b) > _floor(a)]
    assert not upward, "upward imports: " + ", ".join(sorted(upward))
    state: dict[str, int] = {}

    def visit(node, stack):
        state[node] = 1
        for dep in graph[node]:
            if state.get(dep) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(dep):] + [dep]))
            if dep not in state:
                visit(dep, stack + [dep])
        state[node] = 2

    for node in graph:
        if node not in state:
            visit(node, [node])


def test_every_listed_experiment_has_its_own_module_and_the_readme_lists_them():
    """One experiment = one module named after it; README's command line names every listed experiment."""
    from twin.experiments.catalog import catalog, listed
    experiments = catalog()
    readme = (ROOT / "README.md").read_text()
    for name in listed():
        module = experiments[name].run.__module__
        assert module == "twin.experiments." + name.replace("-", "_"), (name, module)
        assert name in readme, f"README does not mention the experiment {name}"


def test_controllers_import_neither_twin_nor_mujoco():
    for path in (ROOT / "controllers").rglob("*.py"):
        bad = {m for m in _imports(path) if m.split(".")[0] in ("twin", "mujoco", "rerun")}
        assert not bad, f"{path.name} imports {bad}"


def test_every_in_repo_reference_resolves():
    """No tracked file points outside the repository; every docs/design.md heading cited exists."""
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    headings = {line.lstrip("#").strip().split(" ")[0] for line in (ROOT / "docs/design.md").read_text().splitlines()
                if line.startswith("### D")}
    for name in tracked:
        path = ROOT / name
        if path.suffix in (".stl",) or not path.is_file():
            continue
        text = path.read_text(errors="replace")
        outside = [w for w in ("../" + "shared", "shared" + "/reference", "DESIGN" + ".md item") if w in text]
        assert not outside, f"{name} refers outside the repository: {outside}"
        for cited in set(__import__("re").findall(r"docs/design\.md, (D\d+)", text)):
            assert cited in headings, f"{name} cites docs/design.md {cited}, which has no heading"


@pytest.mark.slow
def test_wheel_installs_and_runs_from_another_folder(tmp_path):
    """pip wheel . ; pip install the wheel into a fresh venv; run from an unrelated folder."""
    wheels = tmp_path / "dist"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", str(ROOT),
                            "-w", str(wheels)], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr[-2000:]
    wheel = next(wheels.glob("stage_twin-*.whl"))
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False, system_site_packages=False).create(env_dir)
    py = env_dir / "bin" / "python"
    # the dependencies come from this test's own environment (no network); the wheel itself is installed
    site = subprocess.run([sys.executable, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True).stdout.strip()
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True).stdout.strip()
    Path(purelib, "deps.pth").write_text(site + "\n")
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                              "--no-index", str(wheel)], capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr[-2000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    twin_exe = env_dir / "bin" / "twin"
    where = subprocess.run([str(py), "-c", "import twin, twin.resources as r; print(twin.__file__); "
                            "print(r.model_path())"], cwd=elsewhere, capture_output=True, text=True, env=env)
    assert where.returncode == 0, where.stderr
    assert str(env_dir) in where.stdout and str(ROOT) not in where.stdout, where.stdout
    version = subprocess.run([str(twin_exe), "--version"], cwd=elsewhere, capture_output=True, text=True, env=env)
    assert version.stdout.strip().startswith("twin "), version.stdout
    run = subprocess.run([str(twin_exe), "run", "sine", "--duration", "2s", "--json", "--quiet"], cwd=elsewhere,
                         capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    if shutil.which("cc") or shutil.which("gcc"):  # the C callbacks' sources are in the wheel and compile
        assert "RuntimeWarning" not in run.stderr, run.stderr
    import json
    assert json.loads(run.stdout)["rmse_m"] < 1e-6
    rep = subprocess.run([str(twin_exe), "reproduce", "--quick", "--out", "X", "--quiet"], cwd=elsewhere,
                         capture_output=True, text=True, env=env, timeout=600)
    assert rep.returncode == 0, rep.stderr
    results = json.loads((elsewhere / "X" / "results.json").read_text())
    assert results["provenance"]["version"] == version.stdout.split()[1]
    assert results["provenance"]["commit"] is None  # an installed wheel is no checkout


def _decisions(node: ast.AST) -> int:
    """Decision points of a function: if/elif, loops, except clauses, ternaries, comprehension clauses and each
    extra operand of and/or."""
    count = 0
    for sub in ast.walk(node):
        if isinstance(sub, (ast.If, ast.For, ast.While, ast.ExceptHandler, ast.IfExp, ast.comprehension)):
            count += 1
        elif isinstance(sub, ast.BoolOp):
            count += len(sub.values) - 1
    return count


def test_no_function_is_over_80_lines_or_25_decisions():
    """One job per function (issue 23's bar: 80 lines, ~20 branches; comprehension clauses count here too)."""
    long = []
    for d in ("twin", "controllers", "benchmarks"):
        for path in (ROOT / d).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > 80 or _decisions(node) > 25:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines, "
                                    f"{_decisions(node)} decisions)")
    assert not long, "split these: " + "; ".join(long)
