"""The vehicle's DataFlash message types (ArduPilot LogStructure style).

Each entry is name, format, labels, unit ids and multiplier ids, as in
ArduPilot's ``LogStructure.h``; the ids are those of ``logger.UNITS`` and
``logger.MULTIPLIERS``.  Layouts follow ArduCopter/ArduRover where a message
exists there; GRND, SIM's fields, PWR and the extra WENC/PM fields are this
vehicle's.  Values are passed in the logged unit (angles in degrees, thrust
in newtons, ...); c/C/e/E fields take value*100 and L fields degrees*1e7, as
stored integers.  PARM and MSG are built into the logger.

Messages
--------
MODE  TimeUS, Mode, ModeNum, Rsn                 mode number twice (ArduPilot), reason
ATT   TimeUS, DesRoll, Roll, DesPitch, Pitch, DesYaw, Yaw   deg, aviation angles
PIDS  rolling speed controller (m/s); PIDT  rolling pitch-hold controller (deg);
      both: TimeUS, Tar, Act, Err, P, I, D, FF, Dmod, SRate, Limit
CTUN  TimeUS, ThI, ThO, ThH (0..1), DAlt, Alt, BAlt (m), DCRt, CRt (m/s)
BAT   TimeUS, Inst, Volt, VoltR (V), Curr (A), CurrTot (mAh), EnrgTot (Wh),
      Res (Ohm), RemPct (%)
PWR   TimeUS, Pwr (W electrical), Enrg (Wh), Dist (m travelled)
RCIN  TimeUS, C1..C14 (us)
RCOU  TimeUS, C1..C4 (us, motor outputs)
WENC  TimeUS, Dist0 (m rolled), Qual0 (%), Cnt (encoder counts), RRate (cage
      rotation rate relative to the body, deg/s), Spd (ground speed, m/s)
PM    TimeUS, LR (Hz), NLon, NL, MaxT (us), Load (0.1 %), Slip, Ovr
GRND  TimeUS, TSpd, Spd (m/s), TPit, Pit (deg, paper's theta), UF (N), UT (N.m),
      F1, F2 (N)
SIM   TimeUS, Roll, Pitch (deg), Yaw (deg heading), PN, PE, PD (m, NED from
      home), VN, VE, VD (m/s), Gnd (1 while the cage touches the ground)
IMU   TimeUS, I, GyrX, GyrY, GyrZ (rad/s), AccX, AccY, AccZ (m/s/s)
BARO  TimeUS, I, Alt (m), Press (Pa), Temp (degC), CRt (m/s)
GPS   ArduPilot layout: GMS (ms of week), GWk, HDop*100, Lat/Lng (deg*1e7),
      Alt (cm), Spd (m/s), GCrs (deg), VZ (m/s), Yaw (deg), U
ARM   TimeUS, ArmState, ArmChecks, Forced, Method
ERR   TimeUS, Subsys, ECode      (failsafe start 1 and clear 0, Subsys as ArduPilot's
                                  LogErrorSubsystem: see :class:`ErrorSubsystem`)
EV    TimeUS, Id                 (events, as ArduPilot LogEvent: see :class:`LogEvent`)
HYB   TimeUS, State, Prev        (each change of the flight <-> rolling transition's
                                  state: ``transition.HybridState`` numbers)

GPS is declared for ground tools that expect its layout; the vehicle does
not write it (its GPS gives no week time).
"""

from __future__ import annotations

import enum

from hytaq_fw.logger import LogMessage


class ErrorSubsystem(enum.IntEnum):
    """ERR.Subsys (ArduPilot's LogErrorSubsystem numbers)."""

    FAILSAFE_RADIO = 5
    FAILSAFE_BATT = 6
    FAILSAFE_GCS = 8


class ErrorCode(enum.IntEnum):
    """ERR.ECode of a failsafe (ArduPilot's LogErrorCode)."""

    FAILSAFE_RESOLVED = 0
    FAILSAFE_OCCURRED = 1


class LogEvent(enum.IntEnum):
    """EV.Id (ArduPilot's LogEvent numbers)."""

    ARMED = 10
    DISARMED = 11
    LAND_COMPLETE = 18
    NOT_LANDED = 28

_PID = ("QfffffffffB", "TimeUS,Tar,Act,Err,P,I,D,FF,Dmod,SRate,Limit",
        "s----------", "F----------")

_TABLE = (
    ("MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn", "s---", "F---"),
    ("ATT", "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw",
     "sddddhh", "F000000"),
    ("PIDS", *_PID),
    ("PIDT", *_PID),
    ("CTUN", "Qffffffff", "TimeUS,ThI,ThO,ThH,DAlt,Alt,BAlt,DCRt,CRt",
     "s---mmmnn", "F---00000"),
    ("BAT", "QBffffffB", "TimeUS,Inst,Volt,VoltR,Curr,CurrTot,EnrgTot,Res,RemPct",
     "s#vvAaXw%", "F-000C000"),
    ("PWR", "Qfff", "TimeUS,Pwr,Enrg,Dist", "sWXm", "F000"),
    ("RCIN", "QHHHHHHHHHHHHHH", "TimeUS,C1,C2,C3,C4,C5,C6,C7,C8,C9,C10,C11,C12,C13,C14",
     "sYYYYYYYYYYYYYY", "F--------------"),
    ("RCOU", "QHHHH", "TimeUS,C1,C2,C3,C4", "sYYYY", "F----"),
    ("WENC", "QfBiff", "TimeUS,Dist0,Qual0,Cnt,RRate,Spd", "sm%-kn", "F00-00"),
    ("PM", "QHHHIHII", "TimeUS,LR,NLon,NL,MaxT,Load,Slip,Ovr", "sz--s%--", "F0--FA--"),
    ("GRND", "Qffffffff", "TimeUS,TSpd,Spd,TPit,Pit,UF,UT,F1,F2", "snnddNtNN", "F00000000"),
    ("SIM", "QfffffffffB", "TimeUS,Roll,Pitch,Yaw,PN,PE,PD,VN,VE,VD,Gnd",
     "sddhmmmnnn-", "F0000000000"),
    ("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ", "s#EEEooo", "F-000000"),
    ("BARO", "QBffff", "TimeUS,I,Alt,Press,Temp,CRt", "s#mPOn", "F-0000"),
    ("GPS", "QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
     "s#-s-S-DUmnhnh-", "F--C-0BGGB000--"),
    ("ARM", "QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method", "s----", "F----"),
    ("ERR", "QBB", "TimeUS,Subsys,ECode", "s--", "F--"),
    ("EV", "QB", "TimeUS,Id", "s-", "F-"),
    ("HYB", "QBB", "TimeUS,State,Prev", "s--", "F--"),
)

VEHICLE_MESSAGES: tuple[LogMessage, ...] = tuple(LogMessage.from_strings(*row) for row in _TABLE)
"""Every message type this vehicle logs, besides the built-in PARM and MSG."""

MESSAGES_BY_NAME: dict[str, LogMessage] = {m.name: m for m in VEHICLE_MESSAGES}
