"""The layout's rules: the layers import one way, no module imports itself round a circle, and what
``pip install`` puts into site-packages is the library plus the ``p2t`` namespace."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# folder -> installed package name, in layer order: each may import only the layers before it
LAYERS = {"p2t_torch": "p2t_torch", "envs": "p2t.envs", "models": "p2t.models", "train": "p2t.train",
          "experiments": "p2t.experiments"}
ALLOWED = {"p2t_torch": set(), "p2t.envs": {"p2t_torch"}, "p2t.models": {"p2t_torch"},
           "p2t.train": {"p2t_torch", "p2t.envs", "p2t.models"},
           "p2t.experiments": {"p2t_torch", "p2t.envs", "p2t.models", "p2t.train"}}


def _modules() -> dict[str, Path]:
    """``module name -> file`` of every module of the five layers (package ``__init__`` by its package's name)."""
    found = {}
    for folder, package in LAYERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join([package, *parts])] = path
    return found


def _imports(path: Path, module: str, known: set[str]) -> set[str]:
    """The project modules ``path`` imports anywhere in it (in functions too), resolved to known modules."""
    targets = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{alias.name}" for alias in node.names] + [node.module]
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                targets.add(name)
    return targets


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, name, set(modules)) for name, path in modules.items()}


def _layer(module: str) -> str:
    return next(layer for layer in sorted(ALLOWED, key=len, reverse=True) if module.startswith(layer))


def test_no_import_circles():
    graph = _graph()
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(node: str) -> None:  # Tarjan's strongly connected components
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for node in graph:
        if node not in index:
            visit(node)
    assert circles == []


def test_the_cycle_check_can_fail(tmp_path):
    """The circle detector sees a circle through a function-level import."""
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("import p2t_torch.b\n")
    b.write_text("def f():\n    from p2t_torch.a import x\n")
    known = {"p2t_torch.a", "p2t_torch.b"}
    assert _imports(a, "p2t_torch.a", known) == {"p2t_torch.b"}
    assert _imports(b, "p2t_torch.b", known) == {"p2t_torch.a"}


def test_layers_import_one_way():
    wrong = [(module, target) for module, targets in _graph().items() for target in targets
             if _layer(target) != _layer(module) and _layer(target) not in ALLOWED[_layer(module)]]
    assert wrong == []


def test_every_package_folder_is_installed():
    """pyproject's explicit package list holds every folder with an ``__init__.py`` (and no generic top name)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    folders = {name for name, path in _modules().items() if path.name == "__init__.py"}
    assert folders == listed
    assert not {name.split(".")[0] for name in listed} & {"envs", "models", "train", "experiments"}
    assert config["package-dir"] == {package: folder for folder, package in LAYERS.items() if folder != "p2t_torch"}


def _loaded_after(statement: str, banned: list[str]) -> list[str]:
    script = (f"import sys, pkgutil, importlib\n{statement}\n"
              f"print(','.join(sorted(m for m in {banned!r} if m in sys.modules)))")
    result = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, text=True, cwd="/")
    return [name for name in result.stdout.strip().split(",") if name]


def test_the_core_imports_only_torch_numpy_scipy_cvxpy():
    every_module = ("import p2t_torch\n"
                    "for info in pkgutil.walk_packages(p2t_torch.__path__, 'p2t_torch.'):\n"
                    "    importlib.import_module(info.name)")
    assert _loaded_after(every_module, ["dm_control", "mujoco", "pytorch_lightning", "lightning", "cv2",
                                        "torchvision", "p2t.envs", "p2t.models", "p2t.train"]) == []


def test_models_never_import_envs_or_train():
    every_module = ("import p2t.models\n"
                    "for info in pkgutil.walk_packages(p2t.models.__path__, 'p2t.models.'):\n"
                    "    importlib.import_module(info.name)")
    assert _loaded_after(every_module, ["p2t.envs", "p2t.train", "dm_control", "mujoco", "cv2",
                                        "pytorch_lightning"]) == []


def test_dm_control_first_is_a_clear_error_not_a_segfault():
    script = "import dm_control.suite\nimport p2t.envs\n"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd="/",
                          env={"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 1
    assert "import p2t.envs (or torch._dynamo) before dm_control" in done.stderr


def test_an_install_puts_no_generic_top_level_name_into_site_packages(tmp_path):
    """``pip install .`` (here into a target folder, from this checkout) gives ``p2t_torch`` and the ``p2t``
    namespace only, with the presets; the installed command line runs from there."""
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(ROOT)], check=True, capture_output=True, cwd=tmp_path)
    top = {path.name for path in site.iterdir() if not path.name.endswith(".dist-info") and path.name != "bin"}
    assert top == {"p2t", "p2t_torch"}
    assert {path.name for path in (site / "p2t").iterdir()} >= {"envs", "models", "train", "experiments"}
    assert (site / "p2t" / "experiments" / "presets" / "sweep" / "main.yaml").is_file()
    script = "import p2t.experiments.cli as cli; print(cli.__file__)"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
                          env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}, check=True)
    assert done.stdout.strip().startswith(str(site))


def test_no_file_speaks_of_issues_or_sessions():
    """History lives in git: the docs and the code name no issue or session."""
    issue, session = "issue", "session"  # spelled apart, so that this detector is not itself a match
    pattern = re.compile(rf"\b({issue}s?|{session}s?) ?#?\d+|\b{issue}'s\b|\bthis {session}\b", re.IGNORECASE)
    files = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *[path for folder in (*LAYERS, "benchmarks", "tests")
                                                           for path in (ROOT / folder).rglob("*.py")],
             *(ROOT / "experiments").rglob("*.yaml")]
    found = [f"{path.relative_to(ROOT)}:{number}" for path in files
             for number, line in enumerate(path.read_text().splitlines(), 1)
             if pattern.search(line)]
    assert found == []


def test_the_command_line_parses_without_lightning_or_torchvision():
    """``p2t`` reads every command's settings (the compare students' names too) without the training stack."""
    parse_all = ("from p2t.experiments.cli import COMMANDS, parse\n"
                 "for name in COMMANDS:\n"
                 "    parse([name, '--observer', 'o.pt'] if name == 'evaluate' else [name])")
    assert _loaded_after(parse_all, ["pytorch_lightning", "lightning", "torchvision"]) == []
