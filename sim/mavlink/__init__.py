"""The boat simulator as a MAVLink vehicle: ArduPilot Rover, boat frame, for SITL.

Modules, one job each:

| module       | job                                                                          |
|--------------|------------------------------------------------------------------------------|
| ``cli``      | ``uanoa-sim`` command line                                                    |
| ``autopilot``| the process: timing loop, message dispatch and routing, episodes              |
| ``plant``    | boat + world + environment + sensors (``sim.boat``, ``sim.sensors``)          |
| ``episode``  | ground truth: statistics, outcome, result JSON                                 |
| ``vehicle``  | modes, arming, pre-arm checks, RC input, failsafe, waypoint navigation         |
| ``rc``       | RC channel mapping (PWM ↔ rudder/throttle) and override bookkeeping            |
| ``commands`` | COMMAND_LONG / COMMAND_INT / SET_MODE and their COMMAND_ACK                     |
| ``params``   | parameter table and ``.parm`` persistence                                      |
| ``mission``  | mission storage and the mission protocol                                       |
| ``streams``  | telemetry rates per link (SRn_ params, REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL) |
| ``telemetry``| the messages themselves                                                        |
| ``links``    | TCP servers, UDP links, robust framing over pymavlink                           |
| ``ftp``      | MAVLink FTP refused at once (the simulator holds no files)                      |
| ``signing``  | MAVLink 2 signing keys and checks                                               |

Geodesy (local NED ↔ lat/lon) lives in ``sim.geodesy`` because the companion uses it too.
"""
