"""Scenario configuration: pydantic models with physical defaults and validators.

A scenario is a YAML file (safe-loaded) whose keys mirror these models; anything left out takes the
default below. Every field's description ends with its unit in brackets (``[-]``: dimensionless);
within a section one kind of quantity has one unit (``nav``: position errors in mm, attitude in deg,
distances flown in m). Fields marked expert (``json_schema_extra={"expert": True}``) are tuning a
user should not need. The reference page ``docs/config.md`` is generated from these models
(:mod:`evnav.config_doc`).

Which side a setting belongs to: the world (what the simulation flies: ``target.asbuilt_*``,
``laser.stripe_noise_px``, ``vehicle.true_*``) or the onboard software's assumptions (``nav``:
``nav.assumed_*`` is the filter's model of the ``vehicle.true_*`` setting of the same name); the
rest (shape model, IMU datasheet, laser rig, vehicle spec) is known to both.

Algorithm code never receives this tree: the factories :mod:`evnav.nav.factory` and
:mod:`evnav.control.factory`, and :mod:`evnav.sim.build` for the world, unpack it into plain arguments.
"""

from __future__ import annotations

import reprlib
from pathlib import Path
from typing import ClassVar, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    ValidationError,
    field_validator,
    model_validator,
)

EXPERT = {"expert": True}  # json_schema_extra of a field a user should not need (docs/config.md lists it apart)
MAX_FILE_BYTES = 1_000_000  # a scenario is a few kB; a larger file is not one
MAX_DEPTH = 32  # nesting of a scenario: sections, legs, their triples (4 levels)
MAX_VALUES = 100_000  # values after anchors and aliases are expanded ("billion laughs")
QUOTE_CHARS = 80  # longest quotation of a value in an error
_MAX_ERRORS = 5  # validation errors listed in one message

Float = StrictFloat  # a number: int or float, not a bool or a string (non-finite values refused by _Model)
Int = StrictInt
Vec3 = tuple[Float, Float, Float]


class ConfigError(ValueError):
    """A scenario file or setting is wrong; the message is one line naming file, field and value."""


class _Model(BaseModel):
    """Strict section: unknown keys, bools as numbers, strings as numbers and NaN/inf are refused;
    a renamed key (``_renamed``: old -> (new, factor of the unit change)) names its new name."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)
    _renamed: ClassVar[dict[str, tuple[str, float]]] = {}

    @model_validator(mode="before")
    @classmethod
    def _old_names(cls, data):
        if isinstance(data, dict):
            for old in cls._renamed:
                if old in data:
                    raise ValueError(_renamed_message(cls, old, data[old]))
        return data


def _renamed_message(cls: type[_Model], old: str, value) -> str:
    """``"nav.init_pos_err_m was renamed to nav.init_pos_err_mm (0.0866 is 86.6 in the new unit)"``."""
    new, factor = cls._renamed[old]
    section = new.rpartition(".")[0]
    unit = ""
    if factor != 1.0 and isinstance(value, (int, float)) and not isinstance(value, bool):
        unit = f" ({_quote(value)} is {_quote(value * factor)} in the new unit)"
    return f"{section + '.' if section else ''}{old} was renamed to {new}{unit}"


class TargetConfig(_Model):
    """The target station: its shape model (the built-in station or a mesh file) and, for the
    simulated world, how the as-built surface differs from it."""

    file: Path | None = Field(None, description="mesh file of the shape model (STL, OBJ, PLY, GLB); none: the built-in station")
    units: Literal["m", "cm", "mm", "in", "ft"] = Field("m", description="length unit of the mesh file's coordinates")
    scale: Float = Field(1.0, gt=0.0, description="the file holds the target at 1:scale (a 1:100 model: 100) [-]")
    asbuilt_rms_mm: Float = Field(
        2.0, ge=0.0, le=50.0, description="world: RMS per axis of the as-built surface's deviation from the shape model [mm]",
    )
    asbuilt_corr_len_m: Float = Field(
        0.5, gt=0.01, le=20.0, description="world: correlation length of that deviation over the surface [m]",
    )
    asbuilt_max_edge_m: Float = Field(
        0.1, gt=0.005, le=2.0, json_schema_extra=EXPERT,
        description="world: the shape model's triangles are split to this edge length before the deviation is applied [m]",
    )
    attitude_OT_deg: Vec3 = Field(
        (0.0, 0.0, 0.0), description="attitude of the station's structure frame T in the orbit frame O, rotation vector [deg]"
    )


class OrbitConfig(_Model):
    """The target's circular orbit."""

    altitude_km: Float = Field(400.0, ge=150.0, le=40000.0, description="altitude of the circular orbit [km]")


class ImuConfig(_Model):
    """The IMU's datasheet (Honeywell HG4930CA51, :meth:`evnav.sensors.imu.ImuSpec.from_datasheet`):
    the simulation samples it and the filter assumes it.

    The initial biases default to what remains after the pre-release calibration every free flyer
    gets at rest in its berth (the biases averaged for 300 s: the residual is below the in-run
    stability, 0.25 deg/h and 25 ug). Without that calibration the datasheet's turn-on repeatability
    applies (7 deg/h, 1700 ug): set them here to fly uncalibrated.
    """

    rate_hz: Float = Field(
        100.0, ge=10.0, le=1000.0, description="sample rate; the simulation's dynamics step is one sample [Hz]",
    )
    gyro_arw_deg_rthr: Float = Field(0.04, ge=0.0, description="gyro angle random walk [deg/sqrt(h)]")
    gyro_bias_instability_deg_hr: Float = Field(0.25, ge=0.0, description="gyro in-run bias stability (Allan floor) [deg/h]")
    gyro_bias_init_deg_hr: Float = Field(0.25, ge=0.0, description="gyro bias at the start, 1-sigma (calibrated at rest) [deg/h]")
    accel_vrw_mps_rthr: Float = Field(0.03, ge=0.0, description="accelerometer velocity random walk [m/s/sqrt(h)]")
    accel_bias_instability_ug: Float = Field(25.0, ge=0.0, description="accelerometer in-run bias stability (Allan floor) [ug]")
    accel_bias_init_ug: Float = Field(
        25.0, ge=0.0, description="accelerometer bias at the start, 1-sigma (calibrated at rest) [ug]",
    )


class LaserConfig(_Model):
    """The line-laser triangulation sensor (docs/sensor.md) and how the world simulates its profiles."""

    _renamed: ClassVar = {"model": ("laser.simulation", 1.0)}

    simulation: Literal["geometric", "image"] = Field(
        "geometric", description="world: geometric (ray-cast points, stripe noise as range error) or image "
                                 "(render the camera image, extract the stripe, triangulate)"
    )
    rate_hz: Float = Field(30.0, gt=0.0, le=200.0, description="profile rate [Hz]")
    stripe_noise_px: Float = Field(0.1, ge=0.0, le=5.0, description="world: 1-sigma error of the stripe's image position [px]")
    focal_mm: Float = Field(15.3, gt=1.0, le=200.0, description="camera focal length [mm]")
    theta_deg: Float | None = Field(
        None, gt=1.0, lt=60.0, description="angle between laser and camera axis; none: the paper's rig (11.99) [deg]",
    )
    d0_mm: Float | None = Field(
        None, gt=50.0, lt=5000.0,
        description="distance from the laser to the camera axis crossing; none: the paper's rig (611.4) [mm]",
    )
    dropouts_s: list[tuple[Float, Float]] = Field(
        default_factory=list, description="world: intervals [start, end] with no profiles [s]"
    )
    lines: Int = Field(
        1, ge=1, le=2,
        description="laser lines: 1 the paper's rig; 2 a cross-hair rig, a second laser plane through the same "
                    "laser end turned 90 deg about the look axis (fanning along x_S, its own camera on the +y_S "
                    "side, each camera filtered to its own line) [-]",
    )
    line2_theta_deg: Float | None = Field(
        None, gt=1.0, lt=60.0, description="the second line's calibrated theta (lines: 2); none: the first line's [deg]",
    )
    line2_d0_mm: Float | None = Field(
        None, gt=50.0, lt=5000.0, description="the second line's calibrated d0 (lines: 2); none: the first line's [mm]",
    )

    @model_validator(mode="after")
    def _second_line(self):
        if self.lines == 1:
            for k in ("line2_theta_deg", "line2_d0_mm"):
                if getattr(self, k) is not None:
                    raise ValueError(f"{k} is set but lines is 1 (a second line needs lines: 2)")
        return self


class VehicleConfig(_Model):
    """The free flyer (a Mini AERCam class vehicle, :func:`evnav.control.thrusters.mini_aercam`): its
    spec, known to both sides, and (``true_*``) the thrusters' errors the world flies."""

    _renamed: ClassVar = {
        "thrust_n": ("vehicle.thrust_N", 1.0),
        "thrust_scale_error_pct": ("vehicle.true_thrust_scale_error_pct", 1.0),
        "pulse_error_pct": ("vehicle.true_pulse_error_pct", 1.0),
    }

    mass_kg: Float = Field(4.5, gt=0.1, le=100.0, description="wet mass at the start, propellant included [kg]")
    thrust_N: Float = Field(0.02, gt=0.0, le=5.0, description="nominal thrust of each of the 12 thrusters [N]")
    min_on_ms: Float = Field(10.0, ge=1.0, le=100.0, description="shortest valve pulse [ms]")
    isp_s: Float = Field(27.0, gt=1.0, le=500.0, description="specific impulse of the cold gas [s]")
    propellant_kg: Float = Field(0.3, gt=0.0, le=10.0, description="propellant loaded (part of mass_kg) [kg]")
    true_thrust_scale_error_pct: Float = Field(
        2.0, ge=0.0, le=50.0,
        description="world: each thruster's fixed thrust error, drawn once per run, 1-sigma "
                    "(the filter's prior: nav.assumed_thrust_scale_error_pct) [%]",
    )
    true_pulse_error_pct: Float = Field(
        1.0, ge=0.0, le=50.0,
        description="world: each pulse's impulse error, drawn per pulse and thruster, 1-sigma "
                    "(the filter's assumption: nav.assumed_pulse_error_pct) [%]",
    )


class NavConfig(_Model):
    """The onboard navigator (:func:`evnav.nav.factory.build_navigator`): the filter's assumptions and
    the matcher's settings. Position errors and sigmas in mm, attitude in deg, distances flown in m."""

    _renamed: ClassVar = {
        "thrust_error_pct": ("nav.assumed_pulse_error_pct", 1.0),
        "thrust_scale_pct": ("nav.assumed_thrust_scale_error_pct", 1.0),
        "init_pos_err_m": ("nav.init_pos_err_mm", 1000.0),
        "init_vel_err_mps": ("nav.init_vel_err_mmps", 1000.0),
    }

    prediction: Literal["thrust", "imu"] = Field(
        "thrust", description="thrust: eq. 5 driven by the commanded thrust, the accelerometers fused as a "
                              "measurement; imu: driven by the accelerometers (the paper; loses the station with the "
                              "default IMU; scenario paper flies it with a navigation-grade one)"
    )
    assumed_pulse_error_pct: Float = Field(
        1.5, ge=0.0, le=50.0,
        description="1-sigma pulse-to-pulse impulse error per thruster the filter assumes "
                    "(the world's: vehicle.true_pulse_error_pct) [%]",
    )
    assumed_thrust_scale_error_pct: Float = Field(
        2.0, ge=0.0, le=50.0,
        description="prior 1-sigma of each thruster's fixed thrust error, which the filter estimates as a state "
                    "(thrust prediction only; 0: no such states; the world's: vehicle.true_thrust_scale_error_pct) [%]",
    )
    init_pos_err_mm: Float = Field(
        20.0, ge=0.0, le=1000.0,
        description="initial position error per axis: the simulation starts the estimate this far off "
                    "(random sign), the filter's prior 1-sigma [mm]",
    )
    init_att_err_deg: Float = Field(0.5, ge=0.0, le=30.0, description="initial attitude error per axis, as init_pos_err_mm [deg]")
    init_vel_err_mmps: Float = Field(
        1.0, ge=0.0, le=100.0, description="initial velocity error per axis: 1-sigma of the estimate's (random) "
                                           "offset and the filter's prior 1-sigma [mm/s]",
    )
    scan_window_s: Float = Field(1.0, gt=0.05, le=10.0, description="profiles gathered into one scan for one match [s]")
    match_latency_s: Float = Field(
        0.2, ge=0.0, le=5.0, description="a scan's fix is ready this long after its reference time (matcher thread) [s]"
    )
    sigma_point_mm: Float = Field(0.5, gt=0.0, le=50.0, description="1-sigma point-to-plane residual of a matched point [mm]")
    fix_error_pos_mm: Float = Field(
        2.0, ge=0.0, le=100.0, description="1-sigma position error of a fix that the shape model's as-built deviation "
                                           "causes, a filter state (0 with fix_error_att_deg 0: none) [mm]"
    )
    fix_error_att_deg: Float = Field(0.3, ge=0.0, le=10.0, description="the same for the attitude [deg]")
    fix_error_length_m: Float = Field(
        0.5, gt=0.0, le=100.0, description="distance flown over which the fix error decorrelates [m]",
    )
    fix_error_order: Literal[1, 2] = Field(1, description="fix-error model: 1 first-order Gauss-Markov, 2 smooth (Matérn 3/2)")
    verify_sigma_mm: Float = Field(
        3.0, ge=0.0, le=1000.0,
        description="a tracking match is matched again from starts a prior sigma away along each direction where the "
                    "prior is wider than this (0: no verification) [mm]",
    )
    verify_acquired_mm: Float = Field(
        15.0, ge=0.0, le=100.0,
        description="an acquired pick is matched again from starts this far (at most a prior sigma) along each "
                    "direction it claims, which must take back half of it or worsen the points' score by "
                    "verify_acquired_margin, or the direction is dropped (a smooth cylinder's axis; 0: not verified) [mm]",
    )
    # expert settings
    verify_acquired_margin: Float = Field(
        0.05, ge=0.0, le=1.0, json_schema_extra=EXPERT,
        description="a pick's direction the match does not take back is kept when the acquisition's score of the "
                    "points worsens by this on both sides (a rail's edge; 0: dropped) [-]",
    )
    sight_share_min: Float = Field(
        0.8, ge=0.0, lt=1.0, json_schema_extra=EXPERT,
        description="a tracking match is refused when fewer of its points than this share lie within 3 mm of where "
                    "the sensor's lines of sight at the matched pose meet the model (a rail seen at one edge matched "
                    "at its other, a slab's outer face at its inner; 0: not checked; against 0, flat-panel meets "
                    "every bound in 50 runs of 100 against 45, its worst end error 15.7 mm against 719 mm, the "
                    "other scenarios within a run or two, docs/results.md sec. 11.9) [-]",
    )
    max_scan_points: Int = Field(
        250, ge=100, le=200000, json_schema_extra=EXPERT,
        description="points of a scan kept for the match (subsampled; 250 lose nothing measurable against 1000 with "
                    "fix_info_scale 4x, docs/results.md sec. 5.1) [-]",
    )
    min_scan_points: Int = Field(
        200, ge=10, le=200000, json_schema_extra=EXPERT, description="fewer points in a scan: no surface in view, no match [-]",
    )
    max_prior_sigma_mm: Float = Field(
        100.0, gt=0.0, le=10000.0, json_schema_extra=EXPERT,
        description="directions whose prior 1-sigma is wider than this are not fused from a tracking match "
                    "(ambiguity guard) [mm]",
    )
    fix_floor_pos_mm: Float = Field(
        0.5, ge=0.0, le=100.0, json_schema_extra=EXPERT,
        description="white fix error the point information ignores, 1-sigma [mm]",
    )
    fix_floor_att_deg: Float = Field(
        0.3, ge=0.0, le=10.0, json_schema_extra=EXPERT, description="the same for the attitude [deg]",
    )
    fix_info_scale: Float = Field(
        0.04, gt=0.0, le=1.0, json_schema_extra=EXPERT,
        description="share of the point information a fix keeps (0.04 of 250 points: 0.01 of 1000) [-]",
    )
    fix_prior_frac: Float = Field(
        0.3, ge=0.0, le=1.0, json_schema_extra=EXPERT,
        description="a fix's sigma is at least this share of the prior's in each direction [-]",
    )
    fix_assembly_errors: StrictBool = Field(
        True, json_schema_extra=EXPERT, description="fixes carry how the prediction's errors bend the scan (assembly sensitivity)"
    )
    gate_prob: Float = Field(
        0.9999, gt=0.5, lt=1.0, json_schema_extra=EXPERT, description="chi-square gate of fixes and accelerometer blocks [-]",
    )
    min_cos_incidence: Float = Field(
        0.0, ge=0.0, lt=1.0, json_schema_extra=EXPERT,
        description="drop points whose closest face the sensor sees more obliquely (0: keep the side faces of rails) [-]",
    )
    match_min_eig: Float = Field(
        0.02, gt=0.0, le=1.0, json_schema_extra=EXPERT,
        description="a matched direction needs this share of the points' information (rotation per 0.1 m) [-]",
    )
    acquire_sigma_mm: Float = Field(
        15.0, gt=0.0, le=1000.0, json_schema_extra=EXPERT,
        description="acquire (match from guesses spanning the prior) when the scan centroid's prior 1-sigma exceeds this [mm]",
    )
    acquire_pin_sigma_mm: Float = Field(
        15.0, gt=0.0, le=100.0, json_schema_extra=EXPERT,
        description="1-sigma of a direction the acquisition search pins beyond the match [mm]",
    )
    degraded_sigma_mm: Float = Field(
        20.0, gt=0.0, le=10000.0, json_schema_extra=EXPERT,
        description="status degraded when the position 1-sigma exceeds this (or no fix for 5 scan windows) [mm]",
    )
    lost_sigma_mm: Float = Field(
        100.0, gt=0.0, le=10000.0, json_schema_extra=EXPERT,
        description="status lost, and every scan acquired, when the position 1-sigma exceeds this [mm]",
    )
    lost_rejections: Int = Field(
        5, ge=1, le=1000, json_schema_extra=EXPERT, description="status lost after this many rejected fixes in a row [-]",
    )
    cov_every: Int = Field(
        10, ge=1, le=1000, json_schema_extra=EXPERT,
        description="IMU samples per covariance propagation block (the nominal state: every sample) [-]",
    )

    @field_validator("prediction", mode="before")
    @classmethod
    def _old_prediction(cls, v):
        if v == "model":
            raise ValueError("'model' was renamed to 'thrust' (the commanded-thrust prediction)")
        return v

    @field_validator("fix_error_order", mode="before")
    @classmethod
    def _order_not_bool(cls, v):
        if isinstance(v, bool):
            raise ValueError(f"must be 1 or 2, not a bool ({v})")
        return v

    @model_validator(mode="after")
    def _status_order(self):
        if self.degraded_sigma_mm > self.lost_sigma_mm:
            raise ValueError(f"degraded_sigma_mm={self.degraded_sigma_mm} must not exceed lost_sigma_mm={self.lost_sigma_mm}")
        return self


class LegConfig(_Model):
    """One leg of a multi-leg path (:class:`evnav.control.path.Leg`); standoff and speed default to
    the guidance values."""

    start_T: Vec3 = Field(description="guide-line start on (or near) the surface, T frame [m]")
    end_T: Vec3 = Field(description="guide-line end, T frame [m]")
    up_T: Vec3 = Field(description="direction the surface is seen from, T frame [-]")
    standoff_m: Float | None = Field(None, ge=0.4, le=0.9, description="distance from the surface; none: guidance.standoff_m [m]")
    speed_mps: Float | None = Field(None, gt=0.0, le=0.076, description="speed along the leg; none: guidance.speed_mps [m/s]")
    smooth_m: Float = Field(
        0.5, ge=0.0, le=2.0, description="feature-smoothing scale of the surface followed (cross-track width) [m]",
    )
    reach_m: Float | None = Field(
        None, gt=0.0, le=10.0, description="cast the height rays from this far above the guide line; none: from the standoff [m]",
    )
    extend_m: Float = Field(0.0, ge=0.0, le=2.0, description="follow the surface this far past both ends (curved legs) [m]")
    blend_m: Float = Field(
        0.0, ge=0.0, le=2.0, description="this leg's end and the next leg's start are replaced by a blend this long [m]",
    )

    @model_validator(mode="after")
    def _geometry(self):
        d = [b - a for a, b in zip(self.start_T, self.end_T)]
        length = sum(x * x for x in d) ** 0.5
        if length < 0.1:
            raise ValueError(f"leg {list(self.start_T)} -> {list(self.end_T)} is {length:.3f} m long (needs >= 0.1 m)")
        up = self.up_T
        n_up = sum(x * x for x in up) ** 0.5
        cross = (up[1] * d[2] - up[2] * d[1], up[2] * d[0] - up[0] * d[2], up[0] * d[1] - up[1] * d[0])
        if n_up == 0.0 or sum(x * x for x in cross) ** 0.5 < 0.1 * n_up * length:
            raise ValueError(f"up_T {list(up)} must point away from the surface, not along the leg {[round(x, 3) for x in d]}")
        return self


class GuidanceConfig(_Model):
    """The inspection path: one straight pass (default: along the built-in station's handrail row, or
    along a loaded mesh's longest axis) or a multi-leg path."""

    standoff_m: Float = Field(0.6, ge=0.4, le=0.9, description="distance from the surface [m]")
    speed_mps: Float = Field(0.03, gt=0.0, le=0.076, description="speed along the path [m/s]")
    start_T: Vec3 | None = Field(
        None, description="start of a straight pass on (or near) the surface, T frame; none: the default pass [m]",
    )
    heading_T: Vec3 | None = Field(None, description="direction of a straight pass, T frame; none: the default pass [-]")
    legs: list[LegConfig] | None = Field(
        None, min_length=1, description="multi-leg path in T, flown in order (none: one straight pass)"
    )
    nav_margin_m: Float = Field(
        0.03, ge=0.0, le=0.5,
        description="every planned path (pass, legs, survey) keeps control.keepout_m plus this from every face: 3 sigma "
                    "of the navigation error, the tracking error and 3 sigma of the as-built deviation (docs/survey.md) [m]",
    )

    @model_validator(mode="after")
    def _one_path(self):
        if self.legs is not None and (self.start_T is not None or self.heading_T is not None):
            raise ValueError("give guidance.legs or guidance.start_T/heading_T, not both")
        legs = self.legs or []
        for k, leg in enumerate(legs):  # a blend takes blend_m from each of the two legs it joins
            used = (legs[k - 1].blend_m if k > 0 else 0.0) + (leg.blend_m if k < len(legs) - 1 else 0.0)
            length = sum((q - p) ** 2 for p, q in zip(leg.start_T, leg.end_T)) ** 0.5
            if used > length - 0.05:
                raise ValueError(f"legs.{k}: blends take {used:.3f} m of its {length:.3f} m (blend_m too long)")
        return self


class RegionConfig(_Model):
    """A region of the shape model (:func:`evnav.geometry.region.region_faces`): the faces inside a box
    in T whose outward normals lie within ``cone_deg`` of ``normal_T``."""

    box_min_T: Vec3 = Field(description="lower corner of the box in T [m]")
    box_max_T: Vec3 = Field(description="upper corner of the box in T [m]")
    normal_T: Vec3 | None = Field(
        None, description="only faces whose outward normal lies within cone_deg of this direction (none: all) [-]"
    )
    cone_deg: Float = Field(90.0, gt=0.0, le=180.0, description="half-angle of that cone [deg]")

    @model_validator(mode="after")
    def _box(self):
        if not all(a < b for a, b in zip(self.box_min_T, self.box_max_T)):
            raise ValueError(f"box_min_T {list(self.box_min_T)} must be below box_max_T {list(self.box_max_T)} on every axis")
        if self.normal_T is not None and sum(x * x for x in self.normal_T) == 0.0:
            raise ValueError("normal_T must not be zero")
        return self


class SurveyConfig(_Model):
    """A coverage survey of a region of the model (none: the guidance section's path is flown); design
    in docs/survey.md."""

    region: RegionConfig | None = Field(None, description="the region to cover (none: no survey)")
    standoff_m: Float = Field(0.6, ge=0.4, le=0.9, description="distance of the strips from the surface [m]")
    speed_mps: Float = Field(0.03, gt=0.0, le=0.076, description="speed along the strips [m/s]")
    overlap: Float = Field(0.2, ge=0.0, le=0.8, description="share of the swath two neighbouring strips both see [-]")
    edge_margin_mm: Float = Field(
        25.0, ge=0.0, le=100.0,
        description="the stripe reaches this far past the region's edges, across the strips (the outer swaths) and "
                    "along them (the strips' ends), for the flown pose's error; at most half the swath [mm]",
    )
    strip_overrun_mm: Float = Field(
        0.0, ge=0.0, le=500.0,
        description="the strips run on this far past the region's ends (beyond the edge margin), so that their "
                    "turns pass over the structure there: a feature beyond the ends fixes the position along the "
                    "strips at every turn, where the thrusters' errors enter (docs/survey.md sec. 12) [mm]",
    )
    start_T: Vec3 | None = Field(
        None, description="approach: the survey starts over this point (on or near the surface) and flies to the "
                          "first strip; none: it starts on the first strip [m]",
    )
    strip_axis_T: Vec3 | None = Field(
        None, description="direction of the strips in T; none: the region's longest axis across its mean normal [-]",
    )
    up_T: Vec3 | None = Field(
        None, description="the side the region is seen from; none: the region's area-weighted mean normal [-]",
    )
    smooth_m: Float = Field(
        0.5, ge=0.0, le=2.0, json_schema_extra=EXPERT,
        description="feature-smoothing scale of the surface each strip follows (guidance.legs' smooth_m) [m]",
    )
    reach_m: Float | None = Field(
        None, gt=0.0, le=10.0, json_schema_extra=EXPERT,
        description="cast the strips' height rays from this far above the region; none: from outside the model [m]",
    )
    propellant_rate_g_per_min: Float = Field(
        0.5, gt=0.0, le=100.0, json_schema_extra=EXPERT,
        description="propellant of flying the path at speed, besides its starts and stops (the default pass: "
                    "2-5 g in 600 s, docs/results.md) [g/min]",
    )
    sortie_max_s: Float | None = Field(
        None, gt=0.0, le=1e6,
        description="longest sortie: the survey splits into sorties of whole strips each within this time and "
                    "within the propellant less the reserve (docs/survey.md, sec. 9); none: no time limit [s]",
    )
    propellant_reserve_pct: Float = Field(
        20.0, ge=0.0, lt=100.0,
        description="share of vehicle.propellant_kg a sortie keeps in reserve (the estimate's error, the keep-out "
                    "monitor's back-offs, the way home): a sortie may plan to use the rest [%]",
    )
    sortie: Int | None = Field(
        None, ge=1, le=10000,
        description="fly only this sortie of a survey split into several (evnav survey sets it); none: the survey "
                    "must fit in one sortie [-]",
    )
    coverage_ray_step: Int = Field(
        8, ge=1, le=768, json_schema_extra=EXPERT,
        description="predicted coverage: every this many fan rays are ray-cast from each planned profile "
                    "(each hit counts for this many points) [-]",
    )
    coverage_cell_mm: Float = Field(
        5.0, gt=0.5, le=100.0, description="coverage: cell size of the surface map [mm]",
    )
    coverage_min_points: Int = Field(
        20, ge=1, le=100000, description="coverage: a cell is covered with this many points at incidence <= "
                                         "60 deg within the laser's calibrated range [-]",
    )
    fill: StrictBool = Field(
        True, description="fill-in passes after the strips: along each predicted gap, the sensor rolled about the "
                           "track to look under what shades it, kept where it adds coverage (docs/survey.md sec. 6) [-]",
    )
    fill_roll_max_deg: Float = Field(
        16.0, gt=0.0, le=30.0,
        description="fill-in passes: the largest roll about the track tried (incidence stays within the fan's "
                    "half-angle of it, far below the 60 deg coverage rule) [deg]",
    )
    fill_gap_min_cm2: Float = Field(
        10.0, gt=0.0, le=1e4,
        description="fill-in passes: a predicted gap this large gets one, and a pass is kept only if it adds this "
                    "much covered area [cm2]",
    )
    fill_cross_track_mm: Float = Field(
        7.5, ge=0.0, le=50.0,
        description="fill-in passes: the gaps filled are those of the strips as planned and of the strips shifted "
                    "alternately by +- this across the track, so a raised surface where two swaths barely meet stays "
                    "covered when the flown strips drift apart (docs/survey.md sec. 6.2; 0: as planned only) [mm]",
    )

    @model_validator(mode="after")
    def _directions(self):
        for name in ("strip_axis_T", "up_T"):
            v = getattr(self, name)
            if v is not None and sum(x * x for x in v) == 0.0:
                raise ValueError(f"{name} must not be zero")
        return self


class SmootherConfig(_Model):
    """The Rauch-Tung-Striebel smoother over the filter's history after the flight
    (:mod:`evnav.nav.smoother`, docs/navigation.md, sec. 7)."""

    enabled: StrictBool = Field(False, description="smooth the navigator's poses after the flight; summary nav.smoothed_* [-]")
    epoch_s: Float = Field(
        1.0, gt=0.0, le=60.0, json_schema_extra=EXPERT,
        description="shortest interval between the history's epochs (3 n^2 numbers each, n the filter's states) [s]",
    )
    cut_at_acquisitions: StrictBool = Field(
        True, json_schema_extra=EXPERT,
        description="smooth nothing across an interval that fused an acquired fix (outside the linear model) [-]",
    )


class InspectionConfig(_Model):
    """The onboard inspection product (:mod:`evnav.inspection`): profiles placed with the navigator's
    poses, the surface map in cells, coverage and gaps, the as-built map, damage detections; written to
    the results folder's ``inspection/`` (docs/inspection.md). Region: ``survey.region``, else the faces
    the profiles hit."""

    enabled: StrictBool | None = Field(
        None, description="build the product (none: when the scenario has damage or a survey region) [-]"
    )
    cell_mm: Float = Field(5.0, ge=1.0, le=100.0, description="edge of the map's cells [mm]")
    min_density_per_mm2: Float = Field(
        0.5, gt=0.0, le=100.0, description="points a cell needs per mm^2 (within incidence and range) to be covered [1/mm^2]"
    )
    max_incidence_deg: Float = Field(60.0, gt=0.0, le=90.0, description="largest incidence a covering point may have [deg]")
    range_min_mm: Float | None = Field(None, gt=0.0, description="calibrated range, near end (none: the laser rig's) [mm]")
    range_max_mm: Float | None = Field(None, gt=0.0, description="calibrated range, far end (none: the laser rig's) [mm]")
    gap_min_cm2: Float = Field(10.0, ge=0.0, description="uncovered patches at least this large are listed [cm^2]")
    asbuilt_radius_mm: Float = Field(
        100.0, gt=0.0, le=1000.0,
        description="radius of the as-built map's low-pass (a local plane of the cell means) [mm]",
    )
    neighbourhood_mm: Float = Field(
        60.0, gt=0.0, le=500.0, json_schema_extra=EXPERT,
        description="radius of the local plane a cell's deviation is compared with [mm]",
    )
    bin_mm: Float = Field(1.0, gt=0.1, le=20.0, json_schema_extra=EXPERT, description="bins the detection tests [mm]")
    max_pose_sigma_mm: Float = Field(
        5.0, gt=0.0, le=1000.0,
        description="damage is sought with points whose pose 1-sigma along the surface normal is at most this [mm]",
    )
    feature_clear_mm: Float = Field(
        20.0, ge=0.0, le=500.0,
        description="damage is sought this far from the model's edges and small features (pose error x ~4) [mm]",
    )
    registration_mm: Float = Field(
        0.0, ge=0.0, le=10.0, json_schema_extra=EXPERT,
        description="registration error added to the level of detection (M3C2's reg) [mm]",
    )
    z_min: Float = Field(
        5.0, gt=0.0, le=100.0, json_schema_extra=EXPERT,
        description="a detection's mean residual over the reference's error, at least [-]",
    )
    min_bins: Int = Field(3, ge=1, le=10000, json_schema_extra=EXPERT, description="bins a detection spans, at least [-]")
    batch_profiles: Int = Field(
        64, ge=1, le=10000, json_schema_extra=EXPERT, description="profiles placed per closest-point query [-]"
    )
    point_stride: Int = Field(
        2, ge=1, le=64, json_schema_extra=EXPERT, description="keep every k-th point of a profile (cost, memory) [-]"
    )
    anchor_stride: Int = Field(
        16, ge=0, le=1024, json_schema_extra=EXPERT,
        description="query every k-th kept point of a profile exactly, the others in certified closed form "
                    "(exact to 1e-9 m, docs/inspection.md; 0: every point queried) [-]",
    )
    ray_cast: bool = Field(
        False, json_schema_extra=EXPERT,
        description="deviation from each point's own laser ray (about 2x cheaper; differs from the closest points "
                    "near features made of separate, intersecting parts: docs/inspection.md)",
    )
    register_strips: StrictBool = Field(
        True,
        description="register each survey strip to the surface the strips before it measured where they overlap "
                    "(a normal offset varying along the strip, two tilts: docs/inspection.md sec. 7)",
    )
    strip_knot_s: Float = Field(
        20.0, ge=0.0, le=10000.0, json_schema_extra=EXPERT,
        description="a strip's normal offset is piecewise linear in time with knots this far apart (0: one offset) [s]",
    )
    strip_sigma_offset_mm: Float = Field(
        2.0, gt=0.0, le=1000.0, json_schema_extra=EXPERT,
        description="prior 1-sigma of a strip's normal offset (the navigator's pose, registered to the model) [mm]",
    )
    strip_sigma_tilt_deg: Float = Field(
        0.006, gt=0.0, le=90.0, json_schema_extra=EXPERT,
        description="prior 1-sigma of a strip's two tilts (a tilt fitted on the overlap at a swath's edge "
                    "extrapolates that edge's error over the swath: held near the navigator's) [deg]",
    )
    step_min_mm: Float = Field(
        1.0, gt=0.0, le=100.0, json_schema_extra=EXPERT,
        description="a jump of the model's surface height between neighbouring cells this large is a step edge [mm]",
    )
    step_clear_mm: Float = Field(
        10.0, ge=0.0, le=500.0,
        description="damage is not sought this close to the model's step edges (the pose's 3-sigma along the "
                    "surface; 0: no mask) [mm]",
    )
    detect_per_strip: StrictBool = Field(
        True,
        description="test each survey strip's points against that strip's own reference and merge the strips' "
                    "detections (the step left between strips never enters a reference: docs/inspection.md sec. 5)",
    )
    strip_merge_mm: Float = Field(
        15.0, ge=0.0, le=500.0, json_schema_extra=EXPERT,
        description="with detect_per_strip, detections of one sign from two strips this close are one defect (the "
                    "strips' placements differ along the surface by the pose error, which the registration leaves) [mm]",
    )
    features_all_faces: StrictBool = Field(
        True,
        description="the model's edges and small features are found over every face near the region, not only "
                    "the region's own (whose cone leaves out a handrail's walls, a bolt's sides: docs/inspection.md sec. 5)",
    )
    near_register: StrictBool = Field(
        False,
        description="register each strip's points to the model's features along the surface, in windows, and test "
                    "the placed ones closer to the features (near_clear_mm instead of feature_clear_mm: "
                    "docs/inspection.md sec. 8)",
    )
    near_clear_mm: Float = Field(
        5.0, ge=0.0, le=500.0,
        description="with near_register, the placed points are tested this far from the model's features and steps [mm]",
    )
    near_window_s: Float = Field(
        4.0, gt=0.0, le=1000.0, json_schema_extra=EXPERT,
        description="with near_register, a strip's points are registered in windows of this much of its time [s]",
    )
    near_max_shift_mm: Float = Field(
        35.0, gt=0.0, le=200.0, json_schema_extra=EXPERT,
        description="with near_register, the largest along-surface shift searched (the pose's error along the "
                    "track reached 27 mm on survey-patch) [mm]",
    )
    near_min_edge_mm: Float = Field(
        20.0, gt=0.0, le=10000.0, json_schema_extra=EXPERT,
        description="with near_register, a direction is corrected when a shift along it costs at least this much "
                    "edge of a 1 mm step [mm]",
    )
    reference_leverage: StrictBool = Field(
        False,
        description="the reference's error at a cell is its neighbours' scatter times the neighbourhood plane's "
                    "leverage there, so a one-sided neighbourhood (a strip's end, the region's edge) needs a deeper "
                    "residual (docs/inspection.md sec. 5 step 2)",
    )
    relief_reach_mm: Float = Field(
        50.0, ge=0.0, le=500.0,
        description="a bump with the model's own relief of at least relief_frac of its height within this distance "
                    "along the surface is a raised feature moved by the pose error and is dropped (0: off; "
                    "docs/inspection.md sec. 5 step 6) [mm]",
    )
    relief_frac: Float = Field(
        0.7, gt=0.0, le=10.0, json_schema_extra=EXPERT,
        description="with relief_reach_mm, the share of a bump's height the model's relief must reach to explain it [-]",
    )
    report_depth_min_mm: Float = Field(
        0.3, ge=0.0, le=100.0,
        description="the decision threshold: a detection shallower (a bump: lower) than this is not reported; a hole "
                    "always is (0: off; docs/inspection.md sec. 5 step 7, docs/results.md sec. 15.13) [mm]",
    )

    @model_validator(mode="after")
    def _range(self):
        if self.range_min_mm is not None and self.range_max_mm is not None and self.range_min_mm >= self.range_max_mm:
            raise ValueError(f"range_min_mm={self.range_min_mm} must be below range_max_mm={self.range_max_mm}")
        return self


class ControlConfig(_Model):
    """The onboard controller (:func:`evnav.control.factory.build_controller`, design in
    docs/control.md). Lengths in m, speeds in m/s, angular rates and bandwidths in rad/s, angles in deg."""

    rate_hz: Float = Field(10.0, ge=1.0, le=100.0, description="control rate; one thruster command per period [Hz]")
    # expert settings: Controller's keywords (docs/control.md gives the reasoning of each default)
    omega_trans_rad_s: Float = Field(
        0.1, gt=0.0, le=10.0, json_schema_extra=EXPERT, description="translation loop bandwidth [rad/s]",
    )
    zeta_trans: Float = Field(0.8, gt=0.0, le=5.0, json_schema_extra=EXPERT, description="translation loop damping ratio [-]")
    int_ratio: Float = Field(
        0.1, gt=0.0, le=1.0, json_schema_extra=EXPERT, description="integral pole as a share of the translation bandwidth [-]",
    )
    omega_att_rad_s: Float = Field(0.5, gt=0.0, le=10.0, json_schema_extra=EXPERT, description="attitude loop bandwidth [rad/s]")
    zeta_att: Float = Field(1.0, gt=0.0, le=5.0, json_schema_extra=EXPERT, description="attitude loop damping ratio [-]")
    v_max_mps: Float = Field(0.065, gt=0.0, le=1.0, json_schema_extra=EXPERT, description="limit of the commanded speed [m/s]")
    accel_frac: Float = Field(
        0.5, gt=0.0, le=1.0, json_schema_extra=EXPERT,
        description="share of the per-axis force authority the commands may use [-]",
    )
    torque_frac: Float = Field(
        0.5, gt=0.0, le=1.0, json_schema_extra=EXPERT,
        description="share of the per-axis torque authority the commands may use (with accel_frac at most 1) [-]",
    )
    int_max_frac: Float = Field(
        0.1, gt=0.0, le=1.0, json_schema_extra=EXPERT, description="the integral's share of the force limit [-]",
    )
    int_zone_m: Float = Field(
        0.01, gt=0.0, le=1.0, json_schema_extra=EXPERT, description="position error beyond which the integral holds [m]",
    )
    rate_max_rad_s: Float = Field(
        0.05, gt=0.0, le=1.0, json_schema_extra=EXPERT, description="limit of the commanded attitude-correction rate [rad/s]",
    )
    pos_deadband_m: Float = Field(
        0.001, ge=0.0, le=0.1, json_schema_extra=EXPERT, description="deadband on the position error [m]",
    )
    vel_deadband_mps: Float = Field(
        2e-5, ge=0.0, le=0.01, json_schema_extra=EXPERT, description="deadband on the velocity error [m/s]",
    )
    att_deadband_deg: Float = Field(
        0.01, ge=0.0, le=5.0, json_schema_extra=EXPERT, description="deadband on the attitude error [deg]",
    )
    rate_deadband_rad_s: Float = Field(
        5e-5, ge=0.0, le=0.01, json_schema_extra=EXPERT, description="deadband on the rate error [rad/s]",
    )
    ff_tau_s: Float = Field(
        1.0, gt=0.0, le=100.0, json_schema_extra=EXPERT,
        description="low-pass time constant of the differenced reference feed-forward [s]",
    )
    # the keep-out monitor (evnav.control.keepout, docs/control.md "Keep-out monitor")
    keepout_monitor: StrictBool = Field(
        True, description="stop, back off along the normal and hold when the estimate comes within the keep-out",
    )
    keepout_m: Float = Field(
        0.4, gt=0.0, le=0.9, description="distance from the model the estimate, less its k sigma, keeps [m]",
    )
    keepout_hysteresis_m: Float = Field(
        0.02, ge=0.0, le=0.2, description="margin above keepout_m to stop backing off and to resume the path [m]",
    )
    keepout_backoff_mps: Float = Field(
        0.01, gt=0.0, le=0.076, json_schema_extra=EXPERT, description="speed of the back-off and of the return [m/s]",
    )
    keepout_backoff_max_m: Float = Field(
        0.25, gt=0.0, le=0.5, json_schema_extra=EXPERT,
        description="longest back-off from the path (the laser must still reach the surface) [m]",
    )
    keepout_brake_mps2: Float = Field(
        2e-3, gt=0.0, le=0.1, json_schema_extra=EXPERT,
        description="deceleration the monitor's braking path assumes (half the controller's limit) [m/s^2]",
    )
    keepout_sigmas: Float = Field(
        3.0, ge=0.0, le=10.0, json_schema_extra=EXPERT,
        description="k: the estimate's sigma along the normal counts k times [-]",
    )


    @model_validator(mode="after")
    def _authority(self):
        if self.accel_frac + self.torque_frac > 1.0 + 1e-12:
            raise ValueError(f"accel_frac={self.accel_frac} + torque_frac={self.torque_frac} must not exceed 1")
        return self


class MountConfig(_Model):
    """A sensor's pose in the body frame B: where its origin is and how its axes are turned."""

    position_B_m: Vec3 = Field((0.0, 0.0, 0.0), description="sensor origin in B [m]")
    rotation_B_deg: Vec3 = Field(
        (0.0, 0.0, 0.0), description="rotation vector taking sensor axes to B axes, C_B<sensor> = exp(phi) [deg]"
    )


class RecordingConfig(_Model):
    """Recordings (docs/recordings.md): what ``evnav simulate`` writes, and how ``evnav replay`` reads a
    recording or a ROS 2 bag."""

    enabled: StrictBool = Field(False, description="write recording.mcap with every simulate run (same as --record)")
    foxglove: StrictBool = Field(True, description="also write the Foxglove views: point clouds, frames, model, plots")
    chunk_kib: Int = Field(
        1024, ge=16, le=65536, json_schema_extra=EXPERT,
        description="chunk size before compression; a killed run loses at most the last chunk [KiB]",
    )
    imu_topic: str = Field("/imu", min_length=1, description="ROS 2 bag: topic of the sensor_msgs/msg/Imu samples")
    laser_topic: str = Field(
        "/laser/points", min_length=1, description="ROS 2 bag: topic of the sensor_msgs/msg/PointCloud2 profiles"
    )
    laser_frame_id: str = Field("laser", min_length=1, description="ROS 2 bag: header.frame_id of the profiles (frame S)")
    laser_units: Literal["m", "mm"] = Field("m", description="ROS 2 bag: units of the profile points")
    imu_mount: MountConfig = Field(
        default_factory=MountConfig, description="ROS 2 bag: the IMU's axes in B (its rotation is used; lever arm ignored)"
    )
    laser_mount: MountConfig | None = Field(
        None, description="replay: the laser sensor frame S in B; none: the nominal mount of the laser rig (laser section)"
    )
    max_imu_gap_s: Float = Field(
        0.1, gt=0.0, le=10.0,
        description="longest interval one IMU sample may span in replay; past it the navigator marks itself lost [s]",
    )
    initial_p_T_m: Vec3 | None = Field(
        None, description="replay without a recorded state: initial position of B in T [m]"
    )
    initial_att_TB_deg: Vec3 | None = Field(
        None, description="replay without a recorded state: initial attitude, rotation vector taking B to T [deg]"
    )
    initial_v_T_mps: Vec3 = Field(
        (0.0, 0.0, 0.0), description="replay without a recorded state: initial velocity relative to T, T axes [m/s]"
    )

    @model_validator(mode="after")
    def _initial_pose(self):
        if (self.initial_p_T_m is None) != (self.initial_att_TB_deg is None):
            raise ValueError("give recording.initial_p_T_m and recording.initial_att_TB_deg together")
        return self
class BoundsConfig(_Model):
    """What every run of the scenario must achieve, judged on its summary after the flight
    (:mod:`evnav.sim.verdict`); the bounds do not change the flight, so a campaign's config hash
    leaves them out. A run whose end error or 3-sigma excursion is out of bounds has diverged."""

    pos_err_final_max_mm: Float = Field(5.0, gt=0.0, description="position error at the end [mm]")
    beyond_3sigma_max_s: Float = Field(
        10.0, ge=0.0, description="longest stretch with a pose error beyond 3 sigma on some axis [s]"
    )
    nees_mean_max: Float = Field(30.0, gt=0.0, description="time-averaged NEES of the 15 navigation states [-]")
    standoff_min_m: Float = Field(0.4, ge=0.0, description="closest true distance to the as-built surface [m]")
    standoff_max_m: Float = Field(0.9, gt=0.0, description="farthest true distance to the as-built surface [m]")
    speed_max_mps: Float = Field(0.076, gt=0.0, description="true speed in the orbit frame [m/s]")


def _size_mm(v: float | None) -> float | None:
    if v is not None and not 1.0 <= v <= 1000.0:
        raise ValueError("size must be within 1-1000 mm")
    return v


class DefectConfig(_Model):
    """One defect put into the as-built surface (never into the shape model); shapes and their
    sources in :mod:`evnav.sim.defects`."""

    kind: Literal["crater", "dent", "gouge", "hole", "missing_panel", "protrusion"] = Field(
        description="the defect's shape (evnav.sim.defects)"
    )
    centre_T: Vec3 = Field(
        description="a point in T; the defect sits where the nearest model surface is (at most 0.5 m away) [m]"
    )
    size_mm: Float = Field(
        description="rim-crest diameter (crater), diameter (dent, hole, protrusion) or length (gouge, missing_panel) [mm]"
    )
    width_mm: Float | None = Field(None, description="width of a gouge or a missing panel; not for round kinds [mm]")
    depth_mm: Float | None = Field(
        None, gt=0.0, le=1000.0,
        description="depth below the surface (crater, dent, gouge), panel thickness, or protrusion height; "
        "not for a hole (it goes through: its depth is what lies below) [mm]",
    )
    axis_T: Vec3 | None = Field(
        None, description="direction of the length in T (projected onto the surface); none: z_T's projection [-]"
    )
    rim_frac: Float = Field(0.2, ge=0.0, le=1.0, description="crater lip height / depth (Pike 1977) [-]")

    @field_validator("size_mm", "width_mm")
    @classmethod
    def _size(cls, v):
        return _size_mm(v)

    @model_validator(mode="after")
    def _shape(self):
        k, D, W, d = self.kind, self.size_mm, self.width_mm, self.depth_mm
        if k in ("gouge", "missing_panel"):
            if W is None:
                raise ValueError(f"a {k} needs width_mm")
            if W > D:
                raise ValueError(f"width_mm {W} exceeds size_mm {D} (size is the length)")
        elif W is not None:
            raise ValueError(f"a {k} is round: give its diameter as size_mm, not width_mm")
        if k == "hole":
            if d is not None:
                raise ValueError("a hole goes through the skin: leave depth_mm out (its depth is what lies below)")
            return self
        if d is None:
            raise ValueError(f"a {k} needs depth_mm")
        most = {"crater": D, "dent": 0.5 * D, "gouge": W, "missing_panel": W, "protrusion": 0.5 * D}[k]
        if d > most:
            raise ValueError(f"depth_mm {d} is more than a {k} of that size can have ({most:g} mm)")
        return self


class PopulationConfig(_Model):
    """A random population of impact damage over a region: Poisson in number (density × the model's
    surface area in the box), uniform over that surface, sizes from a power law."""

    kind: Literal["crater", "dent", "protrusion"] = Field("crater", description="the shape of every defect of it")
    box_min_T: Vec3 = Field(description="region: lower corner of a box in T [m]")
    box_max_T: Vec3 = Field(description="region: upper corner of the box in T [m]")
    normal_T: Vec3 | None = Field(
        None, description="only surfaces whose outward normal lies within cone_deg of this direction (none: all) [-]"
    )
    cone_deg: Float = Field(90.0, gt=0.0, le=180.0, description="half-angle of that cone [deg]")
    density_per_m2: Float = Field(gt=0.0, description="mean number of defects per m² of surface [1/m^2]")
    d_min_mm: Float = Field(description="smallest diameter [mm]")
    d_max_mm: Float = Field(description="largest diameter [mm]")
    exponent: Float = Field(
        2.5, gt=0.0, le=10.0,
        description="cumulative power law N(>D) ∝ D^-exponent, as impact fluxes are quoted (Grün et al. 1985) [-]",
    )
    depth_ratio: tuple[Float, Float] = Field(
        (0.2, 0.5), description="depth (or height) / diameter, drawn uniformly in [low, high] [-]"
    )
    seed: Int | Literal["run"] = Field(
        0, description="this population's own random seed, or run: drawn from the run's seed, a new population "
                       "for every seed of a campaign (independent defects for a POD study) [-]",
    )

    @field_validator("seed", mode="before")
    @classmethod
    def _seed(cls, v):
        if v != "run" and not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
            raise ValueError(f"seed {v!r} must be a non-negative integer or run")
        return v

    @field_validator("d_min_mm", "d_max_mm")
    @classmethod
    def _size(cls, v):
        return _size_mm(v)

    @model_validator(mode="after")
    def _ranges(self):
        if not all(a < b for a, b in zip(self.box_min_T, self.box_max_T)):
            raise ValueError(f"box_min_T {list(self.box_min_T)} must be below box_max_T {list(self.box_max_T)} on every axis")
        if not self.d_min_mm < self.d_max_mm:
            raise ValueError(f"d_min_mm {self.d_min_mm} must be below d_max_mm {self.d_max_mm}")
        lo, hi = self.depth_ratio
        top = 1.0 if self.kind == "crater" else 0.5
        if not 0.0 < lo <= hi <= top:
            raise ValueError(f"depth_ratio {list(self.depth_ratio)} must satisfy 0 < low <= high <= {top:g} for a {self.kind}")
        if self.normal_T is not None and sum(x * x for x in self.normal_T) == 0.0:
            raise ValueError("normal_T must not be zero")
        return self


class DamageConfig(_Model):
    """Damage in the as-built surface the laser sees (never in the shape model the navigator knows):
    explicit defects and random populations, and how finely the as-built mesh is refined around them.
    Shapes: :mod:`evnav.sim.defects`; placement and refinement: :mod:`evnav.sim.damage`."""

    defects: list[DefectConfig] = Field(default_factory=list, description="world: explicit defects")
    populations: list[PopulationConfig] = Field(default_factory=list, description="world: random populations")
    vertices_across: Int = Field(
        12, ge=10, le=200, json_schema_extra=EXPERT,
        description="mesh vertices across each defect's smallest dimension (refined locally) [-]",
    )
    step_edge_mm: Float = Field(
        0.5, gt=0.01, le=10.0, json_schema_extra=EXPERT,
        description="longest mesh edge along a hole's or missing panel's outline (its wall width) [mm]",
    )
    max_new_faces: Int = Field(
        2_000_000, ge=1000, le=50_000_000, json_schema_extra=EXPERT,
        description="refuse a refinement that adds more faces (~0.25 kB each) [-]",
    )


class ScenarioConfig(_Model):
    """One closed-loop run: the sections below, a seed and a duration."""

    name: str = Field("default", description="scenario name (results folder runs/<time>-<name>-s<seed>)")
    description: str = Field("", description="one line shown by evnav scenarios")
    seed: Int = Field(1, ge=0, description="seed of every random stream of the run [-]")
    duration_s: Float = Field(600.0, gt=0.0, le=86400.0, description="simulated time [s]")
    target: TargetConfig = Field(default_factory=TargetConfig)
    orbit: OrbitConfig = Field(default_factory=OrbitConfig)
    imu: ImuConfig = Field(default_factory=ImuConfig)
    laser: LaserConfig = Field(default_factory=LaserConfig)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    nav: NavConfig = Field(default_factory=NavConfig)
    guidance: GuidanceConfig = Field(default_factory=GuidanceConfig)
    survey: SurveyConfig = Field(default_factory=SurveyConfig)
    inspection: InspectionConfig = Field(default_factory=InspectionConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    smoother: SmootherConfig = Field(default_factory=SmootherConfig)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)
    bounds: BoundsConfig = Field(default_factory=BoundsConfig)
    damage: DamageConfig = Field(default_factory=DamageConfig)

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not v or any(c in v for c in "/\\"):
            raise ValueError(f"scenario name {_quote(v)} must be non-empty without path separators")
        return v

    @model_validator(mode="after")
    def _rates(self):
        ratio = self.imu.rate_hz / self.control.rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"control.rate_hz={self.control.rate_hz} must divide imu.rate_hz={self.imu.rate_hz}"
            )
        if self.laser.rate_hz > self.imu.rate_hz:
            raise ValueError(f"laser.rate_hz={self.laser.rate_hz} exceeds imu.rate_hz={self.imu.rate_hz}")
        if self.nav.scan_window_s < 2.0 / self.laser.rate_hz:
            raise ValueError(f"nav.scan_window_s={self.nav.scan_window_s} holds fewer than two profiles")
        for a, b in self.laser.dropouts_s:
            if not b > a >= 0.0:
                raise ValueError(f"laser.dropouts_s entry [{a}, {b}] must have 0 <= start < end")
        if self.vehicle.propellant_kg >= self.vehicle.mass_kg:
            raise ValueError(f"vehicle.propellant_kg={self.vehicle.propellant_kg} must be below "
                             f"vehicle.mass_kg={self.vehicle.mass_kg}")
        return self


SECTIONS: dict[str, type[_Model]] = {
    name: f.annotation for name, f in ScenarioConfig.model_fields.items() if isinstance(f.annotation, type)
    and issubclass(f.annotation, _Model)
}

# ---------------------------------------------------------------- errors in one line

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 3, 6, 6, 4
_REPR.maxstring = _REPR.maxother = QUOTE_CHARS


def _quote(value, limit: int = QUOTE_CHARS) -> str:
    """``repr`` of ``value`` in at most ``limit`` characters, however large the value (bounded work)."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _one_line(err: ValidationError, source: str) -> str:
    errors = err.errors()
    parts = []
    for e in errors[:_MAX_ERRORS]:
        loc = ".".join(_quote(x, 40).strip("'") if not isinstance(x, str) else x[:40] for x in e["loc"]) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        val = e.get("input")
        shown = "" if isinstance(val, dict) or e["type"] == "value_error" else f" (got {_quote(val)})"
        parts.append(f"{loc}: {msg[:200]}{shown}")
    more = f"; and {len(errors) - _MAX_ERRORS} more" if len(errors) > _MAX_ERRORS else ""
    return f"{source}: " + "; ".join(parts) + more


def _check_size(data, source: str) -> None:
    """Refuse data nested deeper than :data:`MAX_DEPTH` or holding more than :data:`MAX_VALUES` values
    once aliases are expanded; iterative, and stops at the limit (shared references count each time)."""
    stack, count = [(data, 0)], 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise ConfigError(f"{source}: holds more than {MAX_VALUES} values (anchors and aliases expanded); "
                              "a scenario has a few hundred")
        if isinstance(node, dict):
            children = list(node.keys()) + list(node.values())
        elif isinstance(node, (list, tuple)):
            children = node
        else:
            continue
        if depth >= MAX_DEPTH:
            raise ConfigError(f"{source}: nested deeper than {MAX_DEPTH} levels; a scenario has 4")
        stack.extend((c, depth + 1) for c in children)


def _yaml_value(text: str, source: str):
    """Safe-load YAML ``text``; every error the parser raises becomes a :class:`ConfigError`."""
    try:
        depth = 0  # the event stream is iterative: refuse deep nesting before the recursive composer sees it
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > MAX_DEPTH:
                    raise ConfigError(f"{source}: nested deeper than {MAX_DEPTH} levels; a scenario has 4")
            elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
        return yaml.safe_load(text)
    except ConfigError:
        raise
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or (str(e).splitlines() or [""])[0]
        raise ConfigError(f"{source}: not valid YAML{where}" + (f": {problem[:QUOTE_CHARS]}" if problem else "")) from None
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply") from None
    except Exception as e:  # the constructors raise ValueError, OverflowError, ... (a bad date, !!int x)
        first = (str(e).splitlines() or [""])[0][:QUOTE_CHARS]
        raise ConfigError(f"{source}: not valid YAML ({type(e).__name__}: {first})") from None


# ---------------------------------------------------------------- reading and overriding


def parse_config(data: dict, source: str = "config") -> ScenarioConfig:
    """Validate a dict into a :class:`ScenarioConfig`, raising :class:`ConfigError` in one line."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of settings, got {type(data).__name__}")
    _check_size(data, source)
    for name, cls in SECTIONS.items():  # a renamed key: the one-line message names its new name
        section = data.get(name)
        for old in cls._renamed if isinstance(section, dict) else ():
            if old in section:
                raise ConfigError(f"{source}: {_renamed_message(cls, old, section[old])}")
    try:
        return ScenarioConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_one_line(e, source)) from None
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply") from None


def load_config(path: Path) -> ScenarioConfig:
    """Read a scenario YAML file (safe loading); a relative ``target.file`` is taken from the file's folder."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read scenario file ({e.strerror or e})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_FILE_BYTES // 1000} kB; a scenario file is a few kB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte 0x{raw[e.start]:02x} at offset {e.start})") from None
    data = _yaml_value(text, str(path))
    cfg = parse_config({} if data is None else data, str(path))
    if cfg.target.file is not None and not cfg.target.file.is_absolute():
        cfg.target.file = (path.parent / cfg.target.file).resolve()
    return cfg


def parse_sets(items: list[str], source: str = "--set") -> dict:
    """``--set`` arguments for :func:`override`: ``["nav.prediction=imu", "laser.dropouts_s=[[1, 2]]"]``
    -> ``{"nav.prediction": "imu", ...}``, each value read as YAML (a scalar or a list). The command
    line (simulate, replay, campaign) and the benchmark scripts share it."""
    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not k for k in key.split(".")):
            raise ConfigError(f"{source}: expected KEY=VALUE (section.key=value), got {_quote(item)}")
        if key in out:
            raise ConfigError(f"{source}: {key} given twice")
        out[key] = _yaml_value(text, f"{source} {key}")
    return out


def override(cfg: ScenarioConfig, dotted: dict, source: str = "command line") -> ScenarioConfig:
    """Apply ``{"nav.scan_window_s": 0.5, "guidance.legs.0.speed_mps": 0.02, ...}`` overrides and
    re-validate the whole tree; an unknown section names the key, a renamed key its new name."""
    data = cfg.model_dump(mode="python")
    for key, value in dotted.items():
        node = data
        *head, last = str(key).split(".")
        for k in head:
            if isinstance(node, dict) and k in node and isinstance(node[k], (dict, list)):
                node = node[k]
            elif isinstance(node, list) and k.isdigit() and int(k) < len(node):
                node = node[int(k)]
            else:
                raise ConfigError(f"{source}: unknown setting {_quote(str(key))} ({_quote(k)} is not a section or list index)")
        if isinstance(node, list):
            if not (last.isdigit() and int(last) < len(node)):
                raise ConfigError(f"{source}: unknown setting {_quote(str(key))} ({_quote(last)} is not a list index)")
            node[int(last)] = value
        else:
            node[last] = value
    return parse_config(data, source)


def dump_config(cfg: ScenarioConfig) -> str:
    """The resolved config as YAML (written beside every run's results)."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def is_expert(field) -> bool:
    """Whether a pydantic ``FieldInfo`` is marked as an expert setting."""
    extra = field.json_schema_extra
    return isinstance(extra, dict) and bool(extra.get("expert"))
