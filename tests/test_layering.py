"""Who may import whom (docs/ARCHITECTURE.md, "Layers"): every import statement of rf/ and server/, read
from the source's syntax tree (function-level imports included), against the rules below.

- rf/ (the core) never imports server/; the one exception is rf/cli.py, the `rf` command, which
  adds the server's `rf serve` to its sub-commands.
- The foundation modules (frames, camera model, jit, voxel grid, goals model, log helpers, the
  shipped configs' locator) import nothing else of rf: everything may stand on them.
- rf.scene (splat files, their registration and preview) stands alone on the foundation: it loads
  and draws a scene without the live pipeline (rf.fusion), a link or the simulator.
- rf.robot (the arbiter and the lease: the safety core) knows only the link interface
  (rf.links.base) and the foundation, so nothing of the camera, fusion or views can hold it up.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

from conftest import REPO

FOUNDATION = {"rf.frames", "rf.camera", "rf.jit", "rf.voxel", "rf.goals", "rf.logs", "rf.config_files"}
MAY_IMPORT_SERVER = {"rf.cli"}
RULES = {  # package (or module) -> the rf modules it may import besides its own and the foundation
    "rf.scene": set(),
    "rf.robot": {"rf.links.base"},
    **{module: set() for module in FOUNDATION},
}


def module_name(path: pathlib.Path, repo: pathlib.Path) -> str:
    parts = path.relative_to(repo).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: pathlib.Path, repo: pathlib.Path) -> list[tuple[int, list[str]]]:
    """(line, names) of every import statement in the file. `import a.b` gives [a.b]; `from a import
    b, c` gives [a, a.b, a.c] (b may be a module); relative imports resolved against the file's package."""
    package = module_name(path, repo) if path.name == "__init__.py" else module_name(path, repo).rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, [alias.name]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            found.append((node.lineno, [base] + [f"{base}.{alias.name}" for alias in node.names]))
    return found


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def broken_rule(module: str, name: str) -> str | None:
    """The rule `module` importing `name` breaks, or None."""
    if within(name, "server") and module not in MAY_IMPORT_SERVER:
        return "rf never imports server"
    owner = next((o for o in RULES if within(module, o)), None)
    if owner is None or not within(name, "rf") or name == "rf":
        return None
    allowed = {owner} | FOUNDATION | RULES[owner]
    attribute_of = name.rpartition(".")[0]  # `from rf.voxel import voxel_keys` names rf.voxel.voxel_keys
    if any(within(name, a) for a in allowed) or (attribute_of != "rf" and any(within(attribute_of, a) for a in allowed)):
        return None
    return f"{owner} may import only {sorted(RULES[owner]) or 'nothing'} of rf besides the foundation"


def violations(repo: pathlib.Path) -> list[str]:
    """Every import statement in `repo`'s rf/ that breaks a rule, as "file:line: module imports name (rule)"."""
    broken = []
    for path in sorted((repo / "rf").rglob("*.py")):
        module = module_name(path, repo)
        for line, names in imported(path, repo):
            for name in names:
                if rule := broken_rule(module, name):
                    broken.append(f"{path.relative_to(repo)}:{line}: {module} imports {name} ({rule})")
                    break
    return broken


def test_the_core_and_its_layers_import_only_what_the_rules_allow() -> None:
    assert violations(REPO) == []


def test_every_module_of_the_rules_exists() -> None:
    for module in {*RULES, *MAY_IMPORT_SERVER, "rf.links.base"}:
        path = REPO / pathlib.Path(*module.split("."))
        assert path.with_suffix(".py").is_file() or (path / "__init__.py").is_file(), module


@pytest.mark.parametrize(("file", "line", "rule"), [
    ("rf/config.py", "from server.goals import GoalsConfig", "rf never imports server"),
    ("rf/scene/viser_arrays.py", "from rf.fusion.errors import FusionInputError", "rf.scene may import only"),
    ("rf/scene/viser_arrays.py", "from ..fusion import voxel", "rf.scene may import only"),
    ("rf/robot/arbiter.py", "import rf.render.view", "rf.robot may import only"),
    ("rf/voxel.py", "from rf.fusion.errors import FusionInputError", "rf.voxel may import only"),
    ("rf/scene/cli.py", "    from server import app", "rf never imports server"),
])
def test_an_import_against_the_rules_is_named(tmp_path: pathlib.Path, file: str, line: str, rule: str) -> None:
    """The check is not vacuous: each rule, broken in a copy of the module, is reported with the file and line."""
    source = (REPO / file).read_text(encoding="utf-8")
    if line.startswith(" "):  # an import inside a function
        broken = source + f"\n\ndef _late():\n{line}\n"
    else:
        broken = source.replace("from __future__ import annotations\n", f"from __future__ import annotations\n{line}\n", 1)
    copy = tmp_path / file
    copy.parent.mkdir(parents=True)
    copy.write_text(broken, encoding="utf-8")
    found = violations(tmp_path)
    assert len(found) == 1 and rule in found[0] and found[0].startswith(f"{file}:"), found
