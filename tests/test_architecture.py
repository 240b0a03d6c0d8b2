"""The module graph: no import cycle, no library module importing a stage, the report importing no stage."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "rulealign"


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every rulealign module a file imports, at module level or inside functions."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("rulealign"):
                out.add(mod)
                for a in node.names:  # `from . import x` / `from .report import compute`
                    if (PKG.parent / (mod + "." + a.name).replace(".", "/")).with_suffix(".py").is_file():
                        out.add(f"{mod}.{a.name}")
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("rulealign")}
    return {m for m in out if m != name}


def graph() -> dict[str, set[str]]:
    mods = {module_name(p): p for p in PKG.rglob("*.py")}
    return {m: {i for i in imports_of(p) if i in mods} for m, p in mods.items()}


def test_no_import_cycle():
    g = graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(g[m]):
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(n):] + [n]))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)


def test_library_and_report_import_no_stage():
    g = graph()
    # the command table names stages by string only; the runner and the CLI reach them through it
    for m, deps in g.items():
        if m.startswith("rulealign.stages") or m in ("rulealign.commands",):
            continue
        stages = sorted(d for d in deps if d.startswith("rulealign.stages"))
        assert not stages, f"{m} imports {stages}"


def test_stages_import_no_other_stage_internals():
    g = graph()
    for m, deps in g.items():
        if m.startswith("rulealign.stages."):
            others = sorted(d for d in deps if d.startswith("rulealign.stages.") and d != m)
            # a stage's config may extend another's (GRPO's script arguments extend SFT's), nothing else
            assert others in ([], ["rulealign.stages.sft"]), (m, others)
            assert not others or m == "rulealign.stages.grpo", (m, others)
