"""Telemetry service: the live rerun viewer of the farm and the recorder of real-time runs.

It listens to the farm's keys (sensors, statuses, farm state, the plant's wind field), keeps
every tick in a crash-safe Parquet trace (``windfarm_apc_services.telemetry.recording``) and streams the farm to
rerun (``windfarm_apc_services.telemetry.viewer``) on a thread of its own behind a bounded queue: when rerun is
slow or gone, viewer frames are dropped and counted, never a control message and never a trace
row. It only listens, so it cannot hold the control loop back.

``python -m windfarm_apc_services.telemetry --help`` lists its settings.
"""
