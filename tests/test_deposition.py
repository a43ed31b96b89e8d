"""Deposition models, the closed-form speed, golden section, stripe fit and CLI contract."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from stack.cli import main
from stack.deposition import (
    BetaModel,
    EllipticalBetaModel,
    GaussianModel,
    ParabolicModel,
    fit_stripe,
    model_from_name,
    objective,
    optimise_overlap,
    read_stripe_csv,
    speed_for_overlap,
)
from stack.deposition.overlap import objective_at_best_speed, period_profile
from stack.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "stripe_synthetic.csv"
ALL_MODELS = [
    ParabolicModel.paper(),
    BetaModel(radius_m=0.06, peak_rate_um_s=300.0, beta=3.2),
    GaussianModel(sigma_m=0.02, peak_rate_um_s=300.0),
    EllipticalBetaModel(across_radius_m=0.09, along_radius_m=0.03, beta_across=1.7),
]


def test_paper_model_values():
    m = ParabolicModel.paper()
    assert m.peak_rate_um_s == pytest.approx(240.0)  # 60² / 15
    # f(r) = (R² − r²)/15 with r in mm: at r = 30 mm, (3600 − 900)/15 = 180 µm/s
    assert m.rate_um_s(np.array(0.03), np.array(0.0)) == pytest.approx(180.0)
    assert m.rate_um_s(np.array(0.05), np.array(0.04)) == 0.0
    # J(0) = 4/3 · R³ / 15 µm·mm/s = 19200 µm·mm/s = 19.2 µm·m/s
    assert m.stripe_integral(np.array(0.0)) == pytest.approx(19.2)
    assert m.stripe_um(np.array([0.0]), 0.2)[0] == pytest.approx(96.0)
    assert m.flow_um_m2_s() == pytest.approx(math.pi * 0.06**4 * 1e6 / 30, rel=1e-6)


@pytest.mark.parametrize("model", ALL_MODELS, ids=lambda m: m.name)
def test_analytic_stripe_matches_quadrature(model):
    x = np.linspace(-model.extent_m[0] * 1.1, model.extent_m[0] * 1.1, 41)
    numeric = model.stripe_integral_numeric(x)
    assert np.allclose(model.stripe_integral(x), numeric, rtol=2e-3, atol=1e-3 * numeric.max())
    assert model.stripe_integral(np.array([model.extent_m[0] * 1.05]))[0] == pytest.approx(0.0)


@pytest.mark.parametrize("model", ALL_MODELS, ids=lambda m: m.name)
def test_rate_zero_outside_footprint(model):
    across, along = model.extent_m
    assert model.rate_um_s(np.array(across * 1.01), np.array(0.0)) == 0.0
    assert model.rate_um_s(np.array(0.0), np.array(along * 1.01)) == 0.0
    assert model.rate_um_s(np.array(0.0), np.array(0.0)) == pytest.approx(model.peak_rate_um_s)


def test_beta_two_is_the_paper_parabola():
    beta = BetaModel(radius_m=0.06, peak_rate_um_s=240.0, beta=2.0)
    x = np.linspace(-0.06, 0.06, 13)
    assert np.allclose(beta.stripe_integral(x), ParabolicModel.paper().stripe_integral(x))


def test_model_from_name_equal_flow():
    ref = ParabolicModel.paper().flow_um_m2_s()
    for name in ("beta", "gaussian", "elliptical"):
        assert model_from_name(name, 0.06).flow_um_m2_s() == pytest.approx(ref, rel=1e-3)


@pytest.mark.parametrize("model", ALL_MODELS, ids=lambda m: m.name)
def test_closed_form_speed_is_the_minimiser_in_v(model):
    for d in (0.2, 0.5, 0.8):
        overlap = d * model.across_extent_m
        v = speed_for_overlap(model, overlap, 50.0)
        e = objective(model, overlap, v, 50.0)
        assert e <= objective(model, overlap, v * 1.01, 50.0)
        assert e <= objective(model, overlap, v * 0.99, 50.0)


def test_closed_form_against_direct_minimisation_over_d_and_v():
    model = ParabolicModel.paper()
    result = optimise_overlap(model)
    direct = minimize(
        lambda p: objective(model, p[0] * 1e-3, p[1] * 1e-3, 50.0),
        x0=[30.0, 300.0],
        method="Nelder-Mead",
        options={"xatol": 1e-4, "fatol": 1e-9, "maxiter": 4000},
    )
    assert direct.x[0] == pytest.approx(result.overlap_m * 1e3, abs=0.05)
    assert direct.x[1] == pytest.approx(result.speed_m_s * 1e3, rel=1e-3)
    assert direct.fun == pytest.approx(result.objective_um2, rel=1e-4)


@pytest.mark.parametrize("model", ALL_MODELS, ids=lambda m: m.name)
def test_golden_section_against_dense_grid(model):
    result = optimise_overlap(model)
    grid = np.linspace(0.0, model.across_extent_m, 601)
    values = np.array([objective_at_best_speed(model, d, 50.0) for d in grid])
    assert result.objective_um2 <= values.min() + 1e-6 * max(1.0, values.min())
    assert result.overlap_m == pytest.approx(grid[values.argmin()], abs=grid[1] + 1e-5)


def test_paper_parameters_numbers():
    """Documented in docs/deposition.md: the stated model gives d = 47.0 mm, v = 370.8 mm/s."""
    r = optimise_overlap(ParabolicModel.paper(), 50.0, 10.0)
    assert r.overlap_m * 1e3 == pytest.approx(47.0, abs=0.05)
    assert r.spacing_m * 1e3 == pytest.approx(73.0, abs=0.05)
    assert r.speed_m_s * 1e3 == pytest.approx(370.75, abs=0.1)
    assert 47.5 < r.thickness_min_um < r.thickness_mean_um < r.thickness_max_um < 52.0
    assert r.within_tolerance_fraction == 1.0
    assert not r.overlap_at_search_bound


def test_speed_scales_inversely_with_target():
    a = optimise_overlap(ParabolicModel.paper(), 50.0)
    b = optimise_overlap(ParabolicModel.paper(), 25.0)
    assert b.overlap_m == pytest.approx(a.overlap_m, abs=1e-4)
    assert b.speed_m_s == pytest.approx(2 * a.speed_m_s, rel=1e-4)


def test_wide_elliptical_footprint_includes_every_reaching_stroke():
    model = EllipticalBetaModel(across_radius_m=0.09, along_radius_m=0.03, beta_across=1.2)
    p = period_profile(model, 0.04)  # 0.04 m spacing: each point sees ~5 strokes
    # film is periodic: the two ends of the period agree only if all strokes are included
    assert p.integral[0] == pytest.approx(p.integral[-1], rel=1e-9)
    single_pair = model.stripe_integral(p.offsets_m) + model.stripe_integral(p.offsets_m - 0.04)
    assert p.integral.mean() > 1.5 * single_pair.mean()


def test_gaussian_ends_on_search_bound_and_says_so():
    r = optimise_overlap(model_from_name("gaussian", 0.06))
    assert r.overlap_at_search_bound
    assert r.overlap_m == pytest.approx(0.06, abs=1e-4)


def test_stripe_fit_recovers_the_synthetic_parameters():
    measurement = read_stripe_csv(EXAMPLE, 0.300, 0.100)
    fit = fit_stripe(measurement, "beta")
    assert fit.model.radius_m == pytest.approx(0.065, rel=0.03)
    assert fit.model.beta == pytest.approx(2.6, rel=0.06)
    assert fit.model.peak_rate_um_s == pytest.approx(300.0, rel=0.03)
    assert fit.centre_offset_m == pytest.approx(0.0015, abs=5e-4)
    assert fit.rms_residual_um < 0.6  # the gauge noise is 0.5 µm


@pytest.mark.parametrize(
    "truth",
    [
        ParabolicModel(radius_m=0.055, peak_rate_um_s=210.0),
        GaussianModel(sigma_m=0.021, peak_rate_um_s=330.0),
        EllipticalBetaModel(across_radius_m=0.08, along_radius_m=0.03, beta_across=1.8),
    ],
    ids=lambda m: m.name,
)
def test_fit_recovers_noise_free_parameters(tmp_path, truth):
    x_mm = np.arange(-100.0, 100.1, 2.5)
    q = truth.stripe_um(x_mm * 1e-3, 0.25)
    csv = tmp_path / "stripe.csv"
    csv.write_text(
        "offset_mm,thickness_um\n" + "".join(f"{a},{b}\n" for a, b in zip(x_mm, q, strict=True))
    )
    fit = fit_stripe(read_stripe_csv(csv, 0.25), truth.name)
    for key, value in truth.params().items():
        if key in ("along_radius_m", "beta_along", "standoff_m", "cutoff_sigmas"):
            continue
        if key == "peak_rate_um_s" and truth.name == "elliptical":
            continue  # only peak · a · B(½, β_y) is observable from a stripe
        assert getattr(fit.model, key) == pytest.approx(value, rel=0.01), key
    assert fit.rms_residual_um < 0.05


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "empty"),
        ("x,y\n1,2\n", "header must be"),
        ("offset_mm,thickness_um\n1,abc\n", ":2: not a number"),
        ("offset_mm,thickness_um\n1,2,3\n", ":2: expected 2 columns"),
        ("offset_mm,thickness_um\n1,nan\n", ":2: non-finite"),
        ("offset_mm,thickness_um\n1,-2\n", ":2: negative thickness"),
        ("offset_mm,thickness_um\n1,2\n2,3\n", "at least 8"),
    ],
)
def test_malformed_stripe_csv(tmp_path, content, message):
    csv = tmp_path / "bad.csv"
    csv.write_text(content)
    with pytest.raises(ConfigError, match=message):
        read_stripe_csv(csv, 0.3)


def test_bad_model_parameters():
    with pytest.raises(ConfigError, match="radius_m"):
        ParabolicModel(radius_m=-0.01)
    with pytest.raises(ConfigError, match="beta"):
        BetaModel(beta=0.5)
    with pytest.raises(ConfigError, match="unknown deposition model"):
        model_from_name("airless")
    with pytest.raises(ConfigError, match="target"):
        optimise_overlap(ParabolicModel.paper(), target_um=0.0)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", "deposition", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )


def test_cli_json_contract():
    out = run_cli("--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for key in (
        "overlap_mm",
        "spacing_mm",
        "speed_mm_s",
        "thickness_min_um",
        "thickness_max_um",
        "thickness_mean_um",
        "thickness_std_um",
        "within_tolerance_fraction",
        "objective",
    ):
        assert isinstance(data[key], float | int), key
    assert data["overlap_mm"] == pytest.approx(47.0, abs=0.05)
    assert data["spacing_mm"] == pytest.approx(120.0 - data["overlap_mm"])
    assert data["speed_mm_s"] == pytest.approx(370.75, abs=0.1)


def test_cli_stripe_and_plot(tmp_path, capsys):
    plot = tmp_path / "film.png"
    code = main(
        [
            "deposition",
            "--model",
            "beta",
            "--stripe",
            str(EXAMPLE),
            "--stripe-speed-mm-s",
            "300",
            "--plot",
            str(plot),
            "--json",
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert data["stripe_fit"]["params"]["beta"] == pytest.approx(2.6, rel=0.06)
    assert plot.stat().st_size > 10_000
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*part"))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--radius-mm", "-5"], "--radius-mm must be a positive number"),
        (["--target-um", "0"], "--target-um must be a positive number"),
        (["--model", "airless"], "unknown model 'airless'"),
        (["--stripe", "nope.csv", "--stripe-speed-mm-s", "300"], "nope.csv: stripe file not found"),
        (["--stripe", "examples/stripe_synthetic.csv"], "needs --stripe-speed-mm-s"),
        (["--stripe-speed-mm-s", "300"], "without --stripe"),
    ],
)
def test_cli_bad_values_exit_nonzero_with_one_line(args, message):
    out = run_cli(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr


def test_cli_help():
    out = subprocess.run(
        [sys.executable, "-m", "stack.cli", "--help"], capture_output=True, text=True, cwd=ROOT
    )
    assert out.returncode == 0 and "deposition" in out.stdout
