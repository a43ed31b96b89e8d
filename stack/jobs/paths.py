"""The planning chain as functions: workpiece → patches → strokes → predicted coating.

`spraystack paths` runs :func:`plan_paths` and writes :func:`write_paths_outputs`; later
stages (`plan`) start from the same :class:`PathsResult`.
"""

from __future__ import annotations

import json
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stack.deposition import (
    DepositionModel,
    OverlapResult,
    fit_stripe,
    model_from_name,
    optimise_overlap,
    read_stripe_csv,
)
from stack.deposition.models import at_standoff
from stack.errors import ConfigError, MeshError
from stack.io import save_figure_atomic, write_json_atomic
from stack.scenario import PathsScenario
from stack.surface.coating import (
    AreaFilm,
    SprayProgram,
    ThicknessStats,
    area_samples,
    even_surface_samples,
    plot_thickness_histogram,
    plot_thickness_map,
    predict_thickness,
)
from stack.surface.raster import (
    SeamTuning,
    Stroke,
    program_from_strokes,
    raster_patch,
    shut_valve_where_blocked,
    tune_seam_speeds,
)
from stack.surface.segmentation import Patches, segment
from stack.surface.workpiece import Workpiece, load_workpiece

MM = 1e-3
STROKES_FORMAT = "spray-stack/strokes"
STROKES_VERSION = 1


@dataclass
class CoatingCheck:
    """Predicted film at every painted vertex and at evenly spread gauge points."""

    vertex_ids: np.ndarray
    vertex_film_um: np.ndarray
    sample_points: np.ndarray
    sample_normals: np.ndarray
    sample_film_um: np.ndarray
    vertices: ThicknessStats
    samples: ThicknessStats
    seam_band: ThicknessStats | None
    area: AreaFilm | None = None  # over the whole painted surface
    area_points: np.ndarray | None = None  # the uniform area samples it was judged at
    area_normals: np.ndarray | None = None
    sprayed_ml: float = 0.0  # film volume the gun sprayed (flow x valve-open time)
    volume_solids: float = 1.0

    @property
    def transfer_efficiency(self) -> float:
        """Paint on the painted surface ÷ paint sprayed (the rest goes past edges, through
        holes and onto faces not painted)."""
        if self.area is None or self.sprayed_ml <= 0:
            return 0.0
        return self.area.film_on_part_ml / self.sprayed_ml

    def paint_json(self) -> dict:
        """Film over the painted area, paint used and transfer efficiency, JSON-ready."""
        on_part = self.area.film_on_part_ml if self.area is not None else 0.0
        return {
            "area": None if self.area is None else self.area.to_json(),
            "transfer_efficiency": self.transfer_efficiency,
            "film_sprayed_ml": self.sprayed_ml,
            "film_on_part_ml": on_part,
            "film_lost_ml": self.sprayed_ml - on_part,
            "paint_used_ml": self.sprayed_ml / self.volume_solids,
            "volume_solids": self.volume_solids,
        }


@dataclass
class PathsResult:
    config: PathsScenario
    workpiece: Workpiece
    patches: Patches
    model: DepositionModel  # at its reference standoff (coating applies the corrections)
    overlap: OverlapResult  # optimised for the raster's standoff
    strokes: list[Stroke]
    seam_tuning: SeamTuning | None
    coating: CoatingCheck | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def poses(self) -> int:
        return int(sum(len(s.points) for s in self.strokes))

    @property
    def spray_length_m(self) -> float:
        """Gun travel with the valve open."""
        total = 0.0
        for s in self.strokes:
            seg = np.linalg.norm(np.diff(s.points, axis=0), axis=1)
            total += float(seg[s.valve_on[1:] & s.valve_on[:-1]].sum())
        return total

    def summary(self) -> dict:
        wp = self.workpiece
        painted = self.patches.face_patch >= 0
        out = {
            "part": wp.source,
            "units": wp.source_units,
            "units_line": wp.units_line,
            "spray_sides": [side.to_json() for side in wp.sides(painted)],
            "sides_line": wp.sides_line(painted),
            "patches": len(self.patches),
            "strokes": len(self.strokes),
            "poses": self.poses,
            "spray_length_m": self.spray_length_m,
            "overlap_mm": self.overlap.overlap_m / MM,
            "spacing_mm": self.overlap.spacing_m / MM,
            "speed_mm_s": self.overlap.speed_m_s / MM,
            "standoff_mm": self.config.raster.standoff_mm,
        }
        if self.coating is not None:
            out["thickness_um"] = self.coating.samples.to_json()
            out["thickness_um_vertices"] = self.coating.vertices.to_json()
            if self.coating.seam_band is not None:
                out["thickness_um_seam_band"] = self.coating.seam_band.to_json()
            out["coating"] = self.coating.paint_json()
        if self.seam_tuning is not None:
            t = self.seam_tuning
            out["seam_tuning"] = {
                "poses_retimed": t.zone_samples,
                "band_before_um": dict(zip(("min", "mean", "max"), t.band_before, strict=True)),
                "band_after_um": dict(zip(("min", "mean", "max"), t.band_after, strict=True)),
                "speed_range_mm_s": [v / MM for v in t.speed_range],
            }
        out["seconds"] = {k: round(v, 4) for k, v in self.seconds.items()}
        out["notes"] = list(self.workpiece.notes) + list(self.patches.notes) + self.notes
        return out


def load_part(
    cfg: PathsScenario,
    model: DepositionModel,
    part: str | None = None,
    units: str | None = None,
    workspace_m=None,
) -> tuple[Workpiece, list[str]]:
    """The workpiece as the config places it (and the warnings its loading raised).

    ``workspace_m`` (m, or a callable giving it: the robot's, for `plan`) bounds the size a
    file without units may have when they are guessed (default: ``DEFAULT_WORKSPACE_M``)."""
    wcfg = cfg.workpiece
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        workpiece = _load_workpiece(
            part if part is not None else wcfg.mesh,
            units=units or wcfg.units,
            pose=wcfg.pose.as_dict(),
            spray_side=wcfg.spray_side,
            fixture_side=wcfg.fixture_side,
            max_spray_angle_deg=wcfg.max_spray_angle_deg,
            spray_radius_m=max(model.extent_m),
            subdivide=wcfg.subdivide,
            occlusion=wcfg.occlusion,
            workspace_m=workspace_m,
        )
    return workpiece, [str(w.message) for w in caught]


def deposition_model(cfg: PathsScenario) -> DepositionModel:
    """The configured model, fitted to a stripe test when one is given."""
    paint = cfg.paint
    if paint.stripe is not None:
        stripe = paint.stripe
        measurement = read_stripe_csv(stripe.file, stripe.speed_m_s, stripe.standoff_m)
        return fit_stripe(measurement, paint.model).model
    try:
        return model_from_name(paint.model, paint.radius_m, **paint.params)
    except TypeError as exc:
        raise ConfigError(f"paint.params: {exc}") from None


@contextmanager
def _timed(seconds: dict[str, float], key: str):
    t0 = time.perf_counter()
    yield
    seconds[key] = seconds.get(key, 0.0) + time.perf_counter() - t0


def plan_paths(
    cfg: PathsScenario,
    part: str | None = None,
    units: str | None = None,
    progress: bool = False,
    workspace_m=None,
) -> PathsResult:
    """Run workpiece → patches → strokes (→ seam tuning) → coating check.

    ``part`` (a path as the user typed it, or ``demo:NAME``) overrides the scenario's mesh.
    """
    from tqdm import tqdm

    seconds: dict[str, float] = {}
    notes: list[str] = []
    with _timed(seconds, "deposition"):
        model = deposition_model(cfg)
        standoff = cfg.raster.standoff_m
        overlap = optimise_overlap(
            at_standoff(model, standoff), cfg.paint.target_um, cfg.paint.tolerance_um
        )
    with _timed(seconds, "workpiece"):
        workpiece, caught = load_part(cfg, model, part, units, workspace_m)
    notes += [w for w in caught if w not in workpiece.notes]
    with _timed(seconds, "segmentation"):
        # "spray": a strip narrower than the spray spot cannot carry a raster of its own
        patches = segment(workpiece, cfg.segmentation.for_spray(2.0 * model.extent_m[0]))
    options = cfg.raster
    strokes: list[Stroke] = []
    with _timed(seconds, "raster"):
        for i in tqdm(range(len(patches)), desc="raster", unit="patch", disable=not progress):
            scaled = at_standoff(model, standoff)
            raster = raster_patch(patches, i, overlap.spacing_m, overlap.speed_m_s, scaled, options)
            strokes.extend(raster.strokes)
        strokes, shut = shut_valve_where_blocked(strokes, workpiece.mesh, standoff)
        if shut:
            notes.append(
                f"valve shut on {shut} stroke poses whose gun is inside or within "
                f"{0.8 * standoff / MM:.0f} mm of another part of the surface (a body, a wall)"
            )
    tuning = None
    if cfg.seam_tuning.enabled:
        with _timed(seconds, "seam_tuning"):
            strokes, tuning = tune_seam_speeds(
                strokes,
                patches,
                model,
                cfg.paint.target_um,
                cfg.seam_tuning.iterations,
                scope=cfg.seam_tuning.scope,
            )
    result = PathsResult(cfg, workpiece, patches, model, overlap, strokes, tuning, None, seconds)
    result.notes.extend(notes)
    with _timed(seconds, "coating"):
        result.coating = check_coating(result, program_from_strokes(strokes))
    return result


#: no paint-cell part is larger than this (m); a mesh that is has the wrong units
MAX_PART_M = 20.0


def _load_workpiece(spec, **kwargs) -> Workpiece:
    try:
        return load_workpiece(spec, **kwargs)
    except MeshError as exc:
        if "subdivide" in str(exc):
            _check_part_size(spec, kwargs.get("units"))  # wrong units say so first
        text = str(exc).replace(
            "refinement is switched off (subdivide=False)",
            "refinement is switched off (--no-subdivide / workpiece.subdivide: false)",
        )
        raise MeshError(text) from None


def _check_part_size(spec: str, units: str | None) -> None:
    """A mesh 'too coarse for the spray radius' that is also tens of metres across has the
    wrong units, not too few triangles: say that (with the reading a guess would take)."""
    import trimesh

    from stack.surface.workpiece import UNITS_TO_M, guess_units

    if str(spec).startswith("demo:") or units is None:
        return
    try:
        mesh = trimesh.load(spec, force="mesh")
        extent = float(np.ptp(np.asarray(mesh.vertices), axis=0).max())
    except Exception:
        return
    size = extent * UNITS_TO_M[units]
    if size > MAX_PART_M:
        try:
            fit = guess_units(spec, extent, 0.0)[0]
        except MeshError:
            fit = "mm"
        raise MeshError(
            f"{spec}: the part is {size:.4g} m across read in {units} — wrong units? A paint-cell "
            f"part is at most {MAX_PART_M:g} m; set workpiece.units: {fit} (paths: --units {fit})"
        ) from None


def check_coating(result: PathsResult, program: SprayProgram) -> CoatingCheck:
    """Predict the film laid by ``program`` at painted vertices and 200-style gauge points.

    Once ``result`` has a coating check, later checks (e.g. of the timed trajectory) reuse its
    vertices and gauge points, so every prediction of one part is read at the same places.
    """
    cfg, wp, patches = result.config, result.workpiece, result.patches
    mesh = wp.mesh
    occluder = mesh if cfg.coating.occlusion else None
    painted_faces = np.flatnonzero(patches.face_patch >= 0)
    if result.coating is not None:
        vertex_ids = result.coating.vertex_ids
        points, normals = result.coating.sample_points, result.coating.sample_normals
        a_points, a_normals = result.coating.area_points, result.coating.area_normals
    else:
        vertex_ids = np.unique(mesh.faces[painted_faces])
        points, normals = even_surface_samples(
            mesh, wp.vertex_normals, painted_faces, cfg.coating.samples, cfg.coating.seed
        )
        a_points, a_normals = area_samples(
            mesh, wp.vertex_normals, painted_faces, cfg.coating.area_samples, cfg.coating.seed
        )
    # one search for all three point sets: vertices, gauge points, area points
    film, sample_film, area_film_um = np.split(
        predict_thickness(
            result.model,
            program,
            np.vstack([mesh.vertices[vertex_ids], points, a_points]),
            np.vstack([wp.vertex_normals[vertex_ids], normals, a_normals]),
            occluder,
        ),
        np.cumsum([len(vertex_ids), len(points)]),
    )
    q_d, tol = cfg.paint.target_um, cfg.paint.tolerance_um
    band = None
    if patches.seams:
        from scipy.spatial import cKDTree

        seam_vertices = np.unique(np.concatenate([s.edges.ravel() for s in patches.seams]))
        near = cKDTree(mesh.vertices[seam_vertices]).query(mesh.vertices[vertex_ids])[0]
        in_band = near <= max(result.model.extent_m)
        if in_band.any():
            band = ThicknessStats.of(film[in_band], q_d, tol)
    return CoatingCheck(
        vertex_ids,
        film,
        points,
        normals,
        sample_film,
        ThicknessStats.of(film, q_d, tol),
        ThicknessStats.of(sample_film, q_d, tol),
        band,
        area=AreaFilm.of(
            float(mesh.area_faces[painted_faces].sum()),
            a_points,
            area_film_um,
            mesh.vertices[vertex_ids],
            film,
            q_d,
            tol,
        ),
        area_points=a_points,
        area_normals=a_normals,
        sprayed_ml=result.model.flow_um_m2_s() * program.spray_time_s,
        volume_solids=cfg.coating.volume_solids,
    )


def strokes_arrays(strokes: list[Stroke]) -> dict[str, np.ndarray]:
    """Strokes as flat arrays (``stroke_offsets`` delimits stroke k's poses)."""
    sizes = np.array([len(s.points) for s in strokes])
    return {
        "points_m": np.vstack([s.points for s in strokes]),
        "axes": np.vstack([s.axes for s in strokes]),
        "surface_points_m": np.vstack([s.surface_points for s in strokes]),
        "valve_on": np.concatenate([s.valve_on for s in strokes]),
        "speed_m_s": np.concatenate([s.speed_m_s for s in strokes]),
        "stroke_offsets": np.concatenate([[0], np.cumsum(sizes)]),
        "stroke_patch": np.array([s.patch for s in strokes]),
        "stroke_index": np.array([s.index for s in strokes]),
    }


def load_strokes(path: str | Path) -> list[Stroke]:
    """Read ``strokes.npz`` written by :func:`write_paths_outputs`."""
    path = Path(path)
    meta_path = path.with_suffix(".json")
    try:
        meta = json.loads(meta_path.read_text())
        data = np.load(path)
    except FileNotFoundError as exc:
        raise ConfigError(f"{exc.filename}: strokes file not found") from None
    if meta.get("format") != STROKES_FORMAT or meta.get("version", 0) > STROKES_VERSION:
        raise ConfigError(
            f"{meta_path}: not a {STROKES_FORMAT} file of version <= {STROKES_VERSION}"
        )
    off = data["stroke_offsets"]
    return [
        Stroke(
            int(data["stroke_patch"][k]),
            int(data["stroke_index"][k]),
            data["points_m"][a:b],
            data["axes"][a:b],
            data["surface_points_m"][a:b],
            data["valve_on"][a:b].astype(bool),
            data["speed_m_s"][a:b],
        )
        for k, (a, b) in enumerate(zip(off[:-1], off[1:], strict=True))
    ]


def staged_directory(out: str | Path):
    """A paths output written staged, under the --out rule of every command
    (:func:`stack.jobs.outdir.staged_output`)."""
    from stack.jobs.outdir import staged_output

    return staged_output(out, "paths")


def write_paths_outputs(result: PathsResult, out: Path) -> None:
    """patches.png, strokes.npz + strokes.json, thickness_map.png, thickness_hist.png,
    coating.json and summary.json, written into ``out`` (staged by the caller)."""
    arrays = strokes_arrays(result.strokes)
    np.savez_compressed(out / "strokes.npz", **arrays)
    write_json_atomic(
        out / "strokes.json",
        {
            "format": STROKES_FORMAT,
            "version": STROKES_VERSION,
            "units": {"length": "m", "speed": "m/s"},
            "arrays": {
                "points_m": "(N,3) gun (TCP) positions, cell frame",
                "axes": "(N,3) unit spray directions (gun axis, towards the surface)",
                "surface_points_m": "(N,3) aimed surface points",
                "valve_on": "(N,) valve open at this pose",
                "speed_m_s": "(N,) commanded gun speed",
                "stroke_offsets": "(S+1,) poses of stroke k are [offsets[k], offsets[k+1])",
                "stroke_patch": "(S,) patch of each stroke",
                "stroke_index": "(S,) stroke number within its patch",
            },
            "part": result.workpiece.source,
            "config": result.config.model_dump(mode="json"),
        },
    )
    q_d, tol = result.config.paint.target_um, result.config.paint.tolerance_um
    c = result.coating
    if c is not None:
        film = np.full(len(result.workpiece.mesh.vertices), np.nan)
        film[c.vertex_ids] = c.vertex_film_um
        painted = np.flatnonzero(result.patches.face_patch >= 0)
        plot_thickness_map(
            result.workpiece.mesh,
            painted,
            np.nan_to_num(film),
            q_d,
            tol,
            out / "thickness_map.png",
            title=f"{result.workpiece.name}: predicted film, {c.samples.samples} gauge points "
            f"({100 * c.samples.within_tolerance_fraction:.1f} % in {q_d:g} ± {tol:g} µm)",
            samples=c.sample_points,
            sample_film_um=c.sample_film_um,
        )
        plot_thickness_histogram(
            c.vertex_film_um,
            q_d,
            tol,
            out / "thickness_hist.png",
            title=f"{result.workpiece.name}: film at {c.vertices.samples} painted vertices",
        )
        write_json_atomic(
            out / "coating.json",
            {
                "target_um": q_d,
                "tolerance_um": tol,
                "units": result.workpiece.source_units,
                "spray_sides": [
                    side.to_json()
                    for side in result.workpiece.sides(result.patches.face_patch >= 0)
                ],
                "samples": c.samples.to_json(),
                "vertices": c.vertices.to_json(),
                "seam_band": None if c.seam_band is None else c.seam_band.to_json(),
                **c.paint_json(),
                "notes": result.summary()["notes"],
                "sample_points_m": np.round(c.sample_points, 6).tolist(),
                "sample_film_um": np.round(c.sample_film_um, 3).tolist(),
            },
        )
    plot_patches(result, out / "patches.png")
    write_json_atomic(out / "summary.json", result.summary())


def plot_patches(result: PathsResult, path: Path) -> None:
    """Plan view: faces coloured by patch, strokes drawn (valve open solid, lead dotted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mesh, fp = result.workpiece.mesh, result.patches.face_patch
    painted = np.flatnonzero(fp >= 0)
    fig, ax = plt.subplots(figsize=(9, 7))
    cmap = matplotlib.colormaps["tab10"]
    ax.tripcolor(
        mesh.vertices[:, 0],
        mesh.vertices[:, 1],
        mesh.faces[painted],
        facecolors=fp[painted] % 10,
        cmap=cmap,
        vmin=0,
        vmax=9,
        alpha=0.55,
        edgecolors="face",
        linewidth=0,
    )
    for s in result.strokes:
        p = s.surface_points
        ax.plot(p[:, 0], p[:, 1], ":", color="0.3", lw=0.6)
        on = np.where(s.valve_on, p[:, 1], np.nan)
        ax.plot(p[:, 0], on, "-", color="k", lw=0.9)
    for patch in result.patches:
        ax.annotate(str(patch.index), patch.centroid[:2], ha="center", fontsize=12, weight="bold")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{result.workpiece.name}: {len(result.patches)} patches, {len(result.strokes)} strokes "
        f"at {result.overlap.spacing_m / MM:.1f} mm spacing"
    )
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=110))
    plt.close(fig)
