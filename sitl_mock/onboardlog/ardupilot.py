"""What Copter 4.x logs (its messages, cut down to what a flight review reads), and one
ArduPilot vehicle's dataflash log."""

from __future__ import annotations

import math
from pathlib import Path

from .dataflash import DataflashWriter
from .records import Sample, Status

# Copter 4.x messages: (type id, format, columns), ids as Copter's where they are fixed.
ARDUPILOT_MESSAGES: dict[str, tuple[int, str, str]] = {
    "PARM": (64, "QNff", "TimeUS,Name,Value,Default"),
    "MSG": (91, "QZ", "TimeUS,Message"),
    "MODE": (92, "QMBB", "TimeUS,Mode,ModeNum,Rsn"),
    "EV": (93, "QB", "TimeUS,Id"),
    "ARM": (94, "QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method"),
    "ORGN": (95, "QBLLe", "TimeUS,Type,Lat,Lng,Alt"),
    "ATT": (96, "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
    "RATE": (97, "Qfffffffffffff", "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut,ADes,A,AOut,AOutSlew"),
    "POS": (98, "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt"),
    "XKF1": (99, "QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
    "CTUN": (100, "Qffffffefffhh", "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt"),
}
EV_ARMED, EV_DISARMED = 10, 11  # Copter's LogEvent ids
MODE_REASON_GCS_COMMAND = 2  # ModeReason::GCS_COMMAND
ARM_METHOD_MAVLINK = 1  # AP_Arming::Method::MAVLINK


class ArduPilotLog:
    """One Copter vehicle's dataflash log."""

    def __init__(
        self,
        path: Path,
        t_us: int,
        params: dict[str, int | float],
        home: tuple[float, float, float],
    ) -> None:
        self.log = DataflashWriter(path, ARDUPILOT_MESSAGES)
        self.home = home
        self._last: Status | None = None
        self._defaults = dict(params)
        self._hover = float(params.get("MOT_THST_HOVER", 0.39))
        for text in ("ArduCopter V4.5.0 (sitl_mock)", "Frame: QUAD/X"):
            self.log.write("MSG", t_us, text)
        for name, value in params.items():
            self.log.write("PARM", t_us, name, float(value), float(value))
        lat, lon, alt = home
        for origin_type in (0, 1):  # the EKF origin, then home: the same point here
            self.log.write("ORGN", t_us, origin_type, lat, lon, alt)

    def sample(self, s: Sample) -> None:
        t = s.t_us
        roll, pitch, yaw = (math.degrees(a) for a in s.euler_ned)
        d_roll, d_pitch, d_yaw = (math.degrees(a) for a in s.sp_euler_ned)
        self.log.write("ATT", t, d_roll, roll, d_pitch, pitch, d_yaw % 360.0, yaw % 360.0, 0.0, 0.0, 3)
        p, q, r = (math.degrees(w) for w in s.rates_frd)
        nan = math.nan  # the rate loop's targets and outputs: not simulated
        self.log.write("RATE", t, nan, p, nan, nan, q, nan, nan, r, nan, nan, nan, s.sp_thrust, nan)
        height = -s.pos_ned[2]
        self.log.write("POS", t, s.lat_deg, s.lon_deg, s.alt_m, height, height)
        (pn, pe, pd), (vn, ve, vd) = s.pos_ned, s.vel_ned
        ekf = (t, 0, roll, pitch, yaw % 360.0, vn, ve, vd, vd, pn, pe, pd, 0.0, 0.0, 0.0, self.home[2])
        self.log.write("XKF1", *ekf)
        thr = s.sp_thrust
        ctun = (thr, 0.0, thr, self._hover, height, height, height, 0.0, 0.0, 0.0, 0, -vd * 100.0)
        self.log.write("CTUN", t, *ctun)

    def status(self, st: Status) -> None:
        last = self._last
        self._last = st
        if last is None or st.mode != last.mode:
            reason = MODE_REASON_GCS_COMMAND if last is not None and not st.failsafe else 0
            self.log.write("MODE", st.t_us, st.custom_mode, st.custom_mode, reason)
        if last is not None and st.armed != last.armed:
            self.log.write("EV", st.t_us, EV_ARMED if st.armed else EV_DISARMED)
            self.log.write("ARM", st.t_us, int(st.armed), 0, 0, ARM_METHOD_MAVLINK)

    def text(self, t_us: int, severity: int, text: str) -> None:
        self.log.write("MSG", t_us, text)

    def param(self, t_us: int, name: str, value: int | float) -> None:
        self.log.write("PARM", t_us, name, float(value), float(self._defaults.get(name, math.nan)))

    def flush(self) -> None:
        self.log.file.flush()

    def close(self) -> None:
        self.log.file.close()
