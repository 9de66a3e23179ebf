"""The contract constants of the pipeline kernel: measurement indices, receive-check kinds, states,
variant codes, our message names. One source: the Cython build turns the integer constants into C enum
members (dbc/_compiled.py writes estimator/kernel/_contract.pxd from this file).

Canonical measurements (docs/architecture.md "Bus -> estimator", docs/conventions.md for shafts and signs):
speeds in rad/s, wheel circumferential speeds in m/s, torque N·m, pedal 0..1, gears as integers, brake
pressure Pa, acceleration m/s², clutch commands N·m (a torque capacity, >= 0).
"""
from __future__ import annotations

# ---- canonical measurements: index into every per-measurement array of the kernel
OMEGA_E = 0          # engine speed
OMEGA_T = 1          # turbine (clutch drum) speed
OMEGA_S1 = 2         # input shaft 1 (odd gears)
OMEGA_S2 = 3         # input shaft 2 (even gears)
OMEGA_OUT = 4        # transmission output shaft, before the final drive
V_W_FL = 5
V_W_FR = 6
V_W_RL = 7
V_W_RR = 8
T_E_ECU = 9          # the ECU's engine torque signal
PEDAL = 10
GEAR_ACTUAL = 11
GEAR_TARGET = 12
P_BRAKE = 13
A_X = 14             # longitudinal acceleration
CLUTCH_CMD1 = 15     # the TCU's commanded torque capacity of clutch 1 (optional: ClutchCommand, issue 13)
CLUTCH_CMD2 = 16     # ... of clutch 2
N_MEAS = 17
MAX_SAMPLES = 64     # samples one input frame can give (measurements + invalid marks)
QUEUE_CAPACITY = 16384   # samples the core holds between two advances
QUEUE_DROP = 2048        # oldest samples dropped at once when a flood fills the queue (core._make_room)
MAX_NODES = 64       # speed-ratio nodes of a converter map (calibration)
MAX_GEARS = 16       # forward gears of a transmission (calibration)
MEASUREMENT_NAMES = ("omega_e", "omega_t", "omega_s1", "omega_s2", "omega_out", "v_w_fl", "v_w_fr", "v_w_rl",
                     "v_w_rr", "T_e_ecu", "pedal", "gear_actual", "gear_target", "p_brake", "a_x", "clutch_cmd1",
                     "clutch_cmd2")
MEASUREMENT_INDEX = {n: i for i, n in enumerate(MEASUREMENT_NAMES)}

# ---- receive-check kinds (counted per message; docs/dbc.md "Receive checks")
K_OK = 0
K_IGNORED = 1
K_REMOTE = 2
K_ERROR_FRAME = 3
K_DLC = 4
K_CRC = 5
K_COUNTER_REPEATED = 6
K_COUNTER_SKIPPED = 7
K_COUNTER_STUCK = 8
K_COUNTER_SEQUENCE = 9
K_FRAMES_LOST = 10
K_RANGE = 11
K_TIMEOUT = 12
N_KINDS = 13
KIND_NAMES = ("ok", "ignored", "remote", "error_frame", "dlc", "crc", "counter_repeated", "counter_skipped",
              "counter_stuck", "counter_sequence", "frames_lost", "range", "timeout")
#: kinds in the status frame's E2EErrorCount (K_DLC .. K_COUNTER_SEQUENCE, contiguous: checks.py relies on it)
E2E_KINDS = ("dlc", "crc", "counter_repeated", "counter_skipped", "counter_stuck", "counter_sequence")

# ---- plausibility kinds of a mapped measurement (estimator/kernel/plausibility.py; docs/dbc.md "Plausibility")
P_NOT_AVAILABLE = 0  # a not-available / error pattern (DBC value table, signal map `invalid`)
P_RATE = 1           # changed faster than physically possible
P_INCONSISTENT = 2   # disagrees with the other speeds (clutch lock, gear ratio, wheels)
P_FROZEN = 3         # bit-identical while its partner signal moves
N_PLAUS = 4
PLAUS_NAMES = ("not_available", "rate", "inconsistent", "frozen")
N_CROSS = 3          # cross-signal checks: clutch lock, gear ratio, output vs wheels

# ---- EstimatorStatus.EstimatorState
STATE_INIT = 0
STATE_OK = 1
STATE_DEGRADED = 2
STATE_FAULT = 3
STATE_SILENT = 4
STATE_NAMES = ("init", "ok", "degraded", "fault", "silent")

# ---- EstimatorStatus.EstimatorVariant
VARIANT_CODES = {"paper": 0, "improved": 1, "kalman": 2}

# ---- our messages (output DBC)
CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG = "ClutchTorqueEst", "OutputTorqueEst", "EstimatorStatus"
#: optional messages of issue 13 (sent when the output DBC has them; IDs from it)
BOUNDS_MSG, DIAG_MSG = "TorqueEstBounds", "ClutchDiagnostics"
PLAUS_MSG = "EstimatorPlausibility"     # optional in an output DBC (sent with every status frame)
PARAM_MSG = "ParameterEst"       # issue 13 item 3: the learnt parameters (estimator/kernel/adaptation.py)
FRICTION_MSG = "ClutchFrictionEst"   # ... the learnt clutch friction scales (sent when the bus has ClutchCommand)

# ---- frame flags (input frames of the kernel)
F_EXTENDED = 1
F_REMOTE = 2
F_ERROR = 4
F_FD = 8
