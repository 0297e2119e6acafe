"""Scores and fusion (common/kernels/traversability.py)."""

from __future__ import annotations

import numpy as np
import pytest

from common.classes import UNKNOWN, TerrainClass
from common.errors import ConfigError, GeometryMismatch
from common.kernels.traversability import appearance_score, feature_score, fuse, geometric_score
from common.settings import FeatureWeights, TraversabilitySettings, Tunables

NAN = np.nan
#: Critical values 30 deg, 0.15 m, 0.05 m; weights 0.5 / 0.3 / 0.2.
S = TraversabilitySettings(weights=FeatureWeights(slope=0.5, step=0.3, roughness=0.2))


def test_feature_score_is_one_at_zero_half_at_half_and_zero_at_and_above_critical() -> None:
    got = feature_score(np.array([0.0, 0.075, 0.15, 0.3, 10.0]), 0.15)
    np.testing.assert_allclose(got, [1.0, 0.5, 0.0, 0.0, 0.0], atol=1e-6)
    assert got.dtype == np.float32
    assert got[2] == 0.0  # exactly 0 at the critical value


def test_feature_score_keeps_unknown_unknown() -> None:
    got = feature_score(np.array([NAN, 0.0], np.float32), 30.0)
    assert np.isnan(got[0]) and got[1] == 1.0


def test_feature_score_rejects_a_non_positive_critical_value() -> None:
    with pytest.raises(ConfigError):
        feature_score(np.zeros(2), 0.0)


def test_geometric_score_is_the_weighted_sum_of_feature_scores() -> None:
    r = geometric_score(np.array([15.0]), np.array([0.0]), np.array([0.025]), S)
    assert r.t_slope[0] == pytest.approx(0.5)
    assert r.t_step[0] == pytest.approx(1.0)
    assert r.t_roughness[0] == pytest.approx(0.5)
    assert r.t_geometric[0] == pytest.approx(0.5 * 0.5 + 0.3 * 1.0 + 0.2 * 0.5)
    assert all(a.dtype == np.float32 for a in r)


def test_hard_veto_zeroes_a_cell_with_any_feature_at_or_above_critical() -> None:
    slope = np.array([30.0, 45.0, 0.0, 0.0])
    step = np.array([0.0, NAN, 0.2, 0.0])
    rough = np.array([0.0, 0.0, 0.0, 0.01])
    t_g = geometric_score(slope, step, rough, S).t_geometric
    # Cell 1: the veto holds although the step is unknown.
    np.testing.assert_allclose(t_g, [0.0, 0.0, 0.0, 0.5 + 0.3 + 0.2 * 0.8], atol=1e-6)


def test_without_veto_a_feature_at_critical_only_loses_its_weight() -> None:
    s = S.model_copy(update={"hard_veto": False})
    t_g = geometric_score(np.array([30.0]), np.array([0.0]), np.array([0.0]), s).t_geometric
    assert t_g[0] == pytest.approx(0.3 + 0.2)


@pytest.mark.parametrize("veto", [True, False])
def test_geometric_score_is_nan_where_a_feature_is_unknown_and_nothing_vetoes(veto: bool) -> None:
    s = S.model_copy(update={"hard_veto": veto})
    r = geometric_score(np.array([10.0, NAN]), np.array([NAN, 0.0]), np.array([0.0, 0.0]), s)
    assert np.all(np.isnan(r.t_geometric))
    assert np.isnan(r.t_step[0]) and r.t_slope[0] == pytest.approx(2.0 / 3.0)


def test_geometric_score_rejects_mismatched_shapes() -> None:
    with pytest.raises(GeometryMismatch):
        geometric_score(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 3)), S)


def test_appearance_score_looks_up_the_class_score_and_unknown_is_nan() -> None:
    table = Tunables().class_score_table()
    ids = np.array([[TerrainClass.ASPHALT_ROAD, TerrainClass.MUD], [UNKNOWN, 13]], np.uint8)
    got = appearance_score(ids, table)
    assert got.dtype == np.float32 and got.shape == (2, 2)
    assert got[0, 0] == pytest.approx(1.0) and got[0, 1] == pytest.approx(0.2)
    assert np.isnan(got[1, 0]) and np.isnan(got[1, 1])


def test_appearance_score_accepts_a_float_class_layer_with_nan() -> None:
    table = [i / 100 for i in range(13)]
    got = appearance_score(np.array([12.0, 0.0, NAN, 255.0, -1.0, 2.5], np.float32), table)
    np.testing.assert_allclose(got[:2], [0.12, 0.0], atol=1e-7)
    assert np.all(np.isnan(got[2:]))


def test_appearance_score_needs_thirteen_scores() -> None:
    with pytest.raises(ConfigError):
        appearance_score(np.zeros(3, np.uint8), [1.0] * 12)


T_G = np.array([0.8, 0.8, NAN, NAN], np.float32)
T_A = np.array([0.4, NAN, 0.4, NAN], np.float32)


@pytest.mark.parametrize(
    ("mode", "first"),
    [("weighted_mean", 0.6 * 0.8 + 0.4 * 0.4), ("min", 0.4 * 0.4), ("max", 0.6 * 0.8)],
)
def test_fusion_modes_and_fallback_to_geometry_without_appearance(mode: str, first: float) -> None:
    got = fuse(T_G, T_A, mode, 0.6, 0.4)  # type: ignore[arg-type]
    assert got.dtype == np.float32
    assert got[0] == pytest.approx(first)
    assert got[1] == pytest.approx(0.8)  # no appearance evidence: T_g alone, unweighted
    assert np.isnan(got[2]) and np.isnan(got[3])  # no geometry: unknown


def test_fuse_rejects_an_unknown_mode() -> None:
    with pytest.raises(ConfigError):
        fuse(T_G, T_A, "mean", 0.5, 0.5)  # type: ignore[arg-type]


def test_scores_leave_inputs_unchanged() -> None:
    g, a = T_G.copy(), T_A.copy()
    fuse(g, a, "min", 0.5, 0.5)
    slope = np.array([10.0, 40.0])
    geometric_score(slope, slope, slope, S)
    assert np.array_equal(g, T_G, equal_nan=True) and np.array_equal(a, T_A, equal_nan=True)
    assert np.array_equal(slope, [10.0, 40.0])


def test_feature_bounds_add_the_height_noise_and_are_never_below_the_features() -> None:
    from common.kernels.traversability import Z_95, feature_upper_bounds

    slope, step, rough = np.array([10.0, 10.0, 10.0]), np.array([0.05] * 3), np.array([0.01] * 3)
    var = np.array([0.0, 1e-4, np.nan])
    b = feature_upper_bounds(slope, step, rough, var, 0.05)
    np.testing.assert_allclose(b.step_m[:2], [0.05, 0.05 + Z_95 * np.sqrt(2) * 0.01], rtol=1e-5)
    np.testing.assert_allclose(b.roughness_m[:2], [0.01, 0.01 + Z_95 * 0.01], rtol=1e-5)
    want = np.degrees(np.arctan(np.tan(np.radians(10.0)) + Z_95 * np.sqrt(2) * 0.01 / 0.1))
    np.testing.assert_allclose(b.slope_deg[:2], [10.0, want], rtol=1e-5)
    assert all(np.isnan(a[2]) for a in b)  # unknown variance: unknown bound


def test_the_lower_bound_score_keeps_unsure_cells_from_looking_traversable() -> None:
    from common import layers as L
    from common.messages import GridMap
    from common.settings import Tunables
    from services.fuser.fusion import score_layers

    shape = (3, 3)
    flat = np.zeros(shape, np.float32)
    var = np.full(shape, 1e-6, np.float32)
    var[1, 1] = 0.01  # 10 cm of height noise: its features could be far worse than they look
    m = GridMap(stamp_ns=1, frame_id="odom", resolution=0.05, origin=(0.0, 0.0), shape=shape, robot_xy=(0.0, 0.0),
                seq=1, layers={L.ELEVATION: flat, L.VARIANCE: var, L.SLOPE_DEG: flat, L.STEP_M: flat,
                               L.ROUGHNESS_M: flat})
    cid, conf = np.full(shape, 255, np.uint8), np.full(shape, np.nan, np.float32)
    t = Tunables()
    est = score_layers(m, cid, conf, t, cameras_fresh=False)
    assert est[L.T_GEOMETRIC][1, 1] == 1.0 and est[L.T_GEOMETRIC_LOWER][1, 1] == 0.0  # vetoed at its bound
    assert est[L.T_GEOMETRIC_LOWER][0, 0] > 0.95 and est[L.T_FUSED][1, 1] == 1.0
    low = score_layers(m, cid, conf, t.model_copy(update={"fusion": t.fusion.model_copy(
        update={"geometry": "lower_bound"})}), cameras_fresh=False)
    assert low[L.T_FUSED][1, 1] == 0.0 and low[L.T_FUSED][0, 0] == low[L.T_GEOMETRIC_LOWER][0, 0]
