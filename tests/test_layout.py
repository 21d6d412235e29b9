"""The code's layout, as docs/design.md's Layout section writes it down: the run plumbing is small modules that
never call back into a script, and `grep -n "# ALH"` lists every statement of an agent script that exists for
hypotheses."""

import ast
import io
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUMBING = sorted((ROOT / "cleanrl_alh" / "plumbing").glob("*.py"))
SCRIPTS = ["td3_alh", "ddpg_alh", "sac_alh", "td3_bc_alh"]

# The names that exist for hypotheses: the scripts' variables and helpers of ALH ...
ALH_NAMES = {"h", "h_next", "h_dim", "hs", "h_obs", "model", "hyp_input", "hyp_losses", "b_mini", "s_m", "indices",
             "last_h", "HypothesisModel", "HypothesisObservationWrapper", "hypothesis_input", "hypothesis_checkpoint",
             "load_hypothesis_checkpoint", "uses_hypothesis", "reset_hypothesis", "reset_h", "acting_h",
             "hypothesis_source", "constant_h", "folded", "stand_in_hypothesis", "fold_constant_h", "bias_step_groups"}
# ... and the ALH flags, read as args.<flag> (or saved.<flag>: a model file's)
ALH_FLAGS = {"hypothesis", "adaptive", "detach", "localization", "adaptation", "authors_rollout", "hypothesis_dim",
             "hypothesis_hidden_dim", "hypothesis_learning_rate", "h0_learning_rate", "delta_mem", "mini_batch_size",
             "sigma", "hypothesis_noise_scale", "hypothesis_distance", "hypothesis_input_scale", "stand_in_hypothesis"}


def unmarked_alh_statements(source: str) -> list[int]:
    """The first line of every statement after the imports and outside Args that names hypotheses (ALH_NAMES, or
    args.<ALH flag>) without carrying "# ALH" on one of its lines."""
    tree = ast.parse(source)
    skip = set()
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == "Args" or isinstance(node, ast.Import | ast.ImportFrom):
            skip.update(range(node.lineno, node.end_lineno + 1))
    unmarked, statement, marked = [], [], False
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            marked |= token.string.startswith("# ALH") and bool(statement)
            continue
        if token.type in (tokenize.NEWLINE, tokenize.ENDMARKER):
            names = {t.string for t in statement if t.type == tokenize.NAME}
            flags = {b.string for a, dot, b in zip(statement, statement[1:], statement[2:], strict=False)
                     if a.string in ("args", "saved") and dot.string == "." and b.string in ALH_FLAGS}
            first = statement[0].start[0] if statement else 0
            if (names & ALH_NAMES or flags) and not marked and first not in skip:
                unmarked.append(first)
            statement, marked = [], False
        elif token.type not in (tokenize.NL, tokenize.INDENT, tokenize.DEDENT):
            statement.append(token)
    return unmarked


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_alh_statement_of_a_script_is_marked(script):
    source = (ROOT / "cleanrl_alh" / f"{script}.py").read_text()
    lines = source.splitlines()
    assert [f"{n}: {lines[n - 1].strip()}" for n in unmarked_alh_statements(source)] == []


def test_the_marker_rule_finds_an_unmarked_statement():
    source = "import torch\n\n\ndef f(x, h):\n    y = x + 1\n    return torch.cat([y, h])  # the h of the wrapper\n"
    assert unmarked_alh_statements(source) == [4, 6]
    assert unmarked_alh_statements(source.replace("# the h", "# ALH: the h")) == [4]
    assert unmarked_alh_statements("def f(args):\n    if args.detach:\n        pass\n") == [2]
    assert unmarked_alh_statements("def f(loss):\n    return loss.detach()\n") == []  # a tensor's detach


@pytest.mark.parametrize("path", PLUMBING, ids=lambda p: p.name)
def test_plumbing_modules_are_small_say_their_job_and_never_import_a_script(path):
    tree = ast.parse(path.read_text())
    assert len(path.read_text().splitlines()) <= 300
    assert ast.get_docstring(tree)
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    imported |= {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    ours = {m for m in imported if m.split(".")[0] in {"cleanrl_alh", "experiments", "benchmarks", "tests"}}
    assert all(m.startswith("cleanrl_alh.plumbing.") for m in ours), ours


@pytest.mark.parametrize("script", SCRIPTS)
def test_plumbing_is_handed_no_function_of_a_script(script):
    """Calls run one way: no plumbing function or class takes a script's function (a make_env, an evaluate, a
    main) as an argument."""
    tree = ast.parse((ROOT / "cleanrl_alh" / f"{script}.py").read_text())
    own = {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
    plumbing = {alias.asname or alias.name for node in tree.body if isinstance(node, ast.ImportFrom)
                and node.module.startswith("cleanrl_alh.plumbing") for alias in node.names}
    handed = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in plumbing:
            arguments = [*node.args, *(k.value for k in node.keywords)]
            handed += [f"{node.func.id}({a.id})" for a in arguments if isinstance(a, ast.Name) and a.id in own]
    assert handed == []


# What an experiment may take from an agent script: its flags (Args) and the door to its model files (load_model);
# everything else of a script is its own, which a researcher may change without breaking a study.
PUBLIC_DOORS = {"Args", "load_model"}
EXPERIMENTS = sorted(p for p in (ROOT / "experiments").rglob("*.py") if "results" not in p.relative_to(ROOT).parts)


def script_internals(source: str) -> list[str]:
    """Every use of an agent script's module in ``source`` that is not one of its PUBLIC_DOORS: a name imported from
    it, or anything but ``.Args`` / ``.load_model`` done with the module (imported, or from importlib)."""
    tree = ast.parse(source)
    modules, found = set(), []

    def is_script(name: str) -> bool:
        return name.startswith("cleanrl_alh.") and name.split(".")[1] in SCRIPTS

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "cleanrl_alh":
            modules |= {alias.asname or alias.name for alias in node.names if alias.name in SCRIPTS}
        elif isinstance(node, ast.ImportFrom) and node.module and is_script(node.module):
            found += [f"{node.module}.{alias.name}" for alias in node.names if alias.name not in PUBLIC_DOORS]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if is_script(alias.name):
                    modules.add(alias.asname or alias.name.split(".")[0])
        elif isinstance(node, ast.Assign) and isinstance(node.value, ast.Call) and "import_module" in ast.unparse(
                node.value.func) and "cleanrl_alh" in ast.unparse(node.value.args[0]):
            modules |= {t.id for t in node.targets if isinstance(t, ast.Name)}
    used = {id(node.value) for node in ast.walk(tree) if isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name) and node.value.id in modules and node.attr in PUBLIC_DOORS}
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id in modules and id(node) not in used \
                and isinstance(node.ctx, ast.Load):
            found.append(f"line {node.lineno}: {ast.get_source_segment(source, node)} used beyond its public doors")
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Call) and "import_module" in ast.unparse(
                node.value.func) and node.attr not in PUBLIC_DOORS:
            found.append(f"line {node.lineno}: import_module(...).{node.attr}")
    return found


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_experiment_uses_an_agent_script_beyond_its_public_doors(path):
    assert script_internals(path.read_text()) == []


def test_the_public_door_rule_finds_a_script_s_internals():
    assert script_internals("from cleanrl_alh import td3_alh\nx = td3_alh.Args.batch_size\n") == []
    assert script_internals("from cleanrl_alh import td3_alh\ntd3_alh.make_env('a')\n") != []
    assert script_internals("from cleanrl_alh.td3_alh import Actor\n") == ["cleanrl_alh.td3_alh.Actor"]
    assert script_internals("import importlib\ns = importlib.import_module(f'cleanrl_alh.{x}')\n"
                            "s.load_model(p)\n") == []
    assert script_internals("import importlib\ns = importlib.import_module(f'cleanrl_alh.{x}')\n"
                            "getattr(s, 'QNetwork')\n") != []
    assert script_internals("import importlib\nimportlib.import_module('cleanrl_alh.sac_alh').twin_q_min\n") != []
