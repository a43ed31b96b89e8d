"""Issue 14 corpus: real part kinds plan without flags, fallbacks say what they did."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stack.jobs.paths import plan_paths, staged_directory, write_paths_outputs
from stack.scenario import PathsScenario, parse_scenario
from stack.surface.corpus import NO_FLAG_KINDS, write_corpus


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    parts = write_corpus(tmp_path_factory.mktemp("corpus"), ("bracket", "tray", "sharp_panel"))
    return {p.name: p for p in parts}


def _plan(part):
    return plan_paths(
        parse_scenario(part.config, part.name, model=PathsScenario),
        part=part.path,
        units=part.units,
    )


def test_small_part_is_painted_by_whole_part_passes_not_refused(corpus, tmp_path):
    result = _plan(corpus["bracket"])
    notes = result.summary()["notes"]
    assert result.patches.whole_part and len(result.patches) == 1
    assert any("whole-part passes" in n for n in notes)
    assert any(n.startswith("refined automatically") for n in notes)
    # straight passes from one plane, overspray included: the spot is larger than the part
    guns = np.vstack([s.points for s in result.strokes])
    assert np.ptp(guns[:, 2]) < 1e-9
    assert result.coating.samples.within_tolerance_fraction >= 0.9
    with staged_directory(tmp_path / "o") as out:
        write_paths_outputs(result, out)
    coating = json.loads((tmp_path / "o" / "coating.json").read_text())
    assert any("whole-part passes" in n for n in coating["notes"])
    assert 0.05 < coating["transfer_efficiency"] < 0.5  # most paint goes past a small part
    assert coating["film_sprayed_ml"] > coating["film_on_part_ml"] > 0


def test_tray_is_painted_on_both_faces(corpus):
    result = _plan(corpus["tray"])
    normals = np.array([p.normal for p in result.patches])
    assert (normals[:, 2] > 0.99).sum() == 1 and (normals[:, 2] < -0.99).sum() == 1
    axes = np.vstack([s.axes[s.valve_on] for s in result.strokes])
    assert (axes[:, 2] < -0.99).any() and (axes[:, 2] > 0.99).any()  # guns above and below
    assert result.coating.samples.within_tolerance_fraction >= 0.95
    assert result.coating.samples.min >= 25.0
    assert any("left unpainted (0.00338 m^2)" in n for n in result.summary()["notes"])


def test_coarse_sharp_panel_is_refined_and_judged_over_its_area(corpus):
    result = _plan(corpus["sharp_panel"])
    area = result.coating.area
    assert result.workpiece.repairs["subdivided_faces"] > 0
    assert result.coating.samples.within_tolerance_fraction >= 0.95
    assert area.in_tolerance >= 0.99
    assert area.min_um <= result.coating.vertex_film_um.min() and area.samples == 5000
    assert area.area_m2 == pytest.approx(result.workpiece.paintable_area_m2, rel=1e-6)


@pytest.mark.slow
def test_glb_assembly_hides_covered_faces_and_plans(tmp_path):
    (part,) = write_corpus(tmp_path, ("assembly",))
    result = _plan(part)
    notes = result.summary()["notes"]
    assert any("hidden by other parts of the workpiece" in n for n in notes)
    assert result.coating.samples.within_tolerance_fraction >= part.min_in_tolerance
    assert result.coating.samples.min >= 25.0


def test_hood_nose_corners_get_full_film():
    """The valve stays open one spray radius past the real (curved) edge, so the corners of
    the bowed nose are not starved (they had 16.6 µm when the extension was measured from
    where the stroke's plane section left the front edge)."""
    result = plan_paths(PathsScenario(), part="demo:hood")
    area = result.coating.area
    assert area.in_tolerance >= 0.999 and area.min_um >= 45.0
    assert area.std_um <= 1.5


#: issue 21: kind -> (units chosen, spray sides chosen)
NO_FLAGS = {
    "on_edge": ("mm (guessed", ["+y", "-y"]),
    "inch_block": ("in (guessed", ["+z"]),
    "crease": ("m (guessed", ["+z"]),
    "perforated": ("mm (guessed", ["[-0.15, 0.31, -0.94]", "[0.15, -0.31, 0.94]"]),
    "truck": ("m (from the file and Y-up", ["+x", "+y", "+z", "-x", "-y"]),
}


@pytest.mark.parametrize(
    "kind",
    [pytest.param(k, marks=pytest.mark.slow) if k == "truck" else k for k in NO_FLAG_KINDS],
)
def test_public_mesh_kinds_plan_with_no_flags(kind, tmp_path):
    """Issue 21: each kind plans with no units and no spray side to >= 95 % of its painted
    area in 50 +- 10 µm, the units and sides it chose stated in one line each."""
    (part,) = write_corpus(tmp_path, (kind,))
    result = plan_paths(PathsScenario(), part=part.path)
    units, sides = NO_FLAGS[kind]
    summary = result.summary()
    assert summary["units_line"].startswith(units) and summary["units"] == part.units
    assert sorted(s["label"] for s in summary["spray_sides"]) == sides
    assert all(s["area_m2"] > 0 for s in summary["spray_sides"])
    assert "\n" not in summary["units_line"] + summary["sides_line"]
    assert result.coating.area.in_tolerance >= 0.95
    assert not any(n.startswith("spray side") and "sees only" in n for n in summary["notes"])


def test_on_edge_sheet_with_the_old_default_side_is_noted(tmp_path):
    """The sheet on edge with spray_side +z given: the rim is all +z sees, and one note says
    which side would see most."""
    (part,) = write_corpus(tmp_path, ("on_edge",))
    cfg = parse_scenario({"workpiece": {"spray_side": [0, 0, 1]}}, model=PathsScenario)
    result = plan_paths(cfg, part=part.path)
    (note,) = [n for n in result.summary()["notes"] if "sees only" in n]
    assert note.startswith("spray side +z sees only 0.00") and "y would see most" in note
