"""The lossless schema of the onboard messages: ROS 2 ``.msg`` definitions, CDR-encoded.

Every field of :class:`~evnav.messages.ImuSample`, :class:`~evnav.messages.LaserProfile`,
:class:`~evnav.messages.ThrusterCommand`, :class:`~evnav.messages.NavState` and
:class:`~evnav.messages.FixReport` is stored as float64 (or as the integer, bool or string it is), so
``decode(encode(m)) == m`` bit for bit. The schemas are ROS 2 message definitions (schema encoding
``ros2msg``, message encoding ``cdr``): Foxglove and ``mcap_ros2`` decode them as they are, and every
field plots. ROS 2 field names are lower case: ``omega_IB_B`` is stored as ``omega_ib_b`` and so on.

Two more messages carry what is not onboard data: ``Mount`` (a sensor's pose in the body frame B,
4x4 row-major) and ``Truth`` (the simulation's true state, for error plots). ``FixReport.extra`` is a
JSON text with numpy arrays tagged ``{"__ndarray__": shape, "data": [...]}`` (Python's float repr
is the shortest string that reads back to the same float64, so it is exact too).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from evnav.messages import FixReport, ImuSample, LaserProfile, NavState, ThrusterCommand
from evnav.recordings.cdr import Codec

PACKAGE = "evnav_msgs"

MSGDEFS = {
    "ImuSample": """\
# evnav.messages.ImuSample: mean body rate and specific force over (t - dt, t]
float64 t             # [s] end of the interval
float64 dt            # [s] length of the interval
float64[3] omega_ib_b # [rad/s] rate of B relative to inertial space, B axes
float64[3] f_b        # [m/s^2] specific force, B axes
""",
    "LaserProfile": """\
# evnav.messages.LaserProfile: one line-laser profile in the sensor frame S
float64 t             # [s]
float64[] pts_s       # [m] N points x (x, y, z), row-major
float64[] quality     # N stripe qualities in [0, 1]
float64[] pixel_v     # N image rows the points came from
""",
    "ThrusterCommand": """\
# evnav.messages.ThrusterCommand: on-times of each thruster from t, lasting at most period_s
float64 t             # [s]
float64 period_s      # [s]
float64[] on_time_s   # [s] one per thruster
""",
    "NavState": """\
# evnav.messages.NavState: the navigator's estimate, as the onboard side read it
float64 t             # [s]
float64[3] p_o        # [m] position, orbit frame O
float64[3] v_o        # [m/s] velocity, O
float64[4] q_ob       # attitude B -> O, Hamilton, scalar first
float64[3] b_a        # [m/s^2] accelerometer bias, B
float64[3] b_g        # [rad/s] gyro bias, B
float64[3] omega_ob_b # [rad/s] rate of B relative to O, B axes
uint32 n_err          # error states: covariance is n_err x n_err
float64[] covariance  # row-major, layout evnav.messages.IDX_*
string status         # tracking | degraded | lost
""",
    "FixReport": """\
# evnav.messages.FixReport: what the navigator did with one fix
float64 t             # [s] the fix's reference time
bool accepted
string reason
float64 nis
int64 dof
int64 n_points
int64 observed
string extra_json     # the report's extra dict, arrays tagged {"__ndarray__": shape, "data": [...]}
""",
    "Mount": """\
# A sensor's mounting on the vehicle: T_B<sensor> takes sensor-frame points to the body frame B
string sensor         # laser | imu
string frame_id       # the sensor frame's name (S for the laser)
float64[16] t_b_sensor # 4x4 row-major [m]
""",
    "Truth": """\
# The simulation's truth at t (never read by the onboard side)
float64 t             # [s]
float64[3] p_o        # [m]
float64[3] v_o        # [m/s]
float64[4] q_ob
float64[3] omega_ib_b # [rad/s]
float64[3] b_a        # [m/s^2] true accelerometer bias
float64[3] b_g        # [rad/s] true gyro bias
float64 mass_kg
float64 standoff_m    # [m] to the as-built surface
float64 speed_mps     # [m/s] in O
float64 propellant_kg # used so far
float64 delta_v_mps   # so far
""",
}
CODECS = {name: Codec(text) for name, text in MSGDEFS.items()}


def schema_name(name: str) -> str:
    return f"{PACKAGE}/msg/{name}"


@dataclass(frozen=True)
class Mount:
    """A sensor's pose ``T_B_sensor`` (4x4) in the body frame B; ``sensor`` is ``laser`` or ``imu``."""

    sensor: str
    frame_id: str
    T_B_sensor: np.ndarray


@dataclass(frozen=True)
class Truth:
    """The simulation's truth at ``t`` [s] (fields as in :data:`MSGDEFS` ``Truth``)."""

    t: float
    p_O: np.ndarray
    v_O: np.ndarray
    q_OB: np.ndarray
    omega_IB_B: np.ndarray
    b_a: np.ndarray
    b_g: np.ndarray
    mass_kg: float
    standoff_m: float
    speed_mps: float
    propellant_kg: float
    delta_v_mps: float


# python attribute -> ROS field, per message
_NAMES = {
    "ImuSample": {"omega_IB_B": "omega_ib_b", "f_B": "f_b"},
    "LaserProfile": {"pts_S": "pts_s"},
    "NavState": {"p_O": "p_o", "v_O": "v_o", "q_OB": "q_ob", "omega_OB_B": "omega_ob_b"},
    "Truth": {"p_O": "p_o", "v_O": "v_o", "q_OB": "q_ob", "omega_IB_B": "omega_ib_b"},
    "Mount": {"T_B_sensor": "t_b_sensor"},
}
_TYPES = {ImuSample: "ImuSample", LaserProfile: "LaserProfile", ThrusterCommand: "ThrusterCommand",
          NavState: "NavState", FixReport: "FixReport", Mount: "Mount", Truth: "Truth"}
_CLASSES = {v: k for k, v in _TYPES.items()}


def type_name(msg) -> str:
    """The schema (short) name of a message object."""
    return _TYPES[type(msg)]


def encode(msg) -> bytes:
    """CDR bytes of one message (any class in :data:`_TYPES`)."""
    name = _TYPES[type(msg)]
    ren = _NAMES.get(name, {})
    if name == "NavState":
        P = np.asarray(msg.P, dtype=float)
        vals = {ren.get(k, k): getattr(msg, k) for k in ("t", "p_O", "v_O", "q_OB", "b_a", "b_g", "omega_OB_B", "status")}
        vals.update(n_err=P.shape[0], covariance=P)
    elif name == "FixReport":
        vals = {k: getattr(msg, k) for k in ("t", "accepted", "reason", "nis", "dof", "n_points", "observed")}
        vals["extra_json"] = json.dumps(_tagged(msg.extra))
    else:
        vals = {ren.get(k, k): v for k, v in msg.__dict__.items()}
    return CODECS[name].encode(vals)


def decode(name: str, data: bytes):
    """The message of schema ``name`` (short name, e.g. ``ImuSample``) from its CDR bytes."""
    if name not in CODECS:
        raise KeyError(f"no evnav schema {name!r}")
    v = CODECS[name].values(data)  # in MSGDEFS's field order
    if name == "ImuSample":
        return ImuSample(*v)
    if name == "LaserProfile":
        return LaserProfile(*v)
    if name == "ThrusterCommand":
        return ThrusterCommand(*v)
    if name == "NavState":
        t, p, vel, q, ba, bg, w, n, cov, status = v
        return NavState(t=t, p_O=p, v_O=vel, q_OB=q, b_a=ba, b_g=bg, omega_OB_B=w, P=np.reshape(cov, (n, n)),
                        status=status)
    if name == "FixReport":
        *head, extra = v
        return FixReport(*head, extra=_untagged(json.loads(extra)))
    if name == "Mount":
        return Mount(sensor=v[0], frame_id=v[1], T_B_sensor=np.reshape(v[2], (4, 4)))
    t, p, vel, q, w, ba, bg, *scalars = v
    return Truth(t, *(np.array(x) for x in (p, vel, q, w, ba, bg)), *scalars)


def _tagged(x):
    """JSON-able copy of a report's extra dict: arrays and numpy scalars made explicit."""
    if isinstance(x, np.ndarray):
        return {"__ndarray__": list(x.shape), "dtype": x.dtype.str, "data": x.reshape(-1).tolist()}
    if isinstance(x, dict):
        return {str(k): _tagged(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_tagged(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return x  # json writes NaN/Infinity, which Python reads back
    return x


def _untagged(x):
    if isinstance(x, dict):
        if "__ndarray__" in x:
            return np.array(x["data"], dtype=np.dtype(x["dtype"])).reshape(x["__ndarray__"])
        return {k: _untagged(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_untagged(v) for v in x]
    return x
