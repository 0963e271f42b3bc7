"""The lab's programs: what puts a real lab in the loop, on top of the wire library in `bridge`.

- `mocap-bridge` (mocap_bridge, frames to poses in mocap_stream): OptiTrack NatNet -> the Zenoh pose key;
- `vision-forwarder` (vision_forwarder): the pose -> the autopilot's estimator, with the run-book's
  parameters checked (runbook, ardupilot_runbook.toml);
- `telemetry-bridge` (telemetry_bridge): the vehicle's telemetry -> Zenoh, commands back when allowed;
- `zenoh-lab-config`, `zenoh-router` (zenoh_lab, zenoh_router): the lab's locked-down Zenoh;
- `impairment-bridge`, `mavlink-impairment-proxy` (impaired_relay underneath): link impairment, live.
"""
