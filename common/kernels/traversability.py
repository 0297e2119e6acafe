"""Traversability scores: features -> geometric score T_g, classes -> appearance score T_a, fusion -> T_f.

Every score is a float32 array in [0, 1] (0 = untraversable, 1 = fully traversable) of the shape of its
inputs, typically a grid layer (nx, ny); NaN means unknown and stays unknown. Inputs are never modified.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.classes import N_CLASSES
from common.errors import ConfigError, GeometryMismatch
from common.settings import TraversabilitySettings

Score = NDArray[np.float32]
FusionMode = Literal["weighted_mean", "min", "max"]


def _same_shape(what: str, *arrays: NDArray[np.generic]) -> None:
    shapes = {a.shape for a in arrays}
    if len(shapes) > 1:
        raise GeometryMismatch(what, "arrays of one shape", sorted(shapes))


def feature_score(value: ArrayLike, critical: float) -> Score:
    """Score of one feature: ``1 - value / critical`` clipped to [0, 1].

    :param value: feature values (any shape), in the unit of ``critical`` (e.g. [deg] or [m]); NaN = unknown.
    :param critical: value at and above which the score is 0; finite and > 0.
    :returns: float32 of the shape of ``value``: 1 at 0, 0 at and above ``critical``; NaN stays NaN.
    :raises ConfigError: if ``critical`` is not finite and > 0.
    """
    if not (math.isfinite(critical) and critical > 0):
        raise ConfigError(f"critical value must be finite and > 0, got {critical!r}")
    # Divide in float32 by the float32 critical value, so that a value equal to it scores exactly 0.
    score = np.array(value, np.float32, copy=True)
    score /= np.float32(critical)
    np.subtract(np.float32(1.0), score, out=score)
    return np.clip(score, np.float32(0.0), np.float32(1.0), out=score)  # clip keeps NaN


class GeometricScores(NamedTuple):
    """Per-feature scores and their weighted combination, each float32 in [0, 1], NaN = unknown."""

    t_slope: Score
    t_step: Score
    t_roughness: Score
    t_geometric: Score


def geometric_score(slope_deg: ArrayLike, step_m: ArrayLike, roughness_m: ArrayLike,
                    s: TraversabilitySettings) -> GeometricScores:
    """Geometric traversability ``T_g = w1 T_slope + w2 T_step + w3 T_roughness``.

    :param slope_deg: slope [deg]; :param step_m: step height [m]; :param roughness_m: roughness [m];
        all of one shape (e.g. (nx, ny)), NaN = unknown.
    :param s: critical values, weights (summing to 1) and the veto switch.
    :returns: the three feature scores and ``T_g``, float32 of the input shape. ``T_g`` is NaN where any
        feature is NaN, except with ``s.hard_veto``: then it is 0 wherever any feature is at or above its
        critical value, even if another feature is unknown (one blocking feature is enough to know).
    :raises GeometryMismatch: if the shapes differ.
    """
    slope, step, rough = (np.asarray(a, np.float32) for a in (slope_deg, step_m, roughness_m))
    _same_shape("geometric features", slope, step, rough)
    t_slope = feature_score(slope, s.slope_critical_deg)
    t_step = feature_score(step, s.step_critical_m)
    t_rough = feature_score(rough, s.roughness_critical_m)
    w = s.weights
    t_g = t_slope * np.float32(w.slope)
    t_g += t_step * np.float32(w.step)
    t_g += t_rough * np.float32(w.roughness)
    if s.hard_veto:
        # NaN compares False, so an unknown feature neither triggers nor blocks the veto.
        blocked = ((slope >= np.float32(s.slope_critical_deg)) | (step >= np.float32(s.step_critical_m))
                   | (rough >= np.float32(s.roughness_critical_m)))
        # 0 where blocked, NaN elsewhere (0 / 0), and fmin(x, NaN) = x: a branch-free t_g[blocked] = 0.
        with np.errstate(invalid="ignore"):
            veto = np.float32(0.0) / blocked.astype(np.float32)
        np.fmin(t_g, veto, out=t_g)
    return GeometricScores(t_slope, t_step, t_rough, t_g)


#: One-sided 95 % quantile of the standard normal: features at this many sigmas of the height noise.
Z_95 = 1.6448536269514722


class FeatureBounds(NamedTuple):
    """Slope [deg], step [m] and roughness [m] at the upper bound of what the cell's height noise allows."""

    slope_deg: Score
    step_m: Score
    roughness_m: Score


def feature_upper_bounds(slope_deg: ArrayLike, step_m: ArrayLike, roughness_m: ArrayLike, variance_m2: ArrayLike,
                         resolution_m: float, z: float = Z_95) -> FeatureBounds:
    """The features a cell may have at ``z`` sigmas of its height noise (default: the one-sided 95 % bound).

    With ``s = sqrt(variance)``: a step or a slope compares two heights, each off by ``s``, so their
    difference by ``sqrt(2) s``; step ``+ z sqrt(2) s``; slope ``atan(tan(slope) + z sqrt(2) s / (2 res))``
    (the shortest baseline, two cells, as the central-difference slope); roughness ``+ z s``.

    :param variance_m2: height variance per cell [m^2]; NaN gives NaN bounds (unknown).
    :returns: float32 bounds of the input shape, each >= its feature.
    :raises GeometryMismatch: if the shapes differ.
    """
    slope, step, rough, var = (np.asarray(a, np.float32) for a in (slope_deg, step_m, roughness_m, variance_m2))
    _same_shape("features and variance", slope, step, rough, var)
    s = np.sqrt(np.maximum(var, np.float32(0.0)))
    spread = np.float32(z * math.sqrt(2.0)) * s
    slope_u = np.degrees(np.arctan(np.tan(np.radians(slope)) + spread / np.float32(2.0 * resolution_m)))
    return FeatureBounds(slope_u.astype(np.float32), (step + spread).astype(np.float32),
                         (rough + np.float32(z) * s).astype(np.float32))


def appearance_score(class_id: ArrayLike, scores: Sequence[float]) -> Score:
    """Appearance traversability ``T_a``: the score of each cell's (or pixel's) terrain class.

    :param class_id: class ids (any shape): uint8 (or another integer type) as in ``SemanticImage``, or
        float as the ``class_id`` layer travels in a GridMap (NaN = unknown).
    :param scores: ``T_a`` per class id, 13 values in id order (``Tunables.class_score_table()``).
    :returns: float32 of the shape of ``class_id``; NaN for unknown (255), for ids outside 0-12, and for
        NaN, non-finite or non-integral float ids.
    :raises ConfigError: if ``scores`` does not hold 13 values.
    """
    table = np.asarray(scores, np.float32)
    if table.shape != (N_CLASSES,):
        raise ConfigError(f"expected {N_CLASSES} class scores, got shape {table.shape}")
    ids = np.asarray(class_id)
    if ids.dtype == np.uint8:
        lut = np.full(256, np.nan, np.float32)
        lut[:N_CLASSES] = table
        return np.asarray(lut.take(ids), np.float32)
    if np.issubdtype(ids.dtype, np.integer):
        valid = (ids >= 0) & (ids < N_CLASSES)
    elif np.issubdtype(ids.dtype, np.floating):
        with np.errstate(invalid="ignore"):
            valid = (ids >= 0) & (ids < N_CLASSES) & (np.floor(ids) == ids)
    else:
        raise ConfigError(f"class ids must be an integer or float array, got dtype {ids.dtype}")
    out = np.full(ids.shape, np.nan, np.float32)
    out[valid] = table[ids[valid].astype(np.intp)]
    return out


def fuse(t_g: ArrayLike, t_a: ArrayLike, mode: FusionMode, w_g: float, w_a: float) -> Score:
    """Fused traversability ``T_f`` from ``T_g`` and ``T_a``.

    - ``weighted_mean``: ``w_g T_g + w_a T_a``;
    - ``min`` (conservative): ``min(w_g T_g, w_a T_a)``;
    - ``max`` (optimistic): ``max(w_g T_g, w_a T_a)``.

    Where ``T_a`` is NaN (no appearance evidence: no camera saw the cell, or all cameras are stale) the
    result is ``T_g`` itself, unweighted: geometry alone decides. Where ``T_g`` is NaN the result is NaN.

    :param t_g: geometric score, float, one shape with ``t_a`` (e.g. (nx, ny)); :param t_a: appearance score.
    :param mode: the fusion rule; :param w_g: weight of T_g; :param w_a: weight of T_a (``w_g + w_a = 1``
        is validated by ``FusionSettings``, not here).
    :returns: float32 of the input shape.
    :raises GeometryMismatch: if the shapes differ. :raises ConfigError: on an unknown ``mode``.
    """
    g = np.asarray(t_g, np.float32)
    a = np.asarray(t_a, np.float32)
    _same_shape("fusion inputs", g, a)
    wg = g * np.float32(w_g)
    wa = a * np.float32(w_a)
    if mode == "weighted_mean":
        fused = wg + wa
    elif mode == "min":
        fused = np.minimum(wg, wa)
    elif mode == "max":
        fused = np.maximum(wg, wa)
    else:
        raise ConfigError(f"fusion mode must be weighted_mean, min or max, got {mode!r}")
    no_appearance = np.isnan(a)
    fused[no_appearance] = g[no_appearance]
    return fused
