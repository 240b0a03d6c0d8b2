"""The module graph and the homes: no import cycle, no library module importing a stage, the report importing no
stage, one home per concept, no module over 500 lines."""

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


def test_no_module_is_over_500_lines():
    big = {m: n for m, p in ((module_name(p), p) for p in PKG.rglob("*.py"))
           if (n := len(p.read_text().splitlines())) > 500}
    assert not big, f"modules over 500 lines (one home per concept): {big}"


def test_each_concept_lives_in_its_home():
    """The plants, the GRPO trainer and the evaluation protocols are subpackages of their own; no module outside
    them defines what they hold, and they import no stage (the eval stage lists the protocols, not the reverse)."""
    g = graph()
    for pkg in ("rulealign.plants", "rulealign.grpo", "rulealign.protocols"):
        members = [m for m in g if m == pkg or m.startswith(pkg + ".")]
        assert len(members) >= 3, (pkg, members)
        for m in members:
            assert not any(d.startswith("rulealign.stages") for d in g[m]), (m, g[m])
    defined = {}
    for p in PKG.rglob("*.py"):
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
                defined.setdefault(node.name, []).append(module_name(p))
    homes = {"ThermalZones": "rulealign.plants.thermal", "Plant": "rulealign.plants.base",
             "TCLabModels": "rulealign.plants.tclab", "GymPlant": "rulealign.plants.gym",
             "RuleGRPOTrainer": "rulealign.grpo.trainer", "RuleGRPOConfig": "rulealign.grpo.config",
             "LaggedSampler": "rulealign.grpo.sampler", "merge_identical_rows": "rulealign.grpo.rows",
             "sft_trainer": "rulealign.sft_trainer", "train_resumable": "rulealign.training",
             "evaluate_heldout": "rulealign.heldout", "scenario_sets": "rulealign.protocols.closed_loop"}
    for name, home in homes.items():
        assert defined.get(name) == [home], (name, defined.get(name))
    # every protocol the eval stage accepts is one unit of rulealign.protocols
    from rulealign.protocols import PROTOCOLS, REGISTRY

    assert set(PROTOCOLS) == set(REGISTRY)
    for name, proto in REGISTRY.items():
        assert (proto.loop_run is None) != (proto.records is None), name  # a closed loop or fixed states
        assert proto.runs.__module__ == f"rulealign.protocols.{name}", (name, proto.runs.__module__)


def test_no_top_level_pipeline_module_is_installed():
    import importlib.util

    assert importlib.util.find_spec("pipeline") is None
    assert importlib.util.find_spec("rulealign").origin.endswith("rulealign/__init__.py")
