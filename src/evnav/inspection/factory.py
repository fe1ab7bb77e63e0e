"""Build the :class:`~evnav.inspection.product.Inspector` from its config section (plain arguments inside)."""

from __future__ import annotations

import numpy as np

from evnav.geometry.shape import ShapeModel
from evnav.inspection.product import InspectionParams, Inspector, Region


def build_inspector(cfg, model: ShapeModel, T_OT, T_BS, rig_range_m: tuple[float, float], region_cfg=None,
                    strip_starts_s=None) -> Inspector:
    """``cfg`` an :class:`evnav.config.InspectionConfig`, ``rig_range_m`` the laser's working range [m]
    (used where the section leaves the calibrated range unset), ``region_cfg`` a
    :class:`evnav.config.RegionConfig` or None (the faces the profiles hit), ``strip_starts_s`` the
    plan's survey strip start times [s] (:func:`strip_starts`; None: no strip registration)."""
    return Inspector(model, np.asarray(T_OT, float), np.asarray(T_BS, float), inspection_params(cfg, rig_range_m),
                     inspection_region(region_cfg), strip_starts_s)


def strip_times(pieces) -> list[float]:
    """The start times [s] of a path's survey strips from its ``pieces`` ``(name, t_start, t_end)``
    (:class:`evnav.control.path.LegPath`)."""
    return [float(a) for n, a, _ in pieces if n.startswith("strip ")]


def strip_starts(pieces) -> list[float] | None:
    """:func:`strip_times`, None if the path has fewer than two strips (nothing to register)."""
    s = strip_times(pieces)
    return s if len(s) > 1 else None


def inspection_params(cfg, rig_range_m: tuple[float, float]) -> InspectionParams:
    """The plain settings of the section ``cfg`` (:func:`build_inspector`)."""
    lo = rig_range_m[0] if cfg.range_min_mm is None else cfg.range_min_mm * 1e-3
    hi = rig_range_m[1] if cfg.range_max_mm is None else cfg.range_max_mm * 1e-3
    params = InspectionParams(
        cell_m=cfg.cell_mm * 1e-3, min_density_per_mm2=cfg.min_density_per_mm2, max_incidence_deg=cfg.max_incidence_deg,
        range_m=(lo, hi), gap_min_m2=cfg.gap_min_cm2 * 1e-4, asbuilt_radius_m=cfg.asbuilt_radius_mm * 1e-3,
        neighbourhood_m=cfg.neighbourhood_mm * 1e-3, bin_m=cfg.bin_mm * 1e-3, feature_clear_m=cfg.feature_clear_mm * 1e-3,
        max_pose_sigma_m=cfg.max_pose_sigma_mm * 1e-3,
        registration_m=cfg.registration_mm * 1e-3,
        z_min=cfg.z_min, min_bins=cfg.min_bins, batch_profiles=cfg.batch_profiles, point_stride=cfg.point_stride,
        anchor_stride=cfg.anchor_stride, ray_cast=cfg.ray_cast, register_strips=cfg.register_strips,
        strip_knot_s=cfg.strip_knot_s, strip_sigma_offset_m=cfg.strip_sigma_offset_mm * 1e-3,
        strip_sigma_tilt_rad=float(np.radians(cfg.strip_sigma_tilt_deg)),
        step_min_m=cfg.step_min_mm * 1e-3, step_clear_m=cfg.step_clear_mm * 1e-3,
        detect_per_strip=cfg.detect_per_strip, features_all_faces=cfg.features_all_faces,
        strip_merge_m=cfg.strip_merge_mm * 1e-3, near_register=cfg.near_register,
        near_window_s=cfg.near_window_s, near_clear_m=cfg.near_clear_mm * 1e-3,
        near_max_shift_m=cfg.near_max_shift_mm * 1e-3, near_min_edge_m=cfg.near_min_edge_mm * 1e-3,
        reference_leverage=cfg.reference_leverage, relief_reach_m=cfg.relief_reach_mm * 1e-3,
        relief_frac=cfg.relief_frac, report_depth_min_m=cfg.report_depth_min_mm * 1e-3,
    )
    return params


def inspection_region(region_cfg) -> Region | None:
    """The :class:`Region` of a :class:`evnav.config.RegionConfig`, or None."""
    if region_cfg is None:
        return None
    return Region(tuple(region_cfg.box_min_T), tuple(region_cfg.box_max_T),
                  None if region_cfg.normal_T is None else tuple(region_cfg.normal_T), region_cfg.cone_deg)


def enabled(cfg) -> bool:
    """Whether a scenario builds the product: ``inspection.enabled``, else when it has damage or a survey region."""
    if cfg.inspection.enabled is not None:
        return cfg.inspection.enabled
    return bool(cfg.damage.defects or cfg.damage.populations or cfg.survey.region is not None)
