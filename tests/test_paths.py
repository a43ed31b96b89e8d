"""Raster strokes, gun poses, seam tuning and the `spraystack paths` CLI on real meshes."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import run_in_process

from stack.deposition import ParabolicModel, optimise_overlap
from stack.errors import ConfigError
from stack.jobs.paths import load_strokes, plan_paths
from stack.scenario import PathsScenario, parse_scenario
from stack.surface.raster import RasterOptions, raster_patch
from stack.surface.segmentation import segment
from stack.surface.workpiece import load_workpiece

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
MODEL = ParabolicModel.paper()
OPT = optimise_overlap(MODEL)


@pytest.fixture(scope="module")
def plate_patches():
    return segment(load_workpiece("demo:plate"))


def neighbour_spacing(strokes):
    """Chord between the middles of consecutive strokes (≈ surface distance for 73 mm)."""
    out = []
    for a, b in zip(strokes[:-1], strokes[1:], strict=True):
        mid = a.surface_points[len(a.surface_points) // 2]
        out.append(np.linalg.norm(b.surface_points - mid, axis=1).min())
    return np.array(out)


def test_plate_raster_geometry(plate_patches):
    raster = raster_patch(plate_patches, 0, OPT.spacing_m, OPT.speed_m_s, MODEL)
    strokes = raster.strokes
    # 1.0 x 0.6 m plate: strokes along the 1 m side need ceil(600/73) + 1 = 10 strokes
    assert len(strokes) == 10
    assert abs(raster.direction[0]) == pytest.approx(1.0)
    assert np.allclose(neighbour_spacing(strokes), OPT.spacing_m, rtol=5e-3)
    lo, hi = plate_patches.workpiece.mesh.bounds
    ys = [s.surface_points[0, 1] for s in strokes]
    assert min(ys) <= lo[1] and max(ys) >= hi[1]  # the free edges lie inside the outer strokes
    for s in strokes:
        gap = s.points - s.surface_points
        assert np.allclose(np.linalg.norm(gap, axis=1), 0.1)
        assert np.allclose(s.axes, [0, 0, -1])
        step = np.linalg.norm(np.diff(s.points, axis=0), axis=1)
        assert step.max() <= 0.0101
        x_on = s.surface_points[s.valve_on, 0]
        # valve open over the plate plus one footprint radius of overspray, shut in the lead
        assert x_on.min() == pytest.approx(lo[0] - 0.06, abs=0.011)
        assert x_on.max() == pytest.approx(hi[0] + 0.06, abs=0.011)
        assert not s.valve_on[0] and not s.valve_on[-1]
        assert np.allclose(s.speed_m_s, OPT.speed_m_s)


def test_configured_direction_and_standoff(plate_patches):
    options = RasterOptions(direction=(0.0, 1.0, 0.0), standoff_mm=150)
    raster = raster_patch(plate_patches, 0, OPT.spacing_m, OPT.speed_m_s, MODEL, options)
    assert abs(raster.direction[1]) == pytest.approx(1.0)
    assert len(raster.strokes) == int(np.ceil(1.0 / OPT.spacing_m)) + 1
    s = raster.strokes[0]
    assert np.allclose(np.linalg.norm(s.points - s.surface_points, axis=1), 0.15)


@pytest.mark.parametrize(
    "raster, message",
    [
        ({"step_mm": 0}, "raster.step_mm: Input should be greater than or equal to 0.1"),
        (
            {"direction": [0, 0, 0]},
            "raster.direction: must be a non-zero 3-vector, got [0.0, 0.0, 0.0]",
        ),
        # step_mm: 1e-6 planned 1e9 poses a stroke
        ({"step_mm": 1e-6}, "raster.step_mm: Input should be greater than or equal to 0.1"),
        (
            {"angle_step_deg": 1e-9},
            "raster.angle_step_deg: Input should be greater than or equal to 0.1",
        ),
    ],
)
def test_bad_raster_options(raster, message):
    with pytest.raises(ConfigError) as exc:
        parse_scenario({"raster": raster}, "cell.yaml", model=PathsScenario)
    assert str(exc.value) == f"cell.yaml: {message}"


def test_pose_count_is_capped_before_allocating(plate_patches):
    # the plate raster has 1299 poses; the estimate is close, and refused above the cap
    with pytest.raises(ConfigError) as exc:
        raster_patch(
            plate_patches, 0, OPT.spacing_m, OPT.speed_m_s, MODEL, RasterOptions(max_poses=1000)
        )
    assert str(exc.value) == (
        "patch 0: about 1.32e+03 gun poses (10 strokes 73 mm apart, 1.28 m long including lead, "
        "at a 10 mm step) exceed the limit of 1,000 (raster.max_poses); check "
        "raster.step_mm and raster.lead_mm, the spray radius (it sets the spacing) and the "
        "part's units"
    )
    # a lead typed in µm: 10 m each side, 20 m a stroke, at the default cap
    with pytest.raises(ConfigError, match=r"about 2.04e\+07 gun poses .* limit of 2,000,000"):
        raster_patch(
            plate_patches, 0, OPT.spacing_m, OPT.speed_m_s, MODEL, RasterOptions(lead_mm=1e7)
        )
    # a spacing off by orders of magnitude is refused before its strokes are laid
    with pytest.raises(ConfigError, match=r"about 7.74e\+10 gun poses \(600000002 strokes"):
        raster_patch(plate_patches, 0, 1e-9, OPT.speed_m_s, MODEL)
    raster = raster_patch(
        plate_patches, 0, OPT.spacing_m, OPT.speed_m_s, MODEL, RasterOptions(max_poses=1400)
    )
    assert sum(len(s.points) for s in raster.strokes) == 1299


def test_plan_cli_refuses_a_step_typo_in_one_line(tmp_path):
    # raster.step_mm: 1e-6 had `spraystack plan` killed for memory at 24 GB
    text = (ROOT / "sim_configs" / "plate.yaml").read_text()
    assert "step_mm: 10," in text
    (tmp_path / "cell.yaml").write_text(text.replace("step_mm: 10,", "step_mm: 1e-6,"))
    res = run_in_process(
        "plan", str(tmp_path / "cell.yaml"), "--json", "--out", str(tmp_path / "o"), cwd=ROOT
    )
    assert res.returncode == 2
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("spraystack plan: error: ") and line.endswith(
        "cell.yaml: raster.step_mm: Input should be greater than or equal to 0.1"
    ), line
    assert not (tmp_path / "o").exists()


def test_hood_strokes_are_evenly_spaced_on_the_surface():
    patches = segment(load_workpiece("demo:hood"))
    raster = raster_patch(patches, 0, OPT.spacing_m, OPT.speed_m_s, MODEL)
    inner = [s for s in raster.strokes if s.valve_on.mean() > 0.5][1:-1]
    assert np.allclose(neighbour_spacing(inner), OPT.spacing_m, rtol=0.02)
    # gun axis along -n: on a crowned hood the axes tilt, but stay unit and opposite normals
    for s in raster.strokes:
        assert np.allclose(np.linalg.norm(s.axes, axis=1), 1.0)
        assert np.allclose(s.points - s.surface_points, -0.1 * s.axes)


@pytest.fixture(scope="module")
def hood_result():
    return plan_paths(PathsScenario(), part="demo:hood")


def test_hood_coating_target(hood_result):
    c = hood_result.coating
    assert c.samples.samples == 200
    assert c.samples.within_tolerance_fraction >= 0.98
    assert 47.0 < c.samples.mean < 53.0
    assert c.vertices.within_tolerance_fraction >= 0.98


@pytest.fixture(scope="module")
def compound_result():
    return plan_paths(PathsScenario(), part="demo:compound")


def test_compound_five_patches_and_seam_tuning(compound_result):
    r = compound_result
    assert len(r.patches) == 5
    assert {s.patch for s in r.strokes} == set(range(5))
    t = r.seam_tuning
    assert t is not None and t.zone_samples > 0
    before_dev = max(50 - t.band_before[0], t.band_before[2] - 50)
    after_dev = max(50 - t.band_after[0], t.band_after[2] - 50)
    assert abs(t.band_after[1] - 50) <= abs(t.band_before[1] - 50) + 0.5
    assert after_dev < before_dev
    band = r.coating.seam_band
    assert band is not None and abs(band.mean - 50) < 3.0
    assert r.coating.samples.within_tolerance_fraction >= 0.9
    # poses away from seams keep the optimised speed; seam poses were re-timed
    speeds = np.concatenate([s.speed_m_s for s in r.strokes])
    assert speeds.min() < OPT.speed_m_s * 0.95 or speeds.max() > OPT.speed_m_s * 1.05


def run_cli(*args, cwd=ROOT):
    return run_in_process("paths", *args, cwd=cwd)


def test_cli_json_and_outputs(paths_plate):
    """`spraystack paths demo:plate --json`, run once per session (conftest)."""
    out, data = paths_plate
    assert data["patches"] == 1 and data["strokes"] == 10
    assert data["poses"] > 1000 and 10.0 < data["spray_length_m"] < 12.5
    t = data["thickness_um"]
    assert set(t) >= {"mean", "min", "max", "std", "within_tolerance_fraction", "samples"}
    assert t["samples"] == 200 and t["within_tolerance_fraction"] == 1.0
    for name in (
        "patches.png",
        "strokes.npz",
        "strokes.json",
        "thickness_map.png",
        "thickness_hist.png",
        "coating.json",
        "summary.json",
    ):
        assert (out / name).stat().st_size > 100, name
    strokes = load_strokes(out / "strokes.npz")
    assert len(strokes) == 10 and sum(len(s.points) for s in strokes) == data["poses"]
    coating = json.loads((out / "coating.json").read_text())
    assert len(coating["sample_film_um"]) == 200
    assert [p.name for p in out.parent.iterdir()] == [out.name]  # no staging left behind


def test_cli_real_cad_mesh_in_mm(tmp_path):
    mesh = DATA / "block_pocket_mm.stl"
    res = run_cli(str(mesh), "--units", "mm", "--no-subdivide", "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "--no-subdivide" in res.stderr  # CAD STL: long facets
    res = run_cli(str(mesh), "--units", "mm", "--out", str(tmp_path / "o"), "--json")
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    assert any(n.startswith("refined automatically") for n in data["notes"])
    assert data["patches"] >= 1 and data["strokes"] >= 2
    assert data["thickness_um"]["samples"] == 200


def test_cli_sheet_metal_in_metres(tmp_path):
    res = run_cli(str(DATA / "panel_bent_m.ply"), "--out", str(tmp_path / "o"), "--json")
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    assert data["thickness_um"]["within_tolerance_fraction"] > 0.8


@pytest.mark.parametrize(
    "args, message",
    [
        (["nope.stl"], "nope.stl"),
        ([str(DATA / "corrupt.stl")], "corrupt.stl"),
        ([str(DATA / "nan_vertices.obj")], "NaN"),
        (["demo:teapot"], "unknown demo part"),
    ],
)
def test_cli_bad_meshes(tmp_path, args, message):
    out = tmp_path / "o"
    res = run_cli(*args, "--out", str(out))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert not out.exists() and not list(tmp_path.glob(".*"))


def test_cli_bad_config(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("raster:\n  standoff_mm: -5\n")
    res = run_cli("demo:plate", "--config", str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert "raster.standoff_mm" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    cfg.write_text("rastr: {}\n")
    res = run_cli("demo:plate", "--config", str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "rastr" in res.stderr
    cfg.write_text("raster: [1, 2\n")
    res = run_cli("demo:plate", "--config", str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "c.yaml" in res.stderr


def test_config_validation_messages():
    with pytest.raises(ConfigError, match="paint.model"):
        parse_scenario({"paint": {"model": "airless"}}, model=PathsScenario)
    cfg = parse_scenario({"workpiece": {"spray_side": [0, 0, 1]}}, model=PathsScenario)
    assert cfg.workpiece.spray_side == [(0.0, 0.0, 1.0)]


def test_cli_inch_stl_without_flags_states_units_and_sides(tmp_path):
    """Issue 21: a 5 x 2.5 x 1.4 in block written without units plans as inches, and the
    text output names the units (with those ruled out) and the sides in one line each."""
    from stack.surface.corpus import write_corpus

    (part,) = write_corpus(tmp_path, ("inch_block",))
    res = run_cli(part.path, "--out", str(tmp_path / "o"))
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    (units,) = [line for line in lines if "(guessed" in line]  # once: not again as a note
    (sides,) = [line for line in lines if line.startswith("spray sides ")]
    assert units.startswith("units         in (guessed: the part is 127 mm across; ruled out")
    assert "m (5 m: larger than the 2.5 m workspace)" in units
    assert sides.split(None, 2)[2].startswith("+z 0.005161 m^2 (chosen: the part's large faces")
    coating = json.loads((tmp_path / "o" / "coating.json").read_text())
    assert coating["units"] == "in"
    assert [s["label"] for s in coating["spray_sides"]] == ["+z"]
    # the pocket floor (an island below the minimum patch area) is left unpainted
    assert coating["spray_sides"][0]["area_m2"] == pytest.approx(
        0.127 * 0.0635 - 0.0762 * 0.0381, abs=1e-6
    )
    assert coating["area"]["in_tolerance_area_fraction"] >= 0.95


def test_cli_refuses_a_file_whose_size_does_not_tell_its_units(tmp_path):
    path = tmp_path / "ambiguous.stl"
    # 100 mm is not larger than the 120 mm spot, 2.54 m (in) and 100 m exceed the workspace
    trimesh.creation.box((100.0, 40.0, 10.0)).export(path)
    res = run_cli(str(path), "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0
    assert "the file has no units and its size does not tell them" in res.stderr
    assert "pass --units (workpiece.units)" in res.stderr
    assert not (tmp_path / "o").exists()
