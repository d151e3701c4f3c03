"""MAVLink side of droneswarm: transport, per-drone adapters, commands, missions, signing.

Modules, lowest first (nothing is imported here, so `import droneswarm.mavlink.dialect`
stays cheap for sitl):
  enums           MAVLink constants, one source (pymavlink's ardupilotmega module)
  dialect, events, raw, mission_items, modes   shared types (the dialect, typed events)
  profiles        autopilot profiles from HEARTBEAT: modes, take-off, RTL/land, streams
  urls            parse_url(url) -> LinkUrl
  framing         Framer: bytes -> pymavlink messages, resynchronising, counted errors
  stats, subscription, results, errors
  signing         LinkSigning: verify-first MAVLink 2 signing, wall-clock stamps
  signing_state, keys   stream timestamps beside the key; key files (make, load)
  pinning, security     sysid -> peer pins (unsigned udpin); refusals counted, SecurityEvents
  link            MavlinkLink: receive/send paths, routing by sysid, raw tap, clock
  udp, tcp, serialport, tlog                   one module per carrier
  transport       open_link(url, ...) -> MavlinkLink (async context manager)
  health          LinkHealth: heartbeat timeout on the link's clock
  observe         detections -> Observations (pose interpolation, covariance)
  telemetry, state                             messages -> VehicleState + typed events
  commands        COMMAND_LONG / COMMAND_ACK with retries, CommandError(result)
  mission_compare   read-back comparison as each firmware stores items (ArduPilot rules)
  mission_protocol  upload / download / clear / verify, MissionProtocolError(result)
  readiness       wait_ready(adapter): SYS_STATUS / GPS / EKF / home, progress, errors
  streams         which streams an adapter asks for
  adapter         DroneAdapter(link, sysid): events(), observations(), state, actions
"""
