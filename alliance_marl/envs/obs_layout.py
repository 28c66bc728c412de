"""Column layout of the observation arrays shared by ``orchard_v0`` and
``timed_tasks_v0``. Policies index observations with these names, never with
literal numbers.

Each agent's observation is a ``dict``:

``self`` ``(N_SELF,)`` float32
    The robot's own state, columns ``S_*``.
``proximity`` ``(n_rays,)`` float32 (orchard only)
    Forward proximity rays: free distance from the robot's edge [m], ``ray_range``
    when nothing is seen.
``tasks`` ``(n_task_slots, N_TASK)`` float32
    Known tasks, oldest first (by task id), columns ``T_*``; unused rows are zero.
    A robot knows a task once it has received its announcement; it forgets it on a
    FINISHED message about it, or when it sees the task gone on arrival.
``bases`` ``(n_bases, N_BASE)`` float32 (orchard only)
    Relative base positions, columns ``B_*``.
``inbox`` ``(inbox_size, N_INBOX)`` float32
    Robot-to-robot messages delivered this step (task announcements are not put
    in the inbox: they update ``tasks``), columns ``I_*``; unused rows are zero.
``time`` ``(1,)`` float32
    Sim time [s].
``action_mask`` ``(n_targets,)`` int8
    1 where the target is applicable now. It is the robot's own sensory feedback:
    a collection is allowed only if the free capacity holds the basket, a base only
    at or above the threshold (or with any load once the robot has heard the
    end-of-work announcement, ``S_WORK_OVER``), nothing but idle while loading,
    unloading or not active.

Targets (``Discrete(n_targets)``): ``0`` idle, ``1 + k`` task slot ``k``, then (orchard)
``1 + n_task_slots + b`` base ``b``.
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
