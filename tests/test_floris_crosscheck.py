"""Regression against FLORIS 4.x (test-only dependency): the plant's steady state in greedy
operation, preset "floris", against ``FlorisModel("defaults")`` for the same turbine.

FLORIS ships no DTU 10 MW: the turbine is built from our greedy power and thrust curves with
``build_cosine_loss_turbine_dict`` (docs/physics.md, "Cross-check against FLORIS").
"""

from __future__ import annotations

import numpy as np
import pytest

floris = pytest.importorskip("floris")

from floris import FlorisModel  # noqa: E402
from floris.turbine_library import build_cosine_loss_turbine_dict  # noqa: E402

from windfarm_apc.base.dtu10mw import AIR_DENSITY_KG_M3, HUB_HEIGHT_M, ROTOR_DIAMETER_M  # noqa: E402
from windfarm_apc_services.plant.farm import default_greedy_curve, steady_state_farm  # noqa: E402

D = ROTOR_DIAMETER_M
ROW_5D = ([0.0, 5 * D, 10 * D], [0.0, 0.0, 0.0])
GRID_7D = (
    [7 * D * i for i in range(3) for _ in range(3)],
    [7 * D * j for _ in range(3) for j in range(3)],
)


@pytest.fixture(scope="module")
def turbine() -> dict:
    curve = default_greedy_curve()
    return build_cosine_loss_turbine_dict(
        {
            "wind_speed": curve.wind_speed_m_s.tolist(),
            "power": (curve.power_w / 1e3).tolist(),  # kW
            "thrust_coefficient": curve.ct.tolist(),
        },
        "dtu10mw",
        hub_height=HUB_HEIGHT_M,
        rotor_diameter=ROTOR_DIAMETER_M,
        TSR=8.0,
        ref_air_density=AIR_DENSITY_KG_M3,
    )


def floris_speeds(turbine, layout, wind_speed, ti, transverse_models=True) -> np.ndarray:
    fm = FlorisModel("defaults")
    if not transverse_models:
        config = fm.core.as_dict()
        for key in (
            "enable_secondary_steering",
            "enable_yaw_added_recovery",
            "enable_transverse_velocities",
        ):
            config["wake"][key] = False
        fm = FlorisModel(config)
    fm.set(
        layout_x=layout[0],
        layout_y=layout[1],
        turbine_type=[turbine],
        wind_speeds=[wind_speed],
        wind_directions=[270.0],
        turbulence_intensities=[ti],
        reference_wind_height=HUB_HEIGHT_M,
        wind_shear=0.0,
    )
    fm.run()
    return np.asarray(fm.turbine_average_velocities[0])


@pytest.mark.parametrize("ti", [0.06, 0.10])
@pytest.mark.parametrize("layout", [ROW_5D, GRID_7D], ids=["row_5D", "grid_3x3_7D"])
def test_rotor_wind_speeds_agree_with_floris_defaults(turbine, layout, ti):
    reference = floris_speeds(turbine, layout, 9.0, ti)
    ours = steady_state_farm(*layout, 9.0, ti, "floris").rotor_wind_speed_m_s
    assert np.any(reference < 8.0)  # the layouts are waked
    np.testing.assert_allclose(ours, reference, rtol=0.03)  # per turbine, within 3 %
    # in practice far closer: the only difference is FLORIS's wake-rotation mixing
    np.testing.assert_allclose(ours, reference, rtol=0.006)


@pytest.mark.parametrize("layout", [ROW_5D, GRID_7D], ids=["row_5D", "grid_3x3_7D"])
def test_same_equations_as_floris_without_its_transverse_velocity_models(turbine, layout):
    reference = floris_speeds(turbine, layout, 9.0, 0.06, transverse_models=False)
    ours = steady_state_farm(*layout, 9.0, 0.06, "floris").rotor_wind_speed_m_s
    np.testing.assert_allclose(ours, reference, rtol=1e-6)


def test_floris_reference_numbers(turbine):
    """FLORIS defaults at 9 m/s, 5 D, TI 5 %: U2 5.56, U3 5.83 m/s (docs/physics.md)."""
    reference = floris_speeds(turbine, ROW_5D, 9.0, 0.05)
    assert reference[1] == pytest.approx(5.56, abs=0.03)
    assert reference[2] == pytest.approx(5.83, abs=0.06)
    ours = steady_state_farm(*ROW_5D, 9.0, 0.05, "floris").rotor_wind_speed_m_s
    np.testing.assert_allclose(ours, reference, rtol=0.03)
