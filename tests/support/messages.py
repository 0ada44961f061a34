"""One message of every type, for the tests that send or check each kind."""

from __future__ import annotations

from windfarm_apc.base import protocol


def example_messages(
    farm_id: str = "farm1", turbine_id: str = "T1", tick: int = 3
) -> list[protocol.Message]:
    """One message of every type with plausible DTU 10 MW values."""
    common = {"farm_id": farm_id, "tick": tick, "time_s": tick * 0.1}
    return [
        protocol.SensorReading(
            **common,
            turbine_id=turbine_id,
            rotor_speed_rad_s=0.8901,
            generator_speed_rad_s=0.8901,
            pitch_deg=-0.25,
            generator_torque_n_m=8.1e6,
            generator_power_w=6.5e6 + 0.1,
            thrust_n=1.2e6,
            online=True,
        ),
        protocol.TurbineStatus(
            **common,
            turbine_id=turbine_id,
            p_gen_w=6.4e6,
            saturated=False,
            mode="derated",
            p_dem_w=6.5e6,
            available_power_w=None,
            pitch_deg=1.0,
            rotor_speed_rad_s=0.85,
            rotor_speed_reference_rad_s=0.86,
        ),
        protocol.TurbineDemand(**common, turbine_id=turbine_id, p_dem_w=5.5e6),
        protocol.ReferenceCommand(**common, reference_w=2.0e7, source="tso-api"),
        protocol.FarmState(
            **common,
            reference_w=2.0e7,
            reference_source="absolute",
            total_power_w=1.95e7,
            available_power_w=2.4e7,
            error_w=5e5,
            integrator_w=1.25e5,
            n_saturated=1,
            live_turbines=(turbine_id, "T2"),
            turbines=(
                protocol.TurbineSummary(
                    turbine_id=turbine_id,
                    p_gen_w=6.4e6,
                    p_dem_w=6.5e6,
                    saturated=True,
                    mode="full",
                    last_seen_s=0.2,
                ),
                protocol.TurbineSummary(
                    turbine_id="T2",
                    p_gen_w=6.1e6,
                    p_dem_w=6.2e6,
                    saturated=False,
                    mode="derated",
                    last_seen_s=0.2,
                ),
            ),
            active_sources=(
                protocol.ActiveSource(source="capacity", limit_w=2.0e7),
                protocol.ActiveSource(source="absolute", limit_w=2.0e7),
            ),
            frequency_hz=50.01,
            applied_command_ids=("c0ffee01",),
        ),
        protocol.ClockTick(**common, dt_s=0.1, clock="lockstep"),
        protocol.WindField.from_grid(
            **common,
            x_m=[-356.6, 0.0, 356.6],
            y_m=[-178.3, 178.3],
            speed_m_s=[[9.0, 6.1, 8.2], [9.0, 8.9, 9.0]],
            wind_direction_deg=270.0,
            turbine_ids=(turbine_id, "T2"),
            turbine_x_m=(0.0, 891.5),
            turbine_y_m=(0.0, 0.0),
        ),
        protocol.PlantTruth(
            **common,
            turbine_ids=(turbine_id, "T2"),
            rotor_wind_speed_m_s=(9.123456789, 7.5),
            available_power_w=(7.7e6, 3.9e6),
        ),
        protocol.RotorWind(
            **common,
            turbine_id=turbine_id,
            rotor_wind_speed_m_s=(9.1, 9.05, 8.97),
            rotor_speed_rad_s=0.89,
            pitch_deg=0.0,
            generator_torque_n_m=1.5e5,
            start_wall_clock_s=1.7e9,
        ),
        protocol.TurbineSamples(
            **common,
            turbine_id=turbine_id,
            ct=(0.79, 0.78),
            rotor_wind_speed_m_s=(9.1, 9.05),
            thrust_n=(1.1e6, 1.09e6),
            generator_power_w=(6.4e6, 6.41e6),
            rotor_speed_rad_s=(0.89, 0.891),
            pitch_deg=(0.0, 0.01),
            generator_torque_n_m=(1.5e5, 1.51e5),
            dt_s=0.1,
        ),
        protocol.SetpointCommand(
            **common,
            command_id="c0ffee01",
            function="absolute",
            power_w=1.2e7,
            ramp_w_per_s=1e5,
            start_s=10.0,
            end_s=610.0,
        ),
        protocol.ScheduleCommand(
            **common,
            command_id="c0ffee02",
            kind="regulation",
            start_s=20.0,
            base_point_w=7e6,
            regulation_capacity_w=2e6,
            signal=(0.0, 0.25, -0.5, 1.0),
            signal_period_s=2.0,
        ),
        protocol.FrequencyResponseCommand(**common, command_id="c0ffee03", fsm_enabled=True),
        protocol.FrequencyMeasurement(**common, frequency_hz=50.25, source="meter"),
        protocol.PccMeasurement(
            **common, measured_tick=max(common["tick"] - 2, 0), export_power_w=8.9e6, source="pcc"
        ),
        protocol.TsoHeartbeat(**common, source="tso-api"),
    ]
