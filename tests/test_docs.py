"""The pages (README.md and docs/*.md) against the repository: the README's test counts against what pytest
collects, every relative link against the files (and headings) it points to, the MuJoCo page's per-seed rows and
difference tables against the runs' files, the p and Holm p the pages type into their Holm commands, and no page
speaks of how or when it was written."""

import ast
import json
import re

from cleanrl_alh.plumbing.eval_csv import read_eval_csv
from experiments.authors_tables import ALH_PAIRS, PAPER_TASKS
from experiments.mujoco.family_h import ENV, grid_tables
from experiments.mujoco.report import TABLE1_LABELS, p_value
from experiments.shared.authors_runs import PAPER_STEPS, authors_task, mujoco_runs
from experiments.shared.runner import read_done
from experiments.shared.runs import sweep_curves
from experiments.shared.stats import difference_test, fisher_one_sided, fisher_two_sided, holm_adjusted, values_at
from tests.conftest import ROOT

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
CODE_SPAN = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]]*\]\(([^()\s]+)\)")


def prose(text: str) -> str:
    """A page without its code blocks and code spans, where a ``[x](y)`` is not a link."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (but - and _), spaces as -."""
    return re.sub(r"[^\w\- ]", "", CODE_SPAN.sub(lambda m: m.group(0)[1:-1], heading).strip().lower()).replace(" ", "-")


def anchors(page) -> set[str]:
    out, seen = set(), {}
    for line in FENCE.sub("", page.read_text()).splitlines():
        if match := re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line):
            base = slug(match.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
    return out


def test_every_relative_link_points_to_a_file_and_heading_that_exist():
    broken = []
    for page in PAGES:
        for target in LINK.findall(prose(page.read_text())):
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            file = page if not path else (page.parent / path).resolve()
            if not file.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and file.suffix == ".md" and anchor not in anchors(file):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
            elif file.exists() and ROOT not in file.parents and file != ROOT:
                broken.append(f"{page.relative_to(ROOT)}: {target} (outside the repository)")
    assert not broken, "\n".join(broken)


def test_no_page_speaks_of_how_or_when_it_was_written():
    words = re.compile(r"this\s+session|SPEC\.md|\bissue\s+#?\d+", re.I)  # also across a line break
    found = []
    for page in PAGES:
        text = page.read_text()
        for match in words.finditer(text):
            found.append(f"{page.relative_to(ROOT)}:{text.count(chr(10), 0, match.start()) + 1}: {match.group(0)!r}")
    assert not found, "\n".join(found)


def test_every_p_in_the_readmes_results_rows_is_typed_as_its_linked_page_types_it():
    """A README row gives its page's p and Holm p as the page does, not rounded again (where a number is given in
    several forms, once rounded differently, the reader cannot tell which one was tested)."""
    rows = [line for line in (ROOT / "README.md").read_text().splitlines() if re.match(r"\| \[.+?\]\(docs/", line)]
    assert len(rows) >= 8
    checked, mismatches = 0, []
    for row in rows:
        target = re.match(r"\| \[.+?\]\((docs/[\w.]+)", row)[1]
        page = " ".join((ROOT / target).read_text().split())
        for token in re.findall(r"\b(?:p|Holm) (?:= )?<? ?\d[\d.e-]*\d", row):
            checked += 1
            if token not in page:
                mismatches.append(f"{target}: {token}")
    assert checked >= 30 and not mismatches, mismatches


def test_mujoco_per_seed_rows_are_the_runs_eval_csv_and_done_json_rounded_once():
    """Each per-seed table of docs/mujoco.md ('| variant | seed | 50k | ... | wall (s) |') against the run folders of
    the results its section's command names: every return is eval.csv's `mean` at that step rounded to an integer,
    every wall time done.json's `wall_s`, marked resumed exactly where done.json says so."""
    variants = {label: variant for variant, label in TABLE1_LABELS.items()}
    header = re.compile(r"^\| variant \| seed \| (.*) \| wall \(s\) \|$", re.M)
    wrong, tables, rows = [], 0, 0
    for section in re.split(r"^## ", (ROOT / "docs" / "mujoco.md").read_text(), flags=re.M):
        if not (match := header.search(section)):
            continue
        tables += 1
        results = ROOT / "experiments" / "results" / re.search(r"--results experiments/results/(\S+)", section).group(1)
        steps = [int(cell.removesuffix("k")) * 1000 for cell in match.group(1).split(" | ")]
        body = section[match.end():].split("\n\n")[0]
        for label, seed, rest in re.findall(r"^\| ([^|]+?) \| (\d+) \| (.*) \|$", body, re.M):
            rows += 1
            (run,) = results.glob(f"*__{variants[label]}__seed{seed}")
            means = dict(zip(*read_eval_csv(run / "eval.csv"), strict=True))
            done = read_done(run)
            *returns, wall = rest.split(" | ")
            stated = [int(cell) for cell in returns] + [int(wall.split()[0]), "resumed" in wall]
            actual = [round(means[step]) for step in steps] + [round(done["wall_s"]), done["resumed"]]
            if stated != actual:
                wrong.append(f"{run.name}: page {stated}, files {actual}")
    assert tables >= 2 and rows >= 45, f"found {tables} per-seed tables with {rows} rows on docs/mujoco.md"
    assert not wrong, "\n".join(wrong)


def family_mismatches(cells: list[str], tests: list[tuple]) -> list[str]:
    """The cells ('what: +d [lo, hi], p x, Holm y', bold where it holds) of one family that do not state their test
    of stats.difference_test with its Holm-adjusted p over ``tests`` (two significant digits)."""
    wrong = []
    for (point, low, high, p), h, cell in zip(tests, holm_adjusted([t[3] for t in tests]), cells, strict=True):
        text = f"{point:+.1f} [{low:.1f}, {high:.1f}], {p_value(p)}, Holm "
        stated = cell.split(": ", 1)[1]
        bold = stated.startswith("**") and stated.endswith("**")
        body = stated.strip("*")
        if not (body.startswith(text) and float(body.removeprefix(text)) == float(f"{h:.2g}") and bold == (h < 0.05)):
            wrong.append(f"{cell}; the runs give {text}{h:.2g}{' (bold)' if h < 0.05 else ''}")
    return wrong


def test_mujoco_minus_td3_tables_are_the_runs_tests_with_holm_over_each_side():
    """Each table of docs/mujoco.md that puts our grid beside the authors' runs ('ours: minus TD3 [95% Welch], p,
    Holm over 6') against the runs: every mean ± std is the runs' at that step, every difference cell is
    stats.difference_test on our runs (the results of the section's command) or on the authors' (same task), its
    Holm p is holm_adjusted over its side's comparisons of the table (two significant digits), and it is bold
    exactly where that is below 0.05. The p values typed into the page's Holm command (and docs/authors_runs.md's, of
    the authors' 1M runs) are these, to four digits."""
    variants = {label: variant for variant, label in TABLE1_LABELS.items()}
    header = re.compile(r"^\| step \| variant \| ours: mean ± std \((\d+) seeds\) \| authors \((\d+) seeds\) "
                        r"\| ours: minus TD3 \[95% Welch\], p, Holm over (\d+) \| authors: .*\|$", re.M)
    authors = mujoco_runs()
    page = (ROOT / "docs" / "mujoco.md").read_text()
    wrong, typed, tables = [], {}, 0
    for section in re.split(r"^## ", page, flags=re.M):
        if not (match := header.search(section)):
            continue
        tables += 1
        results = ROOT / "experiments" / "results" / re.search(r"--results experiments/results/(\S+)", section).group(1)
        ((env, ours),) = sweep_curves(results).items()
        sides = {"ours": ours, "authors": authors[authors_task(env, authors)]}
        seeds = {"ours": int(match.group(1)), "authors": int(match.group(2))}
        rows = re.findall(r"^\| (\d+)k \| ([^|]+?) \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \|$",
                          section[match.end():].split("\n\n")[0], re.M)
        for i, name in enumerate(sides):
            runs, tests, cells = sides[name], [], []
            for step, label, *stated in rows:
                x = values_at(runs[variants[label]], int(step) * 1000)
                if len(x) != seeds[name] or stated[i] != f"{x.mean():.1f} ± {x.std():.1f}":
                    wrong.append(f"{env} {name} {label} {step}k: page {stated[i]}, runs {x.mean():.1f} ± {x.std():.1f} "
                                 f"({len(x)} seeds)")
                if label != "TD3":
                    tests.append(difference_test(x, values_at(runs["td3-plain"], int(step) * 1000)))
                    cells.append(f"{env} {name} {label} {step}k: {stated[2 + i]}")
            if len(tests) != int(match.group(3)):
                wrong.append(f"{env} {name}: {len(tests)} comparisons, the header says {match.group(3)}")
            wrong += family_mismatches(cells, tests)
            typed[f"{env.split('-')[0]} {name}"] = [t[3] for t in tests]
    for agent in ("td3", "ddpg"):
        typed[f"authors 1M {agent.upper()}"] = [
            difference_test(values_at(authors[env][f"{a}-{m}"], PAPER_STEPS),
                            values_at(authors[env][f"{a}-plain"], PAPER_STEPS))[3]
            for env in PAPER_TASKS for a, m in ALH_PAIRS if a == agent]
    command = re.search(r"for k, p in (\{.*?\})\.items\(\)", page).group(1)
    on_page = ast.literal_eval(command)
    assert tables >= 2, f"found {tables} tables of ours beside the authors' on docs/mujoco.md"
    assert set(on_page) == set(typed), f"the Holm command's families {sorted(on_page)}, the page's {sorted(typed)}"
    td3, ddpg = re.findall(r"h\((\[[^\]]*\])\)", (ROOT / "docs" / "authors_runs.md").read_text())
    on_page |= {"authors_runs.md, 1M TD3": ast.literal_eval(td3), "authors_runs.md, 1M DDPG": ast.literal_eval(ddpg)}
    typed |= {"authors_runs.md, 1M TD3": typed["authors 1M TD3"], "authors_runs.md, 1M DDPG": typed["authors 1M DDPG"]}
    for family, ps in typed.items():
        if on_page[family] != [float(f"{p:.4g}") for p in ps]:
            wrong.append(f"Holm command, {family}: typed {on_page[family]}, the runs give {[f'{p:.4g}' for p in ps]}")
    assert not wrong, "\n".join(wrong)


def test_sac_halfcheetah_table_and_holm_command_are_the_runs_tests():
    """docs/sac.md against its runs and counts: the HalfCheetah table ('ALH-a minus plain [95% Welch], p, Holm over
    3', the runs of its section's command) in each mean ± std, each difference with its test and Holm over the
    table's comparisons; and the p typed into the page's Holm command are those tests and the case-study family's
    five Fisher tests of the arrivals its table lists, to four digits."""
    page = (ROOT / "docs" / "sac.md").read_text()
    section = page.split("### HalfCheetah-v4, 3 seeds x 50k", 1)[1].split("\n### ")[0]
    results = ROOT / "experiments" / "results" / re.search(r"--results experiments/results/(\S+)", section).group(1)
    ((env, runs),) = sweep_curves(results).items()
    rows = re.findall(r"^\| (\d+)k \| ([^|]+) \| ([^|]+) \| ([^|]+) \|$", section, re.M)
    wrong, tests, cells = [], [], []
    for step, plain, alh, cell in rows:
        x, y = (values_at(runs[v], int(step) * 1000) for v in ("sac-alh-a", "sac-plain"))
        if [plain.strip(), alh.strip()] != [f"{v.mean():.1f} ± {v.std():.1f}" for v in (y, x)]:
            wrong.append(f"{env} {step}k: page {plain.strip()} and {alh.strip()}")
        tests.append(difference_test(x, y))
        cells.append(f"{env} {step}k: {cell.strip()}")
    assert len(rows) == 3, f"found {len(rows)} rows in docs/sac.md's HalfCheetah table"
    wrong += family_mismatches(cells, tests)
    arrived = {(agent, where): tuple(map(int, cell.split("/")))
               for agent, where, cell in re.findall(r"^\| (TD3|SAC[^|]*?) \| (raw|scaled) \| \**(\d+/\d+)", page, re.M)}
    sac, td3 = arrived["SAC", "scaled"], arrived["TD3", "scaled"]
    case_study = [fisher_one_sided(*sac, *arrived["SAC", "raw"]), fisher_one_sided(*td3, *arrived["TD3", "raw"]),
                  fisher_two_sided(*sac, *td3), fisher_two_sided(*arrived["SAC ALH-g", "scaled"], *sac),
                  fisher_two_sided(*arrived["SAC ALH-a", "scaled"], *sac)]
    typed = [ast.literal_eval(family) for family in re.findall(r"h\((\[[^\]]*\])\)", page)]
    expected = [[float(f"{p:.4g}") for p in family] for family in (case_study, [t[3] for t in tests])]
    if typed != expected:
        wrong.append(f"Holm command: typed {typed}, the counts and runs give {expected}")
    assert not wrong, "\n".join(wrong)


def test_case_study_fisher_p_and_holm_follow_from_the_pages_arrival_counts():
    """docs/case_study.md's family tables against their counts: the input-scale table's p against TD3 and families
    P's and W's p and Holm-adjusted p (bold exactly where below 0.05) are stats' Fisher exact tests of the arrivals
    they list, family W's rows are those of the account.md it cites, and the p typed into the page's Holm command
    (families E, S, P and the fixed-h_0 comparison) are those tests, to four digits."""
    page = (ROOT / "docs" / "case_study.md").read_text()
    sections = {s.split("\n", 1)[0]: s for s in re.split(r"^## ", page, flags=re.M)}

    def agrees(text: str, p: float) -> bool:  # the page rounds a p to three decimals, or to two digits when small
        value = float(text.strip("*"))
        return value in (round(p, 3), float(f"{p:.2g}"))

    def count(cell: str) -> tuple[int, int]:
        k, n = cell.strip("*").split()[0].split("/")
        return int(k), int(n)

    wrong = []
    table = sections["Input scale"].split("| agent | input | arrived by 50k | rate [95% Wilson] | p vs TD3", 1)[1]
    scale = re.findall(r"^\| (TD3|ALH-g|ALH-a) \| (raw|scaled) \| ([^|]+) \| [^|]+ \| ([^|]+) \|",
                       table.split("\n\n")[0], re.M)
    arrived = {(agent, where): count(cell) for agent, where, cell, _ in scale}
    for agent, where, _, p_cell in scale:
        if agent != "TD3":
            one, two = p_cell.strip().rstrip(")").split(" (")
            td3 = arrived["TD3", where]
            if not (agrees(one, fisher_one_sided(*arrived[agent, where], *td3))
                    and agrees(two, fisher_two_sided(*arrived[agent, where], *td3))):
                wrong.append(f"input scale, {agent} {where}: page {p_cell.strip()}")
    raw_g, raw_a, raw_td3 = arrived["ALH-g", "raw"], arrived["ALH-a", "raw"], arrived["TD3", "raw"]
    scaled_g, scaled_a, scaled_td3 = arrived["ALH-g", "scaled"], arrived["ALH-a", "scaled"], arrived["TD3", "scaled"]
    family_s = [fisher_one_sided(*raw_g, *raw_td3), fisher_one_sided(*raw_a, *raw_td3),
                fisher_two_sided(*scaled_g, *scaled_td3), fisher_two_sided(*scaled_a, *scaled_td3),
                fisher_one_sided(*scaled_td3, *raw_td3), fisher_two_sided(*scaled_g, *raw_g),
                fisher_two_sided(*scaled_a, *raw_a), fisher_one_sided(*scaled_td3, *raw_g),
                fisher_one_sided(*scaled_td3, *raw_a)]
    planned = re.findall(r"^\| ([^|]+) \| ([^|]+) \| [^|]+ \| (\d+/\d+) \| (\d+/\d+) \| ([^|]+) \| ([^|]+) \|$",
                         sections["What decides it: the hypothesis model's input, and the hypothesis' content"], re.M)
    family_p = [fisher_two_sided(*count(a), *count(b)) for *_, a, b, _, _ in planned]
    for (agent, against, _, _, p_cell, holm_cell), p, h in zip(planned, family_p, holm_adjusted(family_p), strict=True):
        if not (agrees(p_cell, p) and agrees(holm_cell, h) and holm_cell.startswith("**") == (h < 0.05)):
            wrong.append(f"family P, {agent} against {against}: page {p_cell.strip()} and {holm_cell.strip()}, the "
                         f"counts give {p:.3g} and {h:.2g}{' (bold)' if h < 0.05 else ''}")
    width = sections["What the hypothesis carries, a plain agent given ALH's input width, and the best arm on fresh "
                     "seeds"].split("### Family W: the outcome", 1)[1]
    family_w = re.findall(r"^\| W\d \| [^|]+ \| [^|]+ \| (\d+/\d+) [^|]+ \| (\d+/\d+) [^|]+ \| ([^|]+) \| ([^|]+) \|$",
                          width, re.M)
    w_ps = [fisher_two_sided(*count(a), *count(b)) for a, b, _, _ in family_w]
    for (a, b, p_cell, holm_cell), p, h in zip(family_w, w_ps, holm_adjusted(w_ps), strict=True):
        if not (agrees(p_cell, p) and agrees(holm_cell, h) and holm_cell.strip().startswith("**") == (h < 0.05)):
            wrong.append(f"family W, {a} against {b}: page {p_cell.strip()} and {holm_cell.strip()}")
    account = (ROOT / re.search(r"\(\.\./(experiments/results/\S+/account\.md)\)", width).group(1)).read_text()
    from_account = re.findall(r"^\|(?: [^|]+ \|){3} (\d+/\d+) [^|]+ \| (\d+/\d+) [^|]+ \| ([^|]+) \| ([^|]+) \|$",
                              account.split("## Family W", 1)[1].split("\n## ")[0], re.M)
    if [(a, b, p.strip(), h.strip().strip("*")) for a, b, p, h in family_w] != [
            (a, b, p.strip(), h.strip()) for a, b, p, h in from_account]:
        wrong.append(f"family W: the page's rows {family_w}, account.md's {from_account}")
    fixed = [fisher_two_sided(*map(int, re.search(r"print\(f\((\d+), (\d+), (\d+), (\d+)\)\)", page).groups()))]
    typed = ast.literal_eval(re.search(r"for k, p in (\{.*?\})\.items\(\)", page).group(1))
    expected = {"E": family_s[:2], "S": family_s, "P": family_p, "h_0 fixed": fixed}
    assert (len(scale), len(planned), len(family_w)) == (6, 13, 6), (
        f"{len(scale)} input-scale rows, {len(planned)} of family P, {len(family_w)} of family W")
    assert set(typed) == set(expected), f"the Holm command's families {sorted(typed)}"
    for family, ps in expected.items():
        if typed[family] != [float(f"{p:.4g}") for p in ps]:
            wrong.append(f"Holm command, {family}: typed {typed[family]}, the counts give {[f'{p:.4g}' for p in ps]}")
    assert not wrong, "\n".join(wrong)


def test_every_finished_run_of_the_mujoco_input_grid_is_on_the_revision_its_section_names():
    """docs/mujoco.md's HalfCheetah input grid keeps one code revision: every finished run of its results folder
    (done.json) ran every part (parts.json, one entry per invocation, and done.json's own provenance) on a clean
    tree at the commit its section's worktree command names, and reached the grid's 150k steps."""
    section = (ROOT / "docs" / "mujoco.md").read_text().split("## HalfCheetah-v4 beside a TD3 with standardised", 1)[1]
    section = section.split("\n## ")[0]
    revision = re.search(r"git worktree add --detach \S+ ([0-9a-f]{7,40})", section).group(1)
    results = ROOT / "experiments" / "results" / re.search(r"--results experiments/results/(\S+)", section).group(1)
    finished = [run for run in sorted(results.iterdir()) if (run / "done.json").is_file()]
    wrong = []
    for run in finished:
        done = read_done(run)
        parts = [done["provenance"], *json.loads((run / "parts.json").read_text()), *done.get("parts", [])]
        steps, _ = read_eval_csv(run / "eval.csv")
        if any(not (p["commit"].startswith(revision) and p["clean"]) for p in parts) or steps[-1] != 150_000:
            wrong.append(f"{run.name}: parts {[(p['commit'][:7], p['clean']) for p in parts]}, last step {steps[-1]}")
    assert len(finished) >= 18, f"{len(finished)} finished runs in {results}"
    assert not wrong, "\n".join(wrong)


def test_mujoco_input_grid_tables_are_family_h_on_the_committed_runs():
    """docs/mujoco.md's input grid gives experiments/mujoco/family_h.py's tables on its section's committed runs, as
    the command prints them: family H, all ten comparisons at 10 against 10 seeds, and none holding over the family
    (the page's reading); family R (read afterwards); each arm's mean beside the authors' runs."""
    section = (ROOT / "docs" / "mujoco.md").read_text().split("## HalfCheetah-v4 beside a TD3 with standardised", 1)[1]
    section = section.split("\n## ")[0]
    results = ROOT / "experiments" / "results" / re.search(r"--results experiments/results/(\S+)", section).group(1)
    tables = grid_tables(sweep_curves(results)[ENV], mujoco_runs())
    family_h, family_r, _ = tables
    assert family_h.count("(10)") == 20 and family_r.count("(10)") == 4, family_h + family_r
    holm = [float(row.rsplit("|", 2)[1]) for row in family_h.split("\n\n")[0].splitlines()[2:]]
    assert len(holm) == 10 and min(holm) >= 0.05, holm
    for table in tables:
        assert table.strip() in section, f"the page's table is not the command's:\n{table}"
