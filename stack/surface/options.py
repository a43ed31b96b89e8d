"""The surface stage's sections of the cell scenario: ``workpiece:``, ``raster:``,
``segmentation:``, ``seam_tuning:``, ``coating:``.

Keys are in the units a paint-shop engineer writes (mm, degrees); the stage reads metres
through the ``*_m`` properties.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from stack.options import MM, ConfigPath, Options, mm

#: smallest raster step: poses closer than this add nothing (the control period samples finer)
MIN_STEP_M = 1e-4
#: most gun poses one patch's raster may have: a large part at a fine step has tens of
#: thousands; millions mean a typo (step in m instead of mm, a wrong lead, wrong units)
MAX_POSES = 2_000_000


class Pose(Options):
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def as_dict(self) -> dict:
        return {"xyz": self.xyz, "rpy_deg": self.rpy_deg}


class WorkpieceOptions(Options):
    """The part: its mesh (a file relative to the config, or ``demo:NAME``), units, where it
    stands in the cell and the directions from the part towards the gun."""

    mesh: ConfigPath = "demo:hood"
    units: Literal["mm", "m", "cm", "in"] | None = None
    pose: Pose = Pose()
    # directions from the part to the gun (one or a list); auto: the views that see the
    # part's large faces (a sheet's two faces; a solid's but those on the fixture)
    spray_side: list[tuple[float, float, float]] | Literal["auto"] = "auto"
    # where the part is held, for spray_side auto: a direction from the part to the fixture
    # (its faces looking that way are not painted); auto: -z for a solid, none for a sheet
    fixture_side: tuple[float, float, float] | Literal["auto", "none"] = "auto"
    max_spray_angle_deg: float = Field(80.0, gt=0, le=90)
    # auto: refine a mesh too coarse for the spray radius and say so; true: the same, asked
    # for; false: refuse it (the opt-out)
    subdivide: bool | Literal["auto"] = "auto"
    # drop (and report) faces facing the gun that no spray side can see: covered by another
    # body or an overhang; auto: only for files with several bodies
    occlusion: bool | Literal["auto"] = True

    @field_validator("spray_side", mode="before")
    @classmethod
    def _one_or_many(cls, value: Any) -> Any:
        if isinstance(value, list | tuple) and value and not isinstance(value[0], list | tuple):
            value = [value]
        if isinstance(value, list | tuple):  # strict: a direction is a tuple
            return [tuple(v) if isinstance(v, list) else v for v in value]
        return value


class RasterOptions(Options):
    """How strokes are laid on a patch.

    ``lead_mm``: straight run past the paint edge with the valve shut, so the gun is at speed
    when paint lands. ``edge_overspray_mm``: how far past a free edge of the part the valve
    stays open (None: the footprint's along-stroke radius, so the edge gets full film); at a
    seam with another patch the valve shuts as the gun centre reaches the seam and the seam
    speeds are tuned instead. ``direction``: stroke direction in the cell frame (projected
    onto each patch), None = the direction needing the fewest strokes. ``hole_bridge_mm``: a
    stroke crosses a hole or gap narrower than this with the valve open (None: the
    footprint's along-stroke diameter, below which two edge oversprays would overlap); across
    a wider one the valve closes as at a free edge. ``max_poses``: refuse a patch whose
    raster would have more gun poses than this (estimated before allocating).
    """

    standoff_mm: float = Field(100.0, gt=0)
    step_mm: float = Field(10.0, ge=MIN_STEP_M / MM)  # pose spacing along a stroke
    lead_mm: float = Field(80.0, ge=0)
    edge_overspray_mm: float | None = Field(None, ge=0)
    direction: tuple[float, float, float] | None = None
    hole_bridge_mm: float | None = Field(None, ge=0)
    angle_step_deg: float = Field(5.0, ge=0.1)  # directions tried for the fewest strokes
    min_stroke_mm: float = Field(20.0, gt=0)  # shorter pieces of a stroke are dropped
    max_poses: int = Field(MAX_POSES, ge=1)

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, d):
        if d is not None and float(np.linalg.norm(d)) == 0.0:
            raise ValueError(f"must be a non-zero 3-vector, got {list(d)}")
        return d

    @property
    def standoff_m(self) -> float:
        return self.standoff_mm * MM

    @property
    def step_m(self) -> float:
        return self.step_mm * MM

    @property
    def lead_m(self) -> float:
        return self.lead_mm * MM

    @property
    def edge_overspray_m(self) -> float | None:
        return mm(self.edge_overspray_mm)

    @property
    def hole_bridge_m(self) -> float | None:
        return mm(self.hole_bridge_mm)

    @property
    def min_stroke_m(self) -> float:
        return self.min_stroke_mm * MM


class SegmentationOptions(Options):
    """How the part is split into patches (region growing on face normals).

    ``min_patch_width_mm``: a patch narrower than this (mean width 2 area / perimeter) between
    others is merged into its most similar neighbour when the union stays within the normal
    deviation: a number, ``spray`` (the spray spot's width: a strip narrower than the spot
    cannot carry a raster of its own and starves or floods between its neighbours') or null
    (off). ``target_count``: grow to this many patches instead; ``labels``: patches given per
    face."""

    max_normal_deviation_deg: float = Field(45.0, gt=0, le=180)
    sharp_edge_deg: float = Field(30.0, gt=0, le=180)
    min_patch_area_m2: float = Field(0.005, ge=0)
    min_patch_width_mm: float | Literal["spray"] | None = Field("spray")
    target_count: int | None = Field(None, ge=1)
    labels: list[int] | None = None

    @field_validator("min_patch_width_mm")
    @classmethod
    def _width(cls, v):
        if isinstance(v, float | int) and not v >= 0:
            raise ValueError(f"must be >= 0, 'spray' or null, got {v}")
        return v

    @model_validator(mode="after")
    def _one_split(self) -> SegmentationOptions:
        if self.labels is not None and self.target_count is not None:
            raise ValueError("give either labels or target_count, not both")
        return self

    def for_spray(self, spray_width_m: float) -> SegmentationOptions:
        """``spray`` replaced by the spot's width (what the planner hands the stage)."""
        if self.min_patch_width_mm != "spray":
            return self
        return self.model_copy(update={"min_patch_width_mm": spray_width_m / MM})

    @property
    def min_patch_width_m(self) -> float | None:
        """None (no merging) also while ``spray`` is not resolved: it needs the spray spot,
        which the planner knows (:meth:`for_spray`)."""
        if self.min_patch_width_mm == "spray":
            return None
        return mm(self.min_patch_width_mm)


class SeamTuningOptions(Options):
    enabled: bool = True
    iterations: int = Field(4, ge=1, le=20)
    scope: Literal["seams", "all"] = "seams"


class CoatingOptions(Options):
    samples: int = Field(200, ge=10, le=100000)
    # points spread uniformly by area that judge the film over the whole painted surface
    area_samples: int = Field(5000, ge=100, le=1000000)
    seed: int = 0
    occlusion: bool = True
    # volume solids of the paint: wet paint volume = film volume / volume_solids
    volume_solids: float = Field(1.0, gt=0, le=1)
