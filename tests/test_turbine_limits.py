"""Each turbine's limit (``supervisor.turbine_limits_w``, sent with its demand): what its agent's
fallback may make at most should the farm controller fall silent. The limits add up to the
farm's reference, so a farm whose every agent falls back stays within the operator's limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.test_farm_law_aw import _status, _supervisor
from windfarm_apc.base import dtu10mw
from windfarm_apc.base.quantities import MW
from windfarm_apc_services.farm_controller.supervisor import turbine_limits_w

RATED_W = dtu10mw.RATED_POWER_W

powers = st.lists(st.floats(0.0, RATED_W), min_size=1, max_size=8)


@settings(deadline=None, max_examples=300)
@given(
    p_w=powers,
    reference_w=st.floats(0.0, 80 * MW),
    data=st.data(),
)
def test_the_limits_add_up_to_the_reference_and_stay_within_rated(p_w, reference_w, data) -> None:
    n = len(p_w)
    controlled = data.draw(st.lists(st.booleans(), min_size=n, max_size=n))
    alpha = data.draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))
    limits = turbine_limits_w(reference_w, p_w, controlled, alpha, RATED_W)
    assert len(limits) == n
    assert all(0.0 <= limit <= RATED_W for limit in limits)
    for limit, p, c in zip(limits, p_w, controlled):
        if not c:  # out of the loop: its present power
            assert limit == p
    clipped = any(limit in (0.0, RATED_W) and c for limit, c in zip(limits, controlled)) or not any(
        controlled
    )
    if not clipped:
        assert math.fsum(limits) == pytest.approx(reference_w, rel=1e-9, abs=1e-3)
    # whatever the clip: never more than the reference plus what the loop cannot move
    assert math.fsum(limits) <= max(reference_w, math.fsum(p_w)) * (1 + 1e-9) + 1e-3


def test_a_saturated_turbine_is_limited_to_what_it_makes_the_others_to_their_demand() -> None:
    # T3 asked for more than it makes (saturated); the farm on its 4.5 MW reference
    limits = turbine_limits_w(
        4.5 * MW, [1.0 * MW, 1.5 * MW, 2.0 * MW], [True] * 3, [1, 1, 1], RATED_W
    )
    assert limits == pytest.approx((1.0 * MW, 1.5 * MW, 2.0 * MW))
    # 0.6 MW of headroom (the farm short of its reference) shared by alpha
    limits = turbine_limits_w(
        5.1 * MW, [1.0 * MW, 1.5 * MW, 2.0 * MW], [True] * 3, [1, 2, 3], RATED_W
    )
    assert limits == pytest.approx((1.1 * MW, 1.7 * MW, 2.3 * MW))


def test_every_step_of_the_farm_controller_sends_limits_that_add_up_to_its_reference() -> None:
    supervisor = _supervisor("closed_loop_aw")  # 4.5 MW, case 3 alpha
    p_gen = {"T1": 0.70 * MW, "T2": 1.45 * MW, "T3": 2.00 * MW}  # T3 short of its share
    for tick in range(1, 30):
        got = {t: _status(tick, t, p, p + 0.3 * MW) for t, p in p_gen.items()}
        step = supervisor.step(tick, got, frozenset(got))
        assert len(step.limits_w) == 3
        assert sum(step.limits_w) == pytest.approx(step.state.reference_w)
        assert np.all(np.array(step.limits_w) >= 0.0)
