"""What PX4 1.14 logs (its topics, cut down to what a flight review reads), and one PX4
vehicle's ULog."""

from __future__ import annotations

from pathlib import Path

from .records import Sample, Status
from .ulog import ULogWriter

# PX4 1.14's vehicle_status.nav_state of sitl_mock's (MAVSDK-style) mode names.
PX4_NAV_STATE = {
    "MANUAL": 0,
    "ALTCTL": 1,
    "POSCTL": 2,
    "AUTO.MISSION": 3,
    "AUTO.LOITER": 4,
    "AUTO.RTL": 5,
    "OFFBOARD": 14,
    "STABILIZED": 15,
    "AUTO.TAKEOFF": 17,
    "AUTO.LAND": 18,
}
PX4_ARMING_STATE = {False: 1, True: 2}  # ARMING_STATE_DISARMED (STANDBY before 1.14), _ARMED

# PX4 1.14 topics, fields in the order and with the types of the real message definitions,
# cut down to what a flight review reads.
PX4_TOPICS: dict[str, list[tuple[str, str]]] = {
    "vehicle_local_position": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("uint64_t", "ref_timestamp"),
        ("double", "ref_lat"),
        ("double", "ref_lon"),
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "vx"),
        ("float", "vy"),
        ("float", "vz"),
        ("float", "z_deriv"),
        ("float", "heading"),
        ("float", "ref_alt"),
        ("bool", "xy_valid"),
        ("bool", "z_valid"),
        ("bool", "v_xy_valid"),
        ("bool", "v_z_valid"),
        ("bool", "xy_global"),
        ("bool", "z_global"),
    ],
    "vehicle_attitude": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float[4]", "q"),
        ("float[4]", "delta_q_reset"),
        ("uint8_t", "quat_reset_counter"),
    ],
    "vehicle_angular_velocity": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("float[3]", "xyz"),
    ],
    "vehicle_attitude_setpoint": [
        ("uint64_t", "timestamp"),
        ("float", "roll_body"),
        ("float", "pitch_body"),
        ("float", "yaw_body"),
        ("float", "yaw_sp_move_rate"),
        ("float[4]", "q_d"),
        ("float[3]", "thrust_body"),
        ("bool", "reset_integral"),
        ("bool", "fw_control_yaw_wheel"),
    ],
    "vehicle_status": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "armed_time"),
        ("uint64_t", "takeoff_time"),
        ("uint64_t", "nav_state_timestamp"),
        ("uint8_t", "arming_state"),
        ("uint8_t", "nav_state_user_intention"),
        ("uint8_t", "nav_state"),
        ("uint8_t", "vehicle_type"),
        ("bool", "failsafe"),
        ("uint8_t", "system_type"),
        ("uint8_t", "system_id"),
        ("uint8_t", "component_id"),
    ],
    "vehicle_global_position": [
        ("uint64_t", "timestamp"),
        ("uint64_t", "timestamp_sample"),
        ("double", "lat"),
        ("double", "lon"),
        ("float", "alt"),
        ("float", "eph"),
        ("float", "epv"),
    ],
    "home_position": [
        ("uint64_t", "timestamp"),
        ("double", "lat"),
        ("double", "lon"),
        ("float", "alt"),
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "yaw"),
        ("bool", "valid_alt"),
        ("bool", "valid_hpos"),
        ("bool", "valid_lpos"),
        ("bool", "manual_home"),
    ],
}


class Px4Log:
    """One PX4 vehicle's ULog."""

    def __init__(
        self,
        path: Path,
        t_us: int,
        sysid: int,
        params: dict[str, int | float],
        home: tuple[float, float, float],
    ) -> None:
        info: dict[str, str | int] = {
            "sys_name": "PX4",
            "ver_hw": "PX4_SITL",
            "ver_sw": "sitl_mock",
            "ver_sw_release": 0x010E00FF,  # v1.14.0, release
            "sys_os_name": "Linux",
        }
        self.log = ULogWriter(path, t_us, PX4_TOPICS, info, params)
        self.sysid = sysid
        self.home = home
        self._armed_time = 0
        self._nav_state_time = t_us
        self._last: Status | None = None
        self._home_written = False

    def sample(self, s: Sample) -> None:
        t = s.t_us
        lat0, lon0, alt0 = self.home
        if not self._home_written:
            self._home_written = True
            self.log.data("home_position", t, lat0, lon0, alt0, 0.0, 0.0, 0.0, 0.0, True, True, True, False)
        (x, y, z), (vx, vy, vz) = s.pos_ned, s.vel_ned
        ok = (True,) * 6
        self.log.data(
            "vehicle_local_position", t, t, 0, lat0, lon0, x, y, z, vx, vy, vz, vz, s.euler_ned[2], alt0, *ok
        )
        self.log.data("vehicle_attitude", t, t, *s.quat, 0.0, 0.0, 0.0, 0.0, 0)
        self.log.data("vehicle_angular_velocity", t, t, *s.rates_frd)
        # Multicopters: thrust along body -z, so thrust_body[2] is minus the throttle demand.
        thrust_body = (0.0, 0.0, -s.sp_thrust)
        self.log.data(
            "vehicle_attitude_setpoint", t, *s.sp_euler_ned, 0.0, *s.sp_quat, *thrust_body, False, False
        )
        self.log.data("vehicle_global_position", t, t, s.lat_deg, s.lon_deg, s.alt_m, 0.3, 0.4)

    def status(self, st: Status) -> None:
        last = self._last
        if st.armed and (last is None or not last.armed):
            self._armed_time = st.t_us
        if last is None or st.mode != last.mode:
            self._nav_state_time = st.t_us
        self._last = st
        nav = PX4_NAV_STATE.get(st.mode, 4)
        self.log.data(
            "vehicle_status",
            st.t_us,
            self._armed_time if st.armed else 0,
            0,
            self._nav_state_time,
            PX4_ARMING_STATE[st.armed],
            nav,
            nav,
            1,  # VEHICLE_TYPE_ROTARY_WING
            st.failsafe,
            2,  # MAV_TYPE_QUADROTOR
            self.sysid,
            1,
        )

    def text(self, t_us: int, severity: int, text: str) -> None:
        self.log.text(t_us, severity, text)

    def param(self, t_us: int, name: str, value: int | float) -> None:
        self.log.param(name, value)

    def flush(self) -> None:
        self.log.file.flush()

    def close(self) -> None:
        self.log.file.close()
