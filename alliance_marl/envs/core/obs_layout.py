"""Column layout of the observation arrays: the schema the simulation core writes and
the policies read. The reference (what each array holds, the targets) is
:mod:`alliance_marl.envs.obs_layout`, which re-exports every name here; import them
from there outside the core.
"""

from __future__ import annotations

# ---- self
S_X, S_Y, S_HEADING, S_V, S_W = 0, 1, 2, 3, 4  # GPS [m], compass [rad], odometry speeds
S_LOAD, S_CAPACITY, S_THRESHOLD = 5, 6, 7  # [apples]
S_PHASE = 8  # one of the PHASE_* values
S_STATUS = 9  # one of the STATUS_* values
S_BUSY_LEFT = 10  # remaining loading / unloading time [s]
S_TARGET_KIND = 11  # TARGET_NONE / TARGET_TASK / TARGET_BASE
S_TARGET_ID = 12  # task id or base index of the current target, -1 if none
S_ODOMETRY = 13  # distance travelled so far [m]
S_SPEED_LIMIT = 14  # current linear speed limit (after slowdowns) [m/s]
S_WORK_OVER = 15  # 1 once the robot has heard that every basket is published and collected
N_SELF = 16

# ---- task slots
T_VALID, T_ID, T_DX, T_DY, T_DIST, T_AMOUNT, T_AGE, T_PROGRESS = range(8)
N_TASK = 8
"""``T_DX, T_DY`` world-frame offset of the pickup point from the robot [m];
``T_DIST`` its distance; ``T_AMOUNT`` [apples] (1 for timed tasks); ``T_AGE`` time
since the robot first heard of it [s]; ``T_PROGRESS`` the robot's own accumulated
work on it [s] (timed tasks; 0 in the orchard)."""

# ---- bases
B_DX, B_DY, B_DIST = range(3)
N_BASE = 3

# ---- inbox
I_VALID, I_SEQ, I_TIME, I_SENDER, I_TASK, I_TYPE, I_KIND = range(7)
N_INBOX = 7
"""``I_TIME`` is the sender's timestamp [s]; ``I_SENDER`` the robot index;
``I_TASK`` the task id (base index for return tasks); ``I_TYPE`` a task type;
``I_KIND`` ``ACTIVATED`` (0) or ``FINISHED`` (1)."""

# ---- enumerations
STATUS_NOT_DEPLOYED, STATUS_ACTIVE, STATUS_FAILED, STATUS_STALLED = 0, 1, 2, 3
STATUS_NAMES = ("not_deployed", "active", "failed", "stalled")

(PHASE_INITIAL, PHASE_COLLECTING, PHASE_AT_PICKUP, PHASE_LOADING, PHASE_LOAD_DONE,
 PHASE_RETURNING, PHASE_AT_BASE, PHASE_UNLOADING, PHASE_UNLOAD_DONE, PHASE_WORKING) = range(10)
PHASE_NAMES = ("INITIAL", "COLLECTING", "AT_PICKUP", "LOADING", "LOAD_DONE", "RETURNING",
               "AT_BASE", "UNLOADING", "UNLOAD_DONE", "WORKING")

TARGET_NONE, TARGET_TASK, TARGET_BASE = 0, 1, 2

# message kinds and task types (as in the radio)
ACTIVATED, FINISHED = 0, 1
TYPE_COLLECTION, TYPE_RETURN, TYPE_TIMED = 0, 1, 2


def idle_action() -> int:
    return 0


def slot_action(k: int) -> int:
    return 1 + k


def base_action(n_task_slots: int, b: int) -> int:
    return 1 + n_task_slots + b
