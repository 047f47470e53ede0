# A real ArduPilot Copter (or ArduPilot SITL) from a companion board.
#
# ArduPilot SITL listens on TCP 5760 (SERIAL0); on a vehicle, route a telemetry port with
# mavlink-router (or MAVProxy) to UDP, or use the serial port directly (SERIALn_PROTOCOL = 2):
#   url: /dev/ttyAMA0,921600
#
# Before flying: check GUID_TIMEOUT (when the stream stops, GUIDED zeroes velocity and holds the
# last position target) and the fence (FENCE_ENABLE, FENCE_ACTION, FENCE_RADIUS). ArduPilot waits
# about 40 s after boot for its EKF origin; the companion waits for EKF_STATUS_REPORT. It reads
# the parameters at start-up and warns (mission.fix_safety_params sets them).
link:
  url: tcp:127.0.0.1:5760
  flavour: ardupilot
  heartbeat_timeout_s: 3.0
  command_timeout_s: 1.5
  command_retries: 6   # 7 attempts: 0.08 % fail at 20 % loss each way
  connect_timeout_s: 120.0
  signing:
    key_file: null            # e.g. /etc/beacon-search/signing.key (64 hex characters)
beacon:
  source: named_value_float   # BCN_RNG (metres) from the beacon receiver component
  range_name: BCN_RNG
  component: null             # any component (named_value_float only; distance_sensor needs the id)
  silence_timeout_s: 10.0
vehicle:
  max_speed_m_s: 1.0
  max_accel_m_s2: 1.0
  search_altitude_m: 10.0
area:                         # the search area, local NED metres from the EKF origin; also the geofence
  north_min_m: -35.0
  north_max_m: 35.0
  east_min_m: -35.0
  east_max_m: 35.0
  safe_distance_m: 2.0
  obstacles: []               # e.g. [{north_m: 10, east_m: -5, radius_m: 3}]
measurement:
  kind: range
  sigma_m: 0.5
  max_range_m: 200.0
  rate_hz: 2.0
termination:
  radius_m: 1.0
  # 1-sigma radius (major axis) of the estimate at most r_t / 3.7: then the target lies within
  # r_t of the estimate with >= 99.9 % probability (2-D Gaussian, worst case isotropic:
  # exp(-3.7^2 / 2) = 0.1 %). 0.5 (configs/paper.yaml) lets about 1 run in 100 end > r_t away.
  max_sigma_m: 0.27
  max_time_s: 400.0
mission:
  auto_takeoff: false         # wait for the pilot to arm, take off and switch to GUIDED
  on_localized: hover         # hover | land | rtl
  on_timeout: rtl
  reengage: false             # after the pilot takes over, never take the vehicle back
  setpoint_rate_hz: 20.0
  battery_rtl_fraction: 0.25
  fix_safety_params: false
  log_dir: /var/log/beacon-search
web:                          # the operator's page (README "The operator's page"): read-only, no internet needed
  enabled: false              # true: serve it for the mission (its URL is printed and logged)
  bind: 127.0.0.1             # the companion board only (ssh -L 8080:127.0.0.1:8080 to reach it);
                              # 0.0.0.0 serves every interface, the ground station's network too
  port: 8080
  rate_hz: 2.0                # snapshots pushed per second (each costs every open page a redraw)
  max_clients: 8              # pages open at once; more are refused
