"""Evaluate every grasp strategy over a scene set: `python -m wrinkle_jax.evaluate --help`.

Success rate with a 95 % Wilson interval, distance of the chosen point to the nearest graspable one,
time per scene, a table and a figure; the paper's five cases with each strategy's choice (figure 4).
The scene families' report (benchmarks/evaluate_families.py): `family_items` makes sweep items of
ClothScenes (cloth.load_family_set), `rows_from_sweep` turns the sweep's rows into report rows,
`family_report` gives per family success with 95 % intervals and the paired test to "highest",
`overview_table` and `family_table` its Markdown; `strategy_name` a setting's name in the report;
`load_verdicts` the hand's stored verdicts (a results file's, or a cut run's) keyed by scene and pixel,
`stored_physics` those of a sweep's chosen pixels, for `rows_from_sweep`.
"""
import sys

from ._src.evaluate import (
    PAPER_VARIANTS,
    Unavailable,
    average_precision,
    evaluate,
    main,
    markdown_table,
    paper_case_items,
    plot_cases,
    plot_summary,
    scene_items,
    strategy_settings,
    summarize,
    wilson_interval,
)
from ._src.family_eval import family_items, load_verdicts, stored_physics
from ._src.report import family_report, family_table, overview_table, rows_from_sweep, strategy_name

__all__ = [
    "PAPER_VARIANTS",
    "Unavailable",
    "average_precision",
    "evaluate",
    "family_items",
    "family_report",
    "family_table",
    "load_verdicts",
    "main",
    "markdown_table",
    "overview_table",
    "paper_case_items",
    "plot_cases",
    "plot_summary",
    "rows_from_sweep",
    "scene_items",
    "strategy_name",
    "stored_physics",
    "strategy_settings",
    "summarize",
    "wilson_interval",
]

if __name__ == "__main__":
    sys.exit(main())
