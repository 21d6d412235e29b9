"""How dense the four agent scripts are beside the references they take their shape from: characters, lines and
lines over 100 characters of each, and the ratio of characters, against CleanRL's td3_continuous_action.py,
ddpg_continuous_action.py and sac_continuous_action.py and CORL's algorithms/offline/td3_bc.py.

    python benchmarks/script_density.py --cleanrl DIR --corl DIR

DIR is a checkout of github.com/vwxyzjn/cleanrl (or tinkoff-ai/CORL) that the user gives, or its git directory (the
file is then read at its HEAD); the project holds none of their code. The aim (docs/design.md#layout) is at most
1.6 times the reference's characters and a handful of lines over 100 characters.
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCES = {"td3_alh": ("cleanrl", "cleanrl/td3_continuous_action.py"),
              "ddpg_alh": ("cleanrl", "cleanrl/ddpg_continuous_action.py"),
              "sac_alh": ("cleanrl", "cleanrl/sac_continuous_action.py"),
              "td3_bc_alh": ("corl", "algorithms/offline/td3_bc.py")}
AIM = 1.6


def measures(text: str) -> tuple[int, int, int]:
    """(characters, lines, lines over 100 characters) of a source file."""
    lines = text.splitlines()
    return len(text), len(lines), sum(len(line) > 100 for line in lines)


def read_reference(where: Path, path: str) -> str:
    """``path`` in the checkout ``where``, or at HEAD of the git directory ``where``."""
    if (where / path).is_file():
        return (where / path).read_text()
    done = subprocess.run(["git", "--git-dir", str(where), "show", f"HEAD:{path}"], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"script_density.py: error: no {path} in {where} (a checkout or its git directory).")
    return done.stdout


def table(sources: dict[str, Path]) -> str:
    rows = ["| script | characters | lines | over 100 | reference | characters | over 100 | ratio |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for script, (repo, path) in REFERENCES.items():
        ours = measures((ROOT / "cleanrl_alh" / f"{script}.py").read_text())
        theirs = measures(read_reference(sources[repo], path))
        rows.append(f"| {script}.py | {ours[0]} | {ours[1]} | {ours[2]} | {path} | {theirs[0]} | {theirs[2]} | "
                    f"{ours[0] / theirs[0]:.3f} |")
    return "\n".join(rows)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cleanrl", type=Path, required=True, help="a checkout of vwxyzjn/cleanrl or its git dir")
    parser.add_argument("--corl", type=Path, required=True, help="a checkout of tinkoff-ai/CORL or its git dir")
    opts = parser.parse_args(argv)
    print(table({"cleanrl": opts.cleanrl, "corl": opts.corl}))


if __name__ == "__main__":
    main()
