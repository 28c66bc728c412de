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

The names are defined in :mod:`alliance_marl.envs.core.obs_layout`, beside the
simulation core that writes the arrays (the core does not import this module), and
re-exported here.
"""

from alliance_marl.envs.core.obs_layout import *  # noqa: F403
