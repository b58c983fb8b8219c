"""Evaluate every grasp strategy over a scene set: `python -m wrinkle_jax.evaluate --help`.

Success rate with a 95 % Wilson interval, distance of the chosen point to the nearest graspable one,
time per scene, a table and a figure; the paper's five cases with each strategy's choice (figure 4).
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

__all__ = [
    "PAPER_VARIANTS",
    "Unavailable",
    "average_precision",
    "evaluate",
    "main",
    "markdown_table",
    "paper_case_items",
    "plot_cases",
    "plot_summary",
    "scene_items",
    "strategy_settings",
    "summarize",
    "wilson_interval",
]

if __name__ == "__main__":
    sys.exit(main())
