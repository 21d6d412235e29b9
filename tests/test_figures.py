"""Every kind of figure that experiments/aggregate.py and experiments/case_study/plot.py draw, from small hand-made
results folders: each text (titles, suptitle, axis and tick labels, legend entries) lies inside the canvas and
overlaps no other text, at a size readable at the figure's about 900 pixels of width, and every legend lies outside
every panel, where it hides no curve."""

from itertools import combinations
from unittest import mock

import matplotlib.pyplot as plt
import pytest
from matplotlib.text import Text

from experiments import aggregate, overview
from experiments.case_study import figures as case_study_figures
from experiments.case_study import plot as plot_case_study
from experiments.mujoco.family_h import ENV
from experiments.offline import figures as offline_figures
from experiments.shared import sweep_figures
from experiments.shared.runs import sweep_curves
from experiments.shared.stats import difference_test, values_at
from tests.test_case_study import FAKE_RUNS, write_fake_run
from tests.test_offline_sweep import ABLATED, CURVES, write_curves
from tests.test_offline_sweep import write_run as write_offline_run
from tests.test_sweep import write_run

MIN_TEXT_PIXELS = 9.5  # 7 points at 100 dpi: the smallest text that stays legible at the figure's own width
MAX_WIDTH_PIXELS = 1000
KEYED = ("curves_", "ablations_", "offline_", "value_curves", "authors_curves", "overview", "actions")  # legend


@pytest.fixture
def figures(monkeypatch):
    """{file name: figure} of every figure the plotting code saves, kept open instead of written."""
    drawn = {}
    for module in (sweep_figures, offline_figures, case_study_figures, overview):  # the ones that write figures
        monkeypatch.setattr(module, "save_png", lambda fig, path, style: drawn.setdefault(path.name, (fig, style.dpi)))
    yield drawn
    for fig, _ in drawn.values():
        plt.close(fig)


def drawn_texts(fig, dpi: int) -> list[Text]:
    """The texts that drawing the figure at ``dpi`` renders (not, say, the labels of ticks outside the view)."""
    fig.set_dpi(dpi)
    texts = []
    draw = Text.draw

    def record(text, renderer):
        draw(text, renderer)
        if text.get_visible() and text.get_text():
            texts.append(text)

    with mock.patch.object(Text, "draw", record):
        fig.canvas.draw()
    return texts


def overlap(a, b) -> bool:
    """Whether two window extents share more than a pixel in both directions."""
    return min(a.x1, b.x1) - max(a.x0, b.x0) > 1 and min(a.y1, b.y1) - max(a.y0, b.y0) > 1


def assert_readable(name: str, fig, dpi: int) -> None:
    texts = drawn_texts(fig, dpi)
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    assert canvas.width <= MAX_WIDTH_PIXELS, name
    boxes = [(text.get_text(), text.get_window_extent(renderer)) for text in texts]
    for text, (label, box) in zip(texts, boxes, strict=True):
        inside = canvas.x0 - 0.5 <= box.x0 and box.x1 <= canvas.x1 + 0.5 and canvas.y0 - 0.5 <= box.y0 \
            and box.y1 <= canvas.y1 + 0.5
        assert inside, f"{name}: {label!r} is cut off ({box} outside {canvas})"
        assert text.get_fontsize() * dpi / 72 >= MIN_TEXT_PIXELS, f"{name}: {label!r} is too small"
    for (a, box_a), (b, box_b) in combinations(boxes, 2):
        assert not overlap(box_a, box_b), f"{name}: {a!r} and {b!r} overlap"
    legends = fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    assert bool(legends) == name.startswith(KEYED), name
    for legend in legends:
        for ax in fig.axes:
            if ax.axison:
                assert not overlap(legend.get_window_extent(renderer), ax.bbox), f"{name}: a legend covers a panel"


MUJOCO_VARIANTS = {"td3-plain": [0, 10, 20], "td3-alh-g": [5, 30, 40], "td3-alh-a": [5, 20, 50],
                   "td3-alh-g-no-detach": [0, 5, 10]}


@pytest.mark.parametrize("envs", [["HalfCheetah-v4"], ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4"]])
def test_sweep_figures_fit_their_canvas_with_the_legend_outside_the_panels(envs, tmp_path, figures):
    # steps the authors evaluated too, so that their curves are drawn beside ours
    for env in envs:
        for variant, returns in MUJOCO_VARIANTS.items():
            for seed in (1, 2):
                write_run(tmp_path / "results", env, variant, seed, [r + seed for r in returns],
                          steps=(5000, 10000, 15000))
    aggregate.main(["--results", str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    assert set(figures) == {"curves_td3.png", *(f"ablations_td3_{env}.png" for env in envs)}
    for name, (fig, dpi) in figures.items():
        assert_readable(name, fig, dpi)



def test_the_input_grid_figure_draws_the_six_arms_and_fits_its_canvas(tmp_path, figures):
    arms = ["td3-plain", "td3-alh-a", "td3-plain-norm", "td3-alh-a-norm-m-raw", "td3-alh-a-norm",
            "td3-plain-constant-h"]
    for i, variant in enumerate(arms):
        for seed in (1, 2):
            write_run(tmp_path / "results", "HalfCheetah-v4", variant, seed, [i, 10 * i + seed, 20 * i],
                      steps=(5000, 10000, 15000))
    aggregate.main(["--results", str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    assert set(figures) == {"curves_td3.png", "curves_td3_inputs.png"}
    fig, dpi = figures["curves_td3_inputs.png"]
    labels = fig.legends[0].get_texts()
    # ours: every arm; the authors': the two arms they ran (TD3 and ALH-a), dashed
    assert {t.get_text() for t in labels} >= {f"{v} (2)" for v in arms}
    assert sum(", authors (" in t.get_text() for t in labels) == 2
    assert_readable("curves_td3_inputs.png", fig, dpi)

def test_offline_figures_fit_their_canvas_with_the_legend_outside_the_panels(tmp_path, figures):
    results = write_curves(tmp_path / "results", {**CURVES, **ABLATED})
    for seed in (1, 2):  # the longest dataset id of the paper's grid, for its panel titles
        write_offline_run(results, "alh-small/halfcheetah/medium-replay-v0", "alh-bc", seed, [10, 20, 30 + seed])
    aggregate.main(["--results", str(results), "--out", str(tmp_path / "out")])
    assert set(figures) == {"offline_curves.png", "offline_ablations.png", "offline_curves_authors.png"}
    for name, (fig, dpi) in figures.items():
        assert_readable(name, fig, dpi)


SAC_RUNS = {("sac", "non-bias", 1): ([0, 4, 8, 9], -1.0), ("sac-alh-g", "non-bias", 1): ([0, 5, 9, 9], -0.5),
            ("sac-alh-a", "non-bias", 1): ([1, 6, 9, 9], -0.5)}


@pytest.mark.parametrize("extra", [{}, SAC_RUNS], ids=["td3", "sac-beside-td3"])
def test_case_study_figures_fit_their_canvas_with_the_legend_outside_the_panels(extra, tmp_path, figures):
    for (agent, scheme, seed), (near_counts, ret) in {**FAKE_RUNS, **extra}.items():
        write_fake_run(tmp_path / "results", agent, scheme, seed, near_counts, ret)
    plot_case_study.main(["--results", str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    assert set(figures) == {"state_distribution_non-bias.png", "state_distribution_bias.png", "value_curves.png",
                            "eval_returns.png", "authors_curves.png"}
    for name, (fig, dpi) in figures.items():
        assert_readable(name, fig, dpi)


def test_the_overview_figure_of_the_committed_results_fits_its_canvas(tmp_path, figures):
    """The README's figure, drawn from the committed MuJoCo sweeps, the authors' runs and hand-made case-study runs:
    both MuJoCo panels hold ALH-g and ALH-a, ours and theirs, HalfCheetah's also the input grid's ALH-a, and the
    case-study panel an arrival rate per agent."""
    for (agent, scheme, seed), (near_counts, ret) in FAKE_RUNS.items():
        write_fake_run(tmp_path / "results", agent, scheme, seed, near_counts, ret)
    overview.main(["--out", str(tmp_path / "overview.png"), "--case-study", str(tmp_path / "results")])
    (fig, dpi), = figures.values()
    assert_readable("overview.png", fig, dpi)
    cheetah, hopper, arrivals = fig.axes[:3]
    # 2 variants x 3 steps x ours and theirs, each a point with its interval; on HalfCheetah ALH-a's 3 of the input grid
    assert [len(ax.containers) for ax in (cheetah, hopper)] == [15, 12]
    assert [t.get_text() for t in arrivals.get_yticklabels()] == ["TD3", "ALH-a"]  # the non-bias agents given


def test_the_readme_figure_drawn_from_the_committed_results_is_readable(tmp_path, figures):
    """The figure the README shows, from the committed results as they are: its arrival labels stay apart where
    ours and the authors' rates of an agent end near each other."""
    overview.main(["--out", str(tmp_path / "overview.png")])
    (fig, dpi), = figures.values()
    assert_readable("overview.png", fig, dpi)


def test_the_overview_titles_count_each_variants_seeds_when_a_sweep_is_part_way():
    """The seeds are said once per side when its variants have as many, else per variant (a sweep part way)."""
    seeds = {"ours": {"td3-plain": 9, "td3-alh-g": 8, "td3-alh-a": 8}, "authors'": {"td3-plain": 10, "td3-alh-a": 10}}
    assert overview.seed_counts(seeds) == "ours: TD3 9, ALH-g 8, ALH-a 8\nauthors' 10 seeds"


def test_the_action_figure_fits_its_canvas_with_the_legend_outside_the_panels(tmp_path, figures):
    from tests.test_case_study import ORIGIN

    for agent in ("td3-scaled", "alh-g-scaled", "alh-g-scaled-m-raw", "alh-a-no-adaptation-scaled"):
        for seed in (1, 2):
            write_fake_run(tmp_path / "results", agent, "non-bias", seed, [0, 3, 6, 9 * (seed == 1)], 1.0,
                           provenance=ORIGIN)
    plot_case_study.main(["--results", str(tmp_path / "results"), "--out", str(tmp_path / "out"), "--no-authors"])
    fig, dpi = figures["actions_non-bias.png"]
    assert_readable("actions_non-bias.png", fig, dpi)
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles[0] == "TD3 scaled\n1 at 480, 1 mostly at 240" and len(titles) == 4


def test_the_overview_draws_the_input_grids_raw_arms_as_family_r_tests_them():
    """HalfCheetah's squares are the input grid's raw ALH-a minus raw TD3, the differences of docs/mujoco.md's family
    R on the committed runs (ten seeds each side), and its ALH-g, which that grid does not run, is not drawn."""
    folder, _ = overview.RERUNS[ENV]
    curves = sweep_curves(overview.RESULTS / folder)[ENV]
    rows = overview.mujoco_differences(overview.RESULTS / folder, ENV, overview.mujoco_runs(), "HalfCheetah-v3",
                                       [100_000, 150_000])
    for variant, step, ours, _ in rows:
        if variant == "td3-alh-g":
            assert ours is None
            continue
        point, low, high, _ = difference_test(values_at(curves[variant], step), values_at(curves["td3-plain"], step))
        assert ours == pytest.approx((point, low, high, 10, 10))
