"""Every notebook runs top to bottom at a reduced size (parameters injected after the cell tagged
"parameters", as papermill does), and the committed notebooks carry no outputs."""
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
PHYSICS = str(NOTEBOOKS.parent / "benchmarks" / "results" / "families-physics-gpu-h200.json")
TINY = {
    "tour.ipynb": dict(shape=(60, 80), scenes=("center_wrinkle",), backend="numpy", bins=16, windows=(15, 65)),
    "sweep.ipynb": dict(scene_source="sample", sample_names=("center_wrinkle", "high_flat"), seeds=1,
                        shape=(60, 80), backend="numpy", windows=(33,), votings=("hard",), joints=(True, False),
                        bins=16, other_strategies=("highest",)),
    "learned_vs_hand.ipynb": dict(scene_source="sample", seeds=1, limit=2, shape=(60, 80), backend="numpy",
                                  strategies=("highest", "convexity")),
    # 96 x 128: smaller frames leave the cloth segmentation empty (tests/test_family_eval.py)
    "families.ipynb": dict(families=("plateau", "crumpled"), limit=1, shape=(96, 128), backend="numpy",
                           strategies=("highest", "graspability"), physics_results=PHYSICS),
}


def all_notebooks():
    return sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))


def test_every_notebook_has_a_reduced_size_and_a_parameters_cell():
    assert set(all_notebooks()) == set(TINY), "add the new notebook's tiny parameters to TINY"
    for name in all_notebooks():
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
        assert len(tagged) == 1, f"{name}: exactly one cell tagged 'parameters'"
        first_code = next(i for i, c in enumerate(nb.cells) if c.cell_type == "code")
        assert tagged[0] == first_code, f"{name}: the parameters cell must be the first code cell"
        params = {}
        exec(nb.cells[tagged[0]].source, {}, params)  # plain assignments only
        assert set(TINY[name]) <= set(params), f"{name}: TINY sets unknown parameters {set(TINY[name]) - set(params)}"


@pytest.mark.parametrize("name", all_notebooks())
def test_committed_notebook_has_no_outputs(name):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    for c in nb.cells:
        if c.cell_type == "code":
            assert c.outputs == [] and c.execution_count is None, f"{name}: strip outputs before committing"


def _execute_at_reduced_size(name, tmp_path):
    """The notebook executed with TINY's parameters injected after its parameters cell."""
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    i = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    inject = dict(TINY[name])
    if "out" in [line.split("=")[0].strip() for line in nb.cells[i].source.splitlines()]:
        inject["out"] = str(tmp_path / "table.csv")
    cell = nbformat.v4.new_code_cell("\n".join(f"{k} = {v!r}" for k, v in inject.items()))
    cell.metadata["tags"] = ["injected-parameters"]
    nb.cells.insert(i + 1, cell)
    client = nbclient.NotebookClient(nb, timeout=240, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on any error
    return nb


def _check_families(nb):
    """At TINY's 96 x 128 every scene of the reduced run has a chosen pixel (at 60 x 80 the colour
    segmentation finds no cloth in these sampled views), and the report holds each family and "all"."""
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    tiny = TINY["families.ipynb"]
    n = len(tiny["families"]) * tiny["limit"] * len(tiny["strategies"])
    assert f"{n} grasps chosen:" in text and ", 0 without a pixel" in text, text
    tables = "".join(o["data"].get("text/markdown", "") for c in nb.cells if c.cell_type == "code"
                     for o in c.outputs if "data" in o)
    for fam in (*tiny["families"], "all"):
        assert f"**{fam}**" in tables, fam
    assert f"0 of {n} chosen grasps have a stored verdict" in text  # 96 x 128: no stored pixel matches


# What a notebook's reduced run must show beyond running and drawing (checked on the same execution).
CHECKS = {"families.ipynb": _check_families}


@pytest.mark.parametrize("name", all_notebooks())
def test_notebook_runs_at_reduced_size(name, tmp_path):
    nb = _execute_at_reduced_size(name, tmp_path)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    images = sum(1 for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {}))
    assert images >= 1, f"{name}: no figure was drawn"
    if name in CHECKS:
        CHECKS[name](nb)


def test_sweep_notebook_runs_on_a_stored_scene_set(tmp_path):
    """The sweep notebook reads a stored scene set through the public wrinkle_jax.load_scene_set (it used
    the private _src.cloth.sceneset) and labels windows in pixels of the frame."""
    pytest.importorskip("warp")
    nb = nbformat.read(NOTEBOOKS / "sweep.ipynb", as_version=4)
    assert not any("_src" in c.source for c in nb.cells)
    i = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    inject = dict(TINY["sweep.ipynb"], scene_source="p48s8", limit=2, out=str(tmp_path / "table.csv"))
    cell = nbformat.v4.new_code_cell("\n".join(f"{k} = {v!r}" for k, v in inject.items()))
    nb.cells.insert(i + 1, cell)
    nbclient.NotebookClient(nb, timeout=240, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "2 scenes x" in text
    table = (tmp_path / "table.csv").read_text()
    assert "hard w5" in table and "w33" not in table  # window 33 at 480 x 640 is 5 px at 60 x 80


@pytest.mark.parametrize("hand, key, others", [("three_finger", "with_support_floor", ("reweighted", "learned_nofeatures")),
                                              ("parallel_jaw", "parallel_jaw", ())])
def test_families_notebook_reports_the_stored_hand_verdicts_of_its_picks(tmp_path, hand, key, others):
    """At the stored runs' size and cameras the notebook's picks are the judged ones: the hand's table
    shows the stored verdicts of the hand asked for (plateau's first 5 held-out scenes, the paper's
    measure: the hands differ on pl180004; for the fingers also `reweighted` and `learned_nofeatures`
    with the shipped weights, whose verdicts are in key every_strategy)."""
    pytest.importorskip("warp")
    import json

    nb = nbformat.read(NOTEBOOKS / "families.ipynb", as_version=4)
    i = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    inject = dict(families=("plateau",), limit=5, shape=(240, 320), backend="warp", cameras=True,
                  strategies=("wrinkledness",) + others, wrinkledness_variants=("2D hard w33",),
                  physics_results=PHYSICS, hand=hand)
    nb.cells.insert(i + 1, nbformat.v4.new_code_cell("\n".join(f"{k} = {v!r}" for k, v in inject.items())))
    nbclient.NotebookClient(nb, timeout=240, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    chosen = 5 * (1 + len(others))
    assert f"{chosen} of {chosen} chosen grasps have a stored verdict of the hand ({hand})" in text, text
    tables = "".join(o["data"].get("text/markdown", "") for c in nb.cells if c.cell_type == "code"
                     for o in c.outputs if "data" in o)
    assert "plateau (5, physics)" in tables
    stored = json.load(open(PHYSICS))
    lifted = {g["scene_id"]: g["physics"] for g in stored[key]["grasps"]["plateau"]
              if g["strategy"] == "wrinkledness 2D hard w33"}
    n = sum(lifted[f"pl18000{i}"] for i in range(5))
    assert n == {"three_finger": 3, "parallel_jaw": 2}[hand]  # pl180004: the fingers lift, the jaw does not
    assert f"| wrinkledness 2D hard w33 | {n}/5 = {20.0 * n:.1f} %" in tables, tables
    for s in others:  # reweighted takes the box's top on these five: the hand closes on nothing
        m = sum(g["physics"] for g in stored["every_strategy"]["grasps"]["plateau"]
                if g["strategy"] == s and g["scene_id"] < "pl180005")
        assert f"| {s} | {m}/5 = {20.0 * m:.1f} %" in tables, tables


def test_families_notebook_uses_the_public_report_functions():
    """The families notebook reaches the family evaluation through wrinkle_jax.evaluate (no _src import),
    whose re-exports are the library's own functions, the ones benchmarks/evaluate_families.py runs."""
    from wrinkle_jax import evaluate
    from wrinkle_jax._src import family_eval, report

    nb = nbformat.read(NOTEBOOKS / "families.ipynb", as_version=4)
    assert not any("_src" in c.source for c in nb.cells if c.cell_type == "code")
    for name, src in (("family_items", family_eval), ("load_verdicts", family_eval), ("stored_physics", family_eval),
                      ("family_report", report),
                      ("family_table", report),
                      ("overview_table", report), ("rows_from_sweep", report), ("strategy_name", report)):
        assert name in evaluate.__all__ and getattr(evaluate, name) is getattr(src, name), name
    assert evaluate.strategy_name("wrinkledness 2D hard w7 (w33 at 480x640)") == "wrinkledness 2D hard w33"

