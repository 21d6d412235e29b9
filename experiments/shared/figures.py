"""What every report's figures share: matplotlib without a display (Agg), each report's pixel size and PNG
writer, panel grids, the one legend outside the panels, and the step formatters of the x axes.

Import pyplot from here (``from experiments.shared.figures import plt``), so that Agg is chosen before pyplot loads.
"""

from __future__ import annotations

from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import EngFormatter, FuncFormatter  # noqa: E402
from PIL import Image  # noqa: E402  (a dependency of matplotlib)

from experiments.shared.outputs import write_report  # noqa: E402


@dataclass(frozen=True)
class Style:
    """A report's figure size and file: every figure is laid out for ``width`` inches at ``dpi`` (its pixel
    width), and written with a 256-colour palette when ``palette``."""

    dpi: int
    width: float
    palette: bool = False


SWEEP = Style(dpi=110, width=8.0)  # 880 pixels: the online and offline sweep reports
# 900 pixels; the palette: the per-seed state panels (30 of them, up to 100 noisy columns each) take 2-3 times
# fewer bytes so, and viridis with a few line colours loses nothing visible
CASE_STUDY = Style(dpi=100, width=9.0, palette=True)


def save_png(fig, path: Path, style: Style) -> None:
    """Write ``fig`` to ``path`` as a PNG at the style's dpi (atomically: outputs.write_report), then close it."""
    buffer = BytesIO()
    fig.savefig(buffer, format="png", dpi=style.dpi)
    plt.close(fig)
    if style.palette:
        quantized = BytesIO()
        Image.open(buffer).convert("RGB").quantize(256).save(quantized, format="png", optimize=True)
        buffer = quantized
    write_report(path, buffer.getvalue())


def panel_grid(panels: int, max_columns: int = 3) -> tuple[int, int]:
    """(rows, columns) for ``panels`` panels, at most ``max_columns`` across so that a figure about 900 pixels
    wide keeps readable panels, and balanced (4 panels: 2 x 2, not 3 + 1)."""
    rows = -(-panels // max_columns)
    return rows, -(-panels // rows)


def shared_legend(fig, loc: str = "outside lower center", **kwargs) -> None:
    """One legend for all panels, outside every axes so that it hides no curve: each label once, in the order
    the panels drew them (a variant has one colour in every panel)."""
    entries = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    fig.legend(entries.values(), entries.keys(), loc=loc, fontsize=8, title_fontsize=8, frameon=False, **kwargs)


def step_ticks() -> EngFormatter:
    """A step axis's tick labels as 150k, not 150000, so that they stay apart: a new formatter for each axis,
    which it belongs to."""
    return EngFormatter(sep="")


def short_step(x: float, _=None) -> str:
    """A step in thousands or millions: 50k, 2.5k, 2M."""
    return f"{x / 1e6:g}M" if abs(x) >= 1e6 else f"{x / 1000:g}k"


STEP_FORMAT = FuncFormatter(short_step)  # the case study's step axes, shared by its panels
